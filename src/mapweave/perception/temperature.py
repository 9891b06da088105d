"""Probability calibration of the segmenters: temperature scaling, reliability, ECE.

A segmenter's softmax probabilities can be over- or under-confident (Guo et al., "On
calibration of modern neural networks", ICML 2017): a pixel reported at 0.99 may be right less
often than 99 % of the time. Paper 004's eq. (9) multiplies the per-observation likelihoods, so
over-confident rows saturate a voxel after a few scans and fusion (eq. 19) can no longer
correct it. Temperature scaling divides the logits by one scalar ``T`` fitted on held-out data
by minimising the negative log-likelihood; it keeps every argmax (accuracy and mIoU are
unchanged) and only sharpens (T < 1) or softens (T > 1) the rows.

On probabilities ``p`` (the shipped models end in a softmax) the same is
``softmax(log p / T)``, exact up to the floor of ``log``.

:func:`expected_calibration_error`: the sample-weighted gap between confidence and accuracy
over equal-width confidence bins (Naeini et al. 2015; 15 bins as in Guo et al.);
:func:`reliability` gives the per-bin table the reliability diagram draws.

numpy + scipy only; every function takes arrays (no files, no config).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError

#: Temperature search range; a stored temperature outside it is refused as malformed.
T_RANGE = (0.05, 20.0)
BINS = 15
_EPS = 1e-12


def _check(probs: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(probs)
    y = np.asarray(labels).reshape(-1).astype(np.int64)
    if p.ndim != 2 or len(p) != len(y):
        raise InputError(
            f"expected (N, C) probabilities and (N,) labels, got {p.shape} and {y.shape}",
            field="probabilities",
        )
    if len(y) and (y.min() < 0 or y.max() >= p.shape[1]):
        raise InputError(
            f"labels must be column indices in [0, {p.shape[1]}), got {y.min()}..{y.max()}",
            field="labels",
        )
    return p, y


def apply_temperature(probs: np.ndarray, temperature: float, axis: int = -1) -> np.ndarray:
    """``softmax(log p / T)`` along ``axis`` (float32); ``T == 1`` returns ``probs`` as is.
    Zero entries stay zero (a class the model does not output is not revived)."""
    p = np.asarray(probs)
    if temperature == 1.0:
        return p
    if not temperature > 0:
        raise InputError(f"temperature must be > 0, got {temperature}", field="temperature")
    logp = np.log(np.maximum(p, np.float32(_EPS), dtype=np.float32)) * np.float32(1 / temperature)
    logp -= logp.max(axis=axis, keepdims=True)
    e = np.exp(logp)
    e[p <= 0] = 0.0
    return (e / e.sum(axis=axis, keepdims=True)).astype(np.float32)


def nll(probs: np.ndarray, labels: np.ndarray, temperature: float = 1.0) -> float:
    """Mean negative log-likelihood (nats) of ``labels`` under ``probs`` at ``temperature``."""
    p, y = _check(probs, labels)
    q = apply_temperature(p, temperature)
    return float(-np.mean(np.log(np.maximum(q[np.arange(len(y)), y], _EPS))))


def fit_temperature(probs: np.ndarray, labels: np.ndarray) -> float:
    """The temperature minimising :func:`nll` on held-out ``probs`` (N, C) / ``labels`` (N,)
    (column indices): a bounded scalar search over log T (the NLL is convex in 1/T)."""
    from scipy.optimize import minimize_scalar

    p, y = _check(probs, labels)
    if len(y) < 100:
        raise InputError(f"need >= 100 labelled samples to fit, got {len(y)}", field="labels")
    logp = np.log(np.maximum(p.astype(np.float64), _EPS))
    rows = np.arange(len(y))

    def loss(log_t: float) -> float:
        z = logp / np.exp(log_t)
        m = z.max(axis=1, keepdims=True)
        lse = np.log(np.exp(z - m).sum(axis=1)) + m[:, 0]
        return float(np.mean(lse - z[rows, y]))

    lo, hi = np.log(T_RANGE[0]), np.log(T_RANGE[1])
    res = minimize_scalar(loss, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    return float(np.exp(res.x))


@dataclass
class Reliability:
    """Per confidence bin (``edges`` (B + 1,)): sample ``count``, mean ``confidence`` and
    ``accuracy`` (NaN in empty bins), and the expected calibration error ``ece``."""

    edges: np.ndarray
    count: np.ndarray
    confidence: np.ndarray
    accuracy: np.ndarray
    ece: float

    def to_dict(self) -> dict:
        def clean(a):
            return [None if not np.isfinite(v) else round(float(v), 5) for v in a]

        return {
            "edges": [round(float(e), 5) for e in self.edges],
            "count": [int(c) for c in self.count],
            "confidence": clean(self.confidence),
            "accuracy": clean(self.accuracy),
            "ece": round(float(self.ece), 5),
        }


def reliability(probs: np.ndarray, labels: np.ndarray, bins: int = BINS) -> Reliability:
    """The reliability table of top-1 predictions: equal-width bins of confidence in [0, 1]."""
    p, y = _check(probs, labels)
    conf = p.max(axis=1).astype(np.float64)
    right = (p.argmax(axis=1) == y).astype(np.float64)
    edges = np.linspace(0.0, 1.0, bins + 1)
    b = np.clip(np.searchsorted(edges, conf, side="right") - 1, 0, bins - 1)
    count = np.bincount(b, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_conf = np.bincount(b, conf, bins) / count
        acc = np.bincount(b, right, bins) / count
    gap = np.where(count > 0, np.abs(np.nan_to_num(acc) - np.nan_to_num(mean_conf)), 0.0)
    ece = float(np.sum(gap * count) / max(len(y), 1))
    return Reliability(edges, count, mean_conf, acc, ece)


def expected_calibration_error(probs: np.ndarray, labels: np.ndarray, bins: int = BINS) -> float:
    """ECE of the top-1 predictions over ``bins`` equal-width confidence bins."""
    return reliability(probs, labels, bins).ece


def temperature_of(meta: dict, path=None) -> float:
    """The ``calibration.temperature`` of a model's metadata (1.0 when it has none); a value
    that is not a number in :data:`T_RANGE` is an InputError naming the file and field."""
    cal = meta.get("calibration")
    if cal is None:
        return 1.0
    try:
        t = float(cal["temperature"])
    except (KeyError, TypeError, ValueError):
        t = float("nan")
    if not (np.isfinite(t) and T_RANGE[0] <= t <= T_RANGE[1]):
        raise InputError(
            f"expected a number in [{T_RANGE[0]}, {T_RANGE[1]}], got {cal!r}",
            path=path,
            field="calibration.temperature",
        )
    return t


# -- the segmenter as a sensor: its measurement model on held-out data ----------------------
#: Pseudo-count spread over each true class's row of :func:`soft_confusion` (a class seldom
#: seen in the calibration data gets a nearly flat, i.e. uninformative, row).
CONFUSION_PRIOR = 1.0


def soft_confusion(
    probs: np.ndarray, labels: np.ndarray, prior: float = CONFUSION_PRIOR
) -> np.ndarray:
    """``M`` (C, C) float64, ``M[j, k]`` = the segmenter's mean probability of class ``k`` on
    the held-out samples of true class ``j`` (a soft confusion matrix: each row sums to one),
    with ``prior`` pseudo-samples of a uniform output in every row: the measurement model
    p(output k | true class j) of the segmenter as a sensor."""
    p, y = _check(probs, labels)
    C = p.shape[1]
    m = np.zeros((C, C))
    np.add.at(m, y, p.astype(np.float64))
    return (m + prior / C) / (m.sum(axis=1, keepdims=True) + prior)


def confusion_likelihood(probs: np.ndarray, confusion: np.ndarray) -> np.ndarray:
    """The likelihood of each true class given the segmenter's output rows ``probs`` (N, C)
    under its measurement model ``confusion`` (:func:`soft_confusion`):
    ``L[j] = sum_k p_k M[j, k]`` (the output read as a soft observation), normalised over the
    classes (float32). What eq. (9)'s Bayes update multiplies in: a likelihood, so the class
    frequencies of the calibration data are not taken as a prior at every observation."""
    p = np.asarray(probs, dtype=np.float32)
    L = p @ np.asarray(confusion, dtype=np.float32).T
    s = L.sum(axis=1, keepdims=True)
    return (L / np.maximum(s, np.float32(1e-12))).astype(np.float32)


def confusion_of(meta: dict, num_classes: int, path=None) -> np.ndarray | None:
    """The ``calibration.confusion`` (C, C) of a model's metadata, None when it has none; one
    of the wrong shape or with negative / non-finite entries is an InputError."""
    cal = meta.get("calibration") or {}
    if cal.get("confusion") is None:
        return None
    try:
        m = np.asarray(cal["confusion"], dtype=np.float64)
    except (TypeError, ValueError):
        m = np.full((0,), np.nan)
    if m.shape != (num_classes, num_classes) or not np.all(np.isfinite(m)) or np.any(m < 0):
        raise InputError(
            f"expected a {num_classes} x {num_classes} matrix of non-negative numbers",
            path=path,
            field="calibration.confusion",
        )
    return m
