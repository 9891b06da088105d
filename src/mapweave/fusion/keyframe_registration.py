"""One entry point for registering two keyframes: semantic first, geometry as the fallback.

With landmarks on both sides the semantic-weighted registration runs (paper 000 eq. 1-2,
refined on the clouds); when either keyframe has no landmarks, or the semantic result is
rejected (too few consistent landmarks, poor cloud fitness), the geometry-only FPFH global
registration runs on the clouds. The result's ``method`` says which one produced it and
``info["tried"]`` lists what was attempted.
"""

from __future__ import annotations

import numpy as np

from mapweave.fusion.global_registration import GlobalRegistration
from mapweave.fusion.registration import LandmarkSet, RegistrationResult, SemanticRegistration


class KeyframeRegistration:
    """Semantic registration with a geometry-only fallback; see the module docstring."""

    def __init__(
        self,
        semantic: SemanticRegistration | None = None,
        geometric: GlobalRegistration | None = None,
    ) -> None:
        self.semantic = semantic or SemanticRegistration()
        self.geometric = geometric or GlobalRegistration()

    @classmethod
    def from_config(cls, cfg) -> KeyframeRegistration:
        """From a :class:`mapweave.config.FusionConfig`."""
        return cls(SemanticRegistration.from_config(cfg), GlobalRegistration.from_config(cfg))

    def register(
        self,
        src_cloud: np.ndarray,
        tgt_cloud: np.ndarray,
        src_landmarks: LandmarkSet | None = None,
        tgt_landmarks: LandmarkSet | None = None,
    ) -> RegistrationResult:
        """``T_tgt_src`` of two keyframe clouds (and their landmarks when known)."""
        tried = []
        if (
            src_landmarks is not None
            and tgt_landmarks is not None
            and len(src_landmarks)
            and len(tgt_landmarks)
        ):
            res = self.semantic.register(src_landmarks, tgt_landmarks, src_cloud, tgt_cloud)
            tried.append(res.method)
            if res.accepted:
                res.info["tried"] = tried
                return res
        res = self.geometric.register(src_cloud, tgt_cloud)
        res.info["tried"] = tried + [res.method]
        return res
