"""Degeneracy of a scan registration from the eigenvalues of its Hessian."""

from __future__ import annotations

import numpy as np


def degeneracy(
    H: np.ndarray, world_R: np.ndarray, ratio: float
) -> tuple[bool, float, float, np.ndarray]:
    """(degenerate, translation ratio, rotation ratio, weakest translation axis in world).

    Eigenvalue ratios min/max of the rotation and translation blocks of the registration
    Hessian; a ratio under ``ratio`` means a direction the scan barely constrains (a corridor's
    axis, a flat field's in-plane motion).
    """
    et, vt = np.linalg.eigh(H[3:, 3:])
    er = np.linalg.eigvalsh(H[:3, :3])
    tr = float(max(et[0], 0.0) / et[-1]) if et[-1] > 0 else 0.0
    rr = float(max(er[0], 0.0) / er[-1]) if er[-1] > 0 else 0.0
    return (tr < ratio or rr < ratio), tr, rr, world_R @ vt[:, 0]
