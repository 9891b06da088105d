"""Paper 000 eq. (1) variants on the synthetic street of tests/test_fusion_registration.py.

Error of ``SemanticRegistration``'s result against the true pose over random trials, for the
solver (``fusion.landmark_solver``) and what the landmark pose is (``fusion.landmark_pose``);
the table of docs/fusion.md "Landmark registration (paper 000 eq. 1)". Usage:
``.venv/bin/python scripts/eq1_landmark_registration.py [trials=30] [landmark noise m=0.15]``
(about 30 s for 30 trials on 2 shared cores).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from mapweave.fusion.registration import SemanticRegistration  # noqa: E402
from mapweave.geometry import inv, make_pose, pose_distance, so3_exp, transform_points  # noqa: E402
from test_fusion_registration import observed_from, street_landmarks, structured_cloud  # noqa: E402

VARIANTS = (  # (solver, landmark_pose, with clouds)
    ("trf_soft_l1", "seed", False),
    ("lm", "seed", False),
    ("trf_soft_l1", "seed", True),
    ("lm", "seed", True),
    ("lm", "final", True),
)


def main(trials: int, noise: float) -> None:
    errs = {v: [] for v in VARIANTS}
    accepted = dict.fromkeys(VARIANTS, 0)
    for trial in range(trials):
        rng = np.random.default_rng(100 + trial)
        rot = [rng.normal(0, 0.03), rng.normal(0, 0.03), rng.uniform(-np.pi, np.pi)]
        T = make_pose(so3_exp(rot), [rng.uniform(-8, 8), rng.uniform(-3, 3), rng.normal(0, 0.3)])
        cloud = structured_cloud(rng)
        tgt_cloud = cloud[rng.random(len(cloud)) < 0.7]
        src_cloud = transform_points(inv(T), cloud[rng.random(len(cloud)) < 0.7])
        tgt = street_landmarks(rng)
        src = observed_from(tgt, T, rng, noise=noise)
        for v in VARIANTS:
            solver, pose, clouds = v
            reg = SemanticRegistration(solver=solver, landmark_pose=pose)
            r = reg.register(src, tgt, src_cloud, tgt_cloud) if clouds else reg.register(src, tgt)
            errs[v].append(pose_distance(r.T_tgt_src, T))
            accepted[v] += bool(r.accepted)
    print(f"{trials} trials, landmark noise {noise} m: error against the true pose")
    for v, e in errs.items():
        e = np.array(e)
        t, r = e[:, 0], np.rad2deg(e[:, 1])
        name = f"{v[0]}/{v[1]}" + ("" if v[2] else " (landmarks only)")
        print(
            f"{name:32s} accepted {accepted[v]}/{trials}  t median {np.median(t):.4f} "
            f"max {t.max():.4f} m  r median {np.median(r):.4f} max {r.max():.4f} deg"
        )


if __name__ == "__main__":
    main(
        int(sys.argv[1]) if len(sys.argv) > 1 else 30,
        float(sys.argv[2]) if len(sys.argv) > 2 else 0.15,
    )
