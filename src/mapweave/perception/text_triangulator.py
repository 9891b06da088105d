"""Grouping a run's unsupported text sightings and placing them (issue 5); the ray geometry and
the acceptance tests are in :mod:`mapweave.perception.triangulation`.

**Grouping.** Sightings whose descriptors have cosine >= ``min_similarity`` (the merger's
``merge_similarity``) are one text group. First, a sighting whose ray passes within
``attach_distance`` of a LiDAR-placed landmark of the same text, in front of the camera, is
that sign seen once more without LiDAR support: it only adds to the landmark's
``observations`` (one text is often on several signs, so this is decided per ray, not per
group). In what is left of each group consistent subsets are triangulated: every pair of rays
from two different images is solved; the pair accepted by :func:`triangulate` with the most
inliers (rays whose views reproject its point within ``max_residual_px`` at a valid depth
with a consistent apparent size, at most one per image) is refitted on them all and kept (the
pair alone if the refit is rejected); its rays are removed and the search repeats on what is left
(two plates of one text, e.g. two '30' signs, give two landmarks). The views of a group are
keyframe images and the crops of the frames just before them
(:mod:`mapweave.perception.neighbours`).

A triangulated landmark's ``confidence`` is its mean OCR confidence times ``confidence_scale``
(the merger weights positions by confidence) and its ``source`` is ``"triangulated"``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from mapweave.errors import InputError
from mapweave.perception.descriptor import cosine_similarity
from mapweave.perception.triangulation import (
    RayFit,
    TextSighting,
    reproject,
    text_height,
    triangulate,
)
from mapweave.types import Landmark

log = logging.getLogger(__name__)


def _finite_ray(s: TextSighting) -> bool:
    """True when the sighting's pose, intrinsics and box give a finite ray."""
    try:
        return bool(np.all(np.isfinite(s.origin)) and np.all(np.isfinite(s.direction)))
    except (InputError, np.linalg.LinAlgError, ValueError):
        return False


