"""Which keyframe pairs of two agents go on to registration (paper 000 §3.4).

Instead of registering every pair, a pair is a candidate when its keyframes share semantics:
a landmark of one keyframe is shared with the other when that one holds a landmark of the
same class with descriptor cosine similarity >= ``min_similarity`` (shared text, same object
class). Common landmarks (a chain store's name, "car") would pair everything, so each shared
landmark counts with an inverse-document-frequency weight log(1 + K_b / n), n being the number
of the other agent's keyframes it is shared with. A pair needs ``min_shared`` shared landmarks;
each keyframe of agent a keeps its ``max_candidates`` best-scoring partners scoring at least
``min_ratio`` times its best. Everything is a
few matrix products over the stacked landmarks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.fusion.registration import LandmarkSet


@dataclass
class KeyframeMatches:
    """Candidate pairs (i, j) with their score (shared landmarks), best first."""

    pairs: np.ndarray  # (M, 2) keyframe indices into the two lists
    scores: np.ndarray  # (M,)
    exhaustive: int  # number of pairs exhaustive matching would register

    @property
    def saved_fraction(self) -> float:
        """Fraction of registrations avoided against exhaustive matching."""
        return 1.0 - len(self.pairs) / self.exhaustive if self.exhaustive else 0.0


def _stack(keyframes: list[LandmarkSet]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ids = np.concatenate([np.full(len(k), n) for n, k in enumerate(keyframes)] or [[]]).astype(int)
    dims = {k.descriptors.shape[1] for k in keyframes if len(k)}
    dim = dims.pop() if len(dims) == 1 else (0 if not dims else None)
    if dim is None:
        from mapweave.errors import InputError

        raise InputError("keyframes have descriptors of different sizes", field="descriptors")
    desc = np.concatenate([k.descriptors for k in keyframes if len(k)] or [np.zeros((0, dim))])
    cls = np.concatenate([k.classes for k in keyframes if len(k)] or [np.zeros(0, dtype=str)])
    return ids, desc, cls


def match_keyframes(
    kf_a: list[LandmarkSet],
    kf_b: list[LandmarkSet],
    *,
    min_similarity: float = 0.8,
    min_shared: int = 2,
    max_candidates: int = 5,
    min_ratio: float = 0.5,
) -> KeyframeMatches:
    """Semantic candidate pairs between the keyframes of agent a and agent b."""
    exhaustive = len(kf_a) * len(kf_b)
    ia, da, ca = _stack(kf_a)
    ib, db, cb = _stack(kf_b)
    if len(ia) == 0 or len(ib) == 0:
        return KeyframeMatches(np.zeros((0, 2), dtype=int), np.zeros(0), exhaustive)
    hit = ((da @ db.T) >= min_similarity) & (ca[:, None] == cb[None, :])
    onehot_b = np.zeros((len(ib), len(kf_b)))
    onehot_b[np.arange(len(ib)), ib] = 1.0
    shared = ((hit.astype(np.float64) @ onehot_b) > 0).astype(np.float64)  # (La, Kb)
    n = shared.sum(axis=1, keepdims=True)
    idf = np.log1p(len(kf_b) / np.maximum(n, 1.0))
    onehot_a = np.zeros((len(kf_a), len(ia)))
    onehot_a[ia, np.arange(len(ia))] = 1.0
    counts = onehot_a @ shared  # (Ka, Kb) shared landmarks
    score = np.where(counts >= min_shared, onehot_a @ (shared * idf), 0.0)
    k = min(max_candidates, len(kf_b))
    top = np.argsort(-score, axis=1, kind="stable")[:, :k]
    i = np.repeat(np.arange(len(kf_a)), k)
    j = top.ravel()
    best = score.max(axis=1)
    keep = (score[i, j] > 0) & (score[i, j] >= min_ratio * best[i])
    i, j = i[keep], j[keep]
    s = score[i, j]
    order = np.argsort(-s, kind="stable")
    return KeyframeMatches(np.column_stack([i, j])[order], s[order], exhaustive)


class KeyframeMatcher:
    """:func:`match_keyframes` with its options fixed (built from a config by ``from_config``)."""

    def __init__(
        self,
        *,
        min_similarity: float = 0.8,
        min_shared: int = 2,
        max_candidates: int = 5,
        min_ratio: float = 0.5,
    ) -> None:
        self.options = dict(
            min_similarity=min_similarity,
            min_shared=min_shared,
            max_candidates=max_candidates,
            min_ratio=min_ratio,
        )

    @classmethod
    def from_config(cls, cfg) -> KeyframeMatcher:
        """From a :class:`mapweave.config.FusionConfig`."""
        return cls(
            min_similarity=cfg.match_min_similarity,
            min_shared=cfg.match_min_shared,
            max_candidates=cfg.match_max_candidates,
        )

    def match(self, kf_a: list[LandmarkSet], kf_b: list[LandmarkSet]) -> KeyframeMatches:
        return match_keyframes(kf_a, kf_b, **self.options)
