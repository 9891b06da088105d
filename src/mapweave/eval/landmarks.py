"""Text landmarks against known signs: recall, 3D position error, precision (issue 5).

The signs a session should have found (*passed* signs) come from the simulator's ground truth
(:func:`mapweave.sim.landmark_truth.passed_signs`, which also scores a simulated session end to
end: :func:`mapweave.sim.landmark_truth.evaluate_sim_session`); this module only compares
arrays and texts.

**Matching.** Texts are compared after :func:`eval_text` (accents stripped, case folded, only
letters and digits kept: 'Main St.' == 'MAIN ST'; OCR confusions such as 0/O are *not* folded,
unlike the descriptor's normalisation). A landmark and a sign are *compatible* when the edit
distance (Levenshtein) of their texts is at most ``max_edit`` (1) and their positions are at most
``match_distance`` (2 m) apart. Passed signs get landmarks one-to-one by minimum total distance
among compatible pairs (Hungarian assignment); recall = passed signs with a landmark / passed
signs, the position error of a passed sign is its distance to that landmark. Precision = text
landmarks compatible with *any* sign of the world (passed or not) / all text landmarks; a second
landmark on a sign that was read twice but not merged is counted correct for precision and
reported in ``duplicates``.

Positions must be in one frame: the caller maps the signs into the session's map frame (for the
simulator the agent's origin frame, ``inv(T_world_origin)``; the odometry's map frame is that
frame up to its drift, so the position error includes odometry error).
"""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from mapweave.errors import InputError


def eval_text(text: str) -> str:
    """Accent-free, case-folded letters and digits of ``text`` (no OCR-confusion folding)."""
    nfkd = unicodedata.normalize("NFKD", str(text))
    return "".join(c for c in nfkd if not unicodedata.combining(c) and c.isalnum()).casefold()


def edit_distance(a: str, b: str) -> int:
    """Levenshtein distance (insertions, deletions, substitutions, all cost 1)."""
    row = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        prev, row[0] = row[0], i
        for j, cb in enumerate(b, 1):
            prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + (ca != cb))
    return row[-1]


@dataclass
class LandmarkScore:
    """Result of :func:`score_text_landmarks` (see the module doc for the definitions)."""

    passed: int
    found: int
    recall: float
    errors: np.ndarray  # position error (m) of each found passed sign
    median_error: float  # nan when nothing was found
    landmarks: int  # text landmarks evaluated
    correct: int  # ... compatible with some sign
    precision: float  # nan without text landmarks
    duplicates: int  # correct landmarks beyond the first on the same sign
    matches: dict[int, int] = field(default_factory=dict)  # passed sign index -> landmark index
    wrong: list[int] = field(default_factory=list)  # landmark indices matching no sign


def _compatible(lm_pos, lm_text, sign_pos, sign_text, max_edit, match_distance):
    d = np.linalg.norm(lm_pos[:, None, :] - sign_pos[None, :, :], axis=2)
    ok = d <= match_distance
    for i, j in zip(*np.nonzero(ok), strict=True):
        ok[i, j] = edit_distance(lm_text[i], sign_text[j]) <= max_edit
    return ok, d


def score_text_landmarks(
    lm_positions: np.ndarray,
    lm_texts: list[str],
    sign_positions: np.ndarray,
    sign_texts: list[str],
    passed: list[int],
    *,
    max_edit: int = 1,
    match_distance: float = 2.0,
) -> LandmarkScore:
    """Recall, position error and precision of text landmarks against the signs.

    Positions are (M, 3) and (S, 3) in one frame; ``passed`` holds the indices of the passed
    signs (e.g. from :func:`passed_signs`).
    """
    lp = np.asarray(lm_positions, dtype=np.float64).reshape(-1, 3)
    sp = np.asarray(sign_positions, dtype=np.float64).reshape(-1, 3)
    if len(lp) != len(lm_texts) or len(sp) != len(sign_texts):
        raise InputError(
            f"{len(lp)} landmark positions for {len(lm_texts)} texts, "
            f"{len(sp)} sign positions for {len(sign_texts)} texts",
            field="texts",
        )
    passed = sorted({int(p) for p in passed})
    if any(p < 0 or p >= len(sp) for p in passed):
        raise InputError(f"passed sign index out of range 0..{len(sp) - 1}", field="passed")
    lt = [eval_text(t) for t in lm_texts]
    st = [eval_text(t) for t in sign_texts]
    ok, d = _compatible(lp, lt, sp, st, max_edit, match_distance)
    matches: dict[int, int] = {}
    if passed and len(lp):
        cost = np.where(ok[:, passed], d[:, passed], 1e6)
        rows, cols = linear_sum_assignment(cost)
        matches = {passed[c]: int(r) for r, c in zip(rows, cols, strict=True) if ok[r, passed[c]]}
    errors = np.array([d[m, s] for s, m in sorted(matches.items())], dtype=np.float64)
    correct = ok.any(axis=1)
    nearest = np.where(ok, d, np.inf).argmin(axis=1) if len(sp) else np.zeros(len(lp), int)
    dup = int(correct.sum()) - len(set(nearest[correct].tolist()))
    n_lm = len(lp)
    return LandmarkScore(
        passed=len(passed),
        found=len(matches),
        recall=len(matches) / len(passed) if passed else float("nan"),
        errors=errors,
        median_error=float(np.median(errors)) if len(errors) else float("nan"),
        landmarks=n_lm,
        correct=int(correct.sum()),
        precision=float(correct.sum() / n_lm) if n_lm else float("nan"),
        duplicates=dup,
        matches=matches,
        wrong=np.flatnonzero(~correct).tolist(),
    )