@dataclass
class TextTriangulator:
    """Groups unsupported text sightings and places them (module doc: *Grouping*)."""

    min_similarity: float = 0.8
    min_parallax_deg: float = 3.0
    max_residual_px: float = 3.0
    min_depth: float = 1.0
    max_depth: float = 30.0
    max_size_ratio: float = 1.5
    attach_distance: float = 0.5
    confidence_scale: float = 0.5

    @classmethod
    def from_config(cls, cfg) -> TextTriangulator:
        """From a :class:`mapweave.config.LandmarksConfig` (its ``triangulation`` section)."""
        t = cfg.triangulation
        return cls(
            min_similarity=cfg.merge_similarity,
            min_parallax_deg=t.min_parallax_deg,
            max_residual_px=t.max_residual_px,
            min_depth=t.min_depth,
            max_depth=t.max_depth,
            max_size_ratio=t.max_size_ratio,
            attach_distance=t.attach_distance,
            confidence_scale=t.confidence_scale,
        )

    def groups(self, sightings) -> list[list[TextSighting]]:
        """Sightings grouped by descriptor similarity (greedy, in the given order)."""
        out: list[list[TextSighting]] = []
        means: list[np.ndarray] = []
        for s in sightings:
            sims = [cosine_similarity(m, s.descriptor) for m in means]
            j = int(np.argmax(sims)) if sims else -1
            if j < 0 or sims[j] < self.min_similarity:
                out.append([s])
                means.append(np.asarray(s.descriptor, np.float64))
            else:
                out[j].append(s)
                means[j] = means[j] + np.asarray(s.descriptor, np.float64)
        return out

    def attach_target(self, group, landmarks) -> int | None:
        """Index of the text landmark of similar descriptor that every ray of ``group`` passes
        within ``attach_distance`` of, at least ``min_depth`` in front of the camera (the
        nearest in the worst ray)."""
        best, best_d = None, np.inf
        for i, lm in enumerate(landmarks):
            if (
                lm.kind != "text"
                or cosine_similarity(lm.descriptor, group[0].descriptor) < self.min_similarity
            ):
                continue
            worst = 0.0
            for s in group:
                rel = np.asarray(lm.position, np.float64) - s.origin
                t = float(rel @ s.direction)
                if t < self.min_depth:  # no max_depth: LiDAR placed it, the ray only confirms
                    worst = np.inf
                    break
                worst = max(worst, float(np.linalg.norm(rel - t * s.direction)))
            if worst <= self.attach_distance and worst < best_d:
                best, best_d = i, worst
        return best

    def _fit(self, views) -> RayFit:
        return triangulate(
            views,
            min_parallax_deg=self.min_parallax_deg,
            max_residual_px=self.max_residual_px,
            min_depth=self.min_depth,
            max_depth=self.max_depth,
            max_size_ratio=self.max_size_ratio,
        )

    def _inliers(self, fit: RayFit, pair, views) -> list[int]:
        """Indices of ``views`` consistent with a pair's point: valid depth, residual and
        apparent size; at most one per image (stamp; the smallest residual: one plate is one
        line of one image)."""
        h_ref = float(
            np.mean([text_height(s.box, s.K, z) for s, z in zip(pair, fit.depths, strict=True)])
        )
        best: dict[int, tuple[float, int]] = {}
        for k, s in enumerate(views):
            uv, z = reproject(fit.point, s)
            err = float(np.linalg.norm(uv - s.pixel))
            h = text_height(s.box, s.K, z)
            if not (self.min_depth <= z <= self.max_depth and err <= self.max_residual_px):
                continue
            if max(h, h_ref) > self.max_size_ratio * max(min(h, h_ref), 1e-9):
                continue
            if s.stamp not in best or err < best[s.stamp][0]:
                best[s.stamp] = (err, k)
        return sorted(k for _, k in best.values())

    def consistent_subsets(self, group) -> list[tuple[list[TextSighting], RayFit]]:
        """Accepted triangulations of disjoint subsets of one text group (module doc)."""
        left, out = list(group), []
        while len(left) >= 2:
            best = None
            for i, j in combinations(range(len(left)), 2):
                if left[i].stamp == left[j].stamp:  # one image reads one plate once
                    continue
                fit = self._fit([left[i], left[j]])
                if not fit.ok:
                    continue
                inl = self._inliers(fit, [left[i], left[j]], left)
                key = (len(inl), -float(fit.residuals_px.max()))
                if best is None or key > best[0]:
                    best = (key, inl, (i, j), fit)
            if best is None:
                break
            _, inl, pair, fit = best
            refit = self._fit([left[k] for k in inl])
            if refit.ok:
                used = inl
                fit = refit
            else:  # the refit on all inliers failed: keep the pair alone
                log.debug("triangulation refit on %d views rejected: %s", len(inl), refit.reason)
                used = list(pair)
            out.append(([left[k] for k in used], fit))
            left = [s for k, s in enumerate(left) if k not in set(used)]
        return out

    def landmark(self, views, point) -> Landmark:
        """The triangulated landmark of ``views`` (time order: stamp/keyframe of the first)."""
        views = sorted(views, key=lambda s: s.stamp)
        top = max(views, key=lambda s: s.confidence)
        desc = np.sum([np.asarray(s.descriptor, np.float64) for s in views], axis=0)
        return Landmark(
            kind="text",
            label=top.text,
            position=np.asarray(point, np.float64),
            descriptor=(desc / max(np.linalg.norm(desc), 1e-12)).astype(np.float32),
            confidence=float(np.mean([s.confidence for s in views]) * self.confidence_scale),
            stamp=views[0].stamp,
            keyframe=views[0].keyframe,
            frame_id="map",
            observations=len(views),
            text=top.text,
            box=top.box,
            source="triangulated",
        )

    def resolve(self, sightings, landmarks) -> tuple[dict[int, int], list[tuple[Landmark, list]]]:
        """({index into ``landmarks``: extra observations}, [(new landmark, its sightings)]).

        ``landmarks`` are the LiDAR-placed ones (map frame); they are not modified."""
        attach: dict[int, int] = {}
        new, rest = [], []
        for s in sightings:
            if not _finite_ray(s):
                log.debug("sighting %r at %.3f dropped: no finite ray", s.text, s.stamp)
                continue
            j = self.attach_target([s], landmarks)
            if j is None:
                rest.append(s)
            else:
                attach[j] = attach.get(j, 0) + 1
        for group in self.groups(rest):
            for views, fit in self.consistent_subsets(group):
                lm = self.landmark(views, fit.point)
                log.debug(
                    "triangulated %r from %d views: parallax %.1f deg, max residual %.1f px",
                    lm.text, len(views), fit.parallax_deg, fit.residuals_px.max(),
                )  # fmt: skip
                new.append((lm, views))
        return attach, new
