"""What LiDAR a scan comes from: its pattern, rows and vertical field of view.

The range-image segmenter (:mod:`.point_segmenter`) needs to know whether a model fits the
input's sensor. :func:`estimate_geometry` finds that from one scan, trying in turn:

1. ``metadata`` -- the sensor's own beam table (an Ouster metadata JSON's
   ``beam_altitude_angles``, :func:`geometry_from_metadata`): exact, ``source="metadata"``.
2. ``ring`` -- the per-point ring/channel field: rows = ``max(ring) + 1``, each ring's
   elevation its points' median (``source="ring"``). A ring whose points spread over more than
   :data:`BEAM_SPREAD_DEG` is not a beam (a Livox driver's ``line`` 0-3 covers the whole field
   of view): such a scan goes on to step 4.
3. the scan's order -- a spinning sensor's driver that writes one ring after the other (a KITTI
   ``.bin``: HDL-64E, 64 rings of ~2000 points) starts a new ring where the azimuth wraps from
   +pi back to -pi ("scan unfolding", as in Triess et al. 2020). Runs shorter than
   :data:`MIN_RUN_FRACTION` of the scan (a ring's partial first and last columns, stray
   points) are left out; ``source="order"``.
4. the elevation histogram (``source="histogram"``) -- a spinning sensor's points pile up on
   its beams' elevations (peaks of a 0.05 deg histogram); rows = the peaks found, the field of
   view from the outermost peaks. Approximate on real scans: a real HDL-64E's lasers sit at
   different heights on the head, so near points smear off their beam's elevation and close
   beams merge (KITTI scan 0: 50 peaks for 64 beams). When no beams show (fewer than
   :data:`MIN_BEAMS` peaks, or the peaks hold under :data:`MIN_PEAK_MASS` of the points) the
   scan is a non-repetitive pattern: ``pattern="livox"``.

A Livox-style scan (Mid-360: no beams, a rosette over -7..52 deg) gets a spherical image over
its field of view (the 0.5 and 99.5 % elevation percentiles) whose pixels are square and hold
about one point of one sweep each (:meth:`SensorGeometry.projection`): with no beams there is
no natural row, and at one point per pixel the image is dense enough for 3x3 convolutions
without throwing many points away (Halton-like patterns cover the sphere evenly; a sweep of
20 000 points over 360 x 59 deg gives 58 x 352 pixels of ~1 deg).

numpy only.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np

from mapweave.errors import InputError
from mapweave.perception.range_projection import ProjectionSpec, check_points

PATTERNS = ("spinning", "livox")
SOURCES = ("metadata", "ring", "order", "histogram", "model")
#: A ring whose points' elevations spread wider (interquartile range, deg) is no beam.
BEAM_SPREAD_DEG = 1.0
#: Fewest beams a spinning sensor is taken to have (the histogram and the scan order).
MIN_BEAMS = 4
#: The elevation histogram's fine structure (Poisson chi-square per bin) above which it shows beams.
MIN_FINE_STRUCTURE = 4.0
#: A run of the scan order shorter than this share of the points is no ring.
MIN_RUN_FRACTION = 0.002
_BIN_DEG = 0.05


@dataclass(frozen=True)
class SensorGeometry:
    """A LiDAR's scan geometry: ``pattern`` spinning | livox, ``rows`` (beams; for livox the
    rows of its density-sized image), the vertical field of view (degrees, ``fov_down_deg``
    negative for a sensor that looks down), where it was found (``source``), the points of
    the scan it came from, and the beams' elevations (top first) when known."""

    pattern: str
    rows: int
    fov_up_deg: float
    fov_down_deg: float
    source: str
    points: int = 0
    beam_elevations_deg: tuple[float, ...] = field(default=(), repr=False)
    #: ring: the row (0 = top beam) of each ring id; order: of each turn of the scan order;
    #: -1 for a ring without points in the scan the geometry came from.
    ring_rows: tuple[int, ...] = field(default=(), repr=False)

    def __post_init__(self) -> None:
        if self.pattern not in PATTERNS:
            raise InputError(
                f"sensor pattern must be one of {PATTERNS}, got {self.pattern!r}", field="pattern"
            )
        if self.rows < 1 or not self.fov_down_deg < self.fov_up_deg:
            raise InputError(
                f"need rows >= 1 and fov_down < fov_up (got {self.rows}, "
                f"{self.fov_down_deg}, {self.fov_up_deg})",
                field="sensor",
            )

    def describe(self) -> str:
        """One line, e.g. ``spinning, 64 rows, +2.0..-24.8 deg (from the scan order)``."""
        how = {
            "metadata": "the sensor's metadata",
            "ring": "the ring field",
            "order": "the scan order",
            "histogram": "the elevation histogram",
            "model": "the model's metadata",
        }[self.source]
        return (
            f"{self.pattern}, {self.rows} rows, {self.fov_up_deg:+.1f}..{self.fov_down_deg:+.1f}"
            f" deg (from {how})"
        )

    def to_dict(self) -> dict:
        """The metadata form (no beam table)."""
        d = asdict(self)
        for k in ("beam_elevations_deg", "points", "ring_rows"):
            d.pop(k)
        return d

    def rows_of(self, points: np.ndarray, ring: np.ndarray | None = None) -> np.ndarray | None:
        """Each point's row from this sensor's beams (0 = the top beam, -1 unknown), for
        :func:`mapweave.perception.range_projection.project`: through the ring field
        (``source="ring"``) or the scan order's turns (``"order"``), ranked by the beams'
        elevations in the scan this geometry came from. None when the geometry has no beam
        table for the scan (histogram, metadata without a ring field, livox)."""
        lut = np.asarray(self.ring_rows, np.int64)
        if self.pattern != "spinning" or len(lut) == 0:
            return None
        if self.source == "ring":
            if ring is None:
                return None
            ids = np.asarray(ring).astype(np.int64)
        elif self.source == "order":
            ids = _turns(check_points(points))
        else:
            return None
        ok = (ids >= 0) & (ids < len(lut))
        return np.where(ok, lut[np.clip(ids, 0, len(lut) - 1)], -1)

    @classmethod
    def from_dict(cls, d: dict) -> SensorGeometry:
        keys = ("pattern", "rows", "fov_up_deg", "fov_down_deg")
        missing = [k for k in keys if k not in d]
        if missing:
            raise InputError(f"sensor geometry lacks {missing}", field="sensor")
        return cls(
            str(d["pattern"]),
            int(d["rows"]),
            float(d["fov_up_deg"]),
            float(d["fov_down_deg"]),
            str(d.get("source", "model")),
        )

    def projection(self, cols: int | None = None, **ranges) -> ProjectionSpec:
        """The range-image spec that suits this sensor. Spinning: one row per beam over the
        beams' field of view, ``cols`` columns (default 1024). Livox: square pixels of about
        one point of the sweep each over the field of view (rows even, columns a multiple of
        8, as :class:`mapweave.learning.model.RangeSegNet` needs), unless ``cols`` is given."""
        if self.pattern == "spinning":
            return ProjectionSpec(self.rows, cols or 1024, self.fov_up_deg, self.fov_down_deg,
                                  **ranges)  # fmt: skip
        return ProjectionSpec(self.rows, cols or _livox_cols(self), self.fov_up_deg,
                              self.fov_down_deg, **ranges)  # fmt: skip

    def mismatch(self, model: SensorGeometry, *, fov_tol_deg: float = 3.0) -> str | None:
        """Why a model made for the sensor ``model`` does not fit this one (None: it fits).

        The pattern must match. Spinning: the same rows (from a histogram estimate, which is
        approximate, within 30 %) and both ends of the field of view within ``fov_tol_deg``.
        Livox: the image's rows follow from the point density, so only the field of view
        counts, and only as a bound (the scan's extent within the model's, +-``fov_tol_deg``:
        a scan sees less of its field of view where nothing returns, e.g. the sky)."""
        if model.pattern != self.pattern:
            return f"the model is for a {model.pattern} sensor, the scan's is {self.pattern}"
        if self.pattern == "spinning":
            tol = 0.3 * model.rows if self.source == "histogram" else 0
            if abs(model.rows - self.rows) > tol:
                return f"the model has {model.rows} rows, the sensor {self.rows}"
            up = abs(model.fov_up_deg - self.fov_up_deg)
            down = abs(model.fov_down_deg - self.fov_down_deg)
        else:
            up = max(self.fov_up_deg - model.fov_up_deg, 0.0)
            down = max(model.fov_down_deg - self.fov_down_deg, 0.0)
        if max(up, down) > fov_tol_deg:
            return (
                f"the model's field of view is {model.fov_up_deg:+.1f}..{model.fov_down_deg:+.1f}"
                f" deg, the sensor's {self.fov_up_deg:+.1f}..{self.fov_down_deg:+.1f} deg"
            )
        return None


def _livox_cols(g: SensorGeometry) -> int:
    extent = g.fov_up_deg - g.fov_down_deg
    return max(8, 8 * round(360.0 / (extent / max(g.rows - 1, 1)) / 8))


def _livox_geometry(el: np.ndarray, n_points: int, source: str) -> SensorGeometry:
    up, down = np.percentile(el, [99.5, 0.5]) if len(el) else (1.0, -1.0)
    pixel = np.sqrt(360.0 * max(up - down, 1e-3) / max(n_points, 1))  # deg: 1 point a pixel
    rows = max(2, 2 * round((up - down) / pixel / 2))
    return SensorGeometry("livox", int(rows), float(up), float(down), source, n_points)


def _spinning(
    elevations: np.ndarray, rows: int, source: str, n: int, ids: np.ndarray | None = None
) -> SensorGeometry:
    """``elevations`` of the beams (of ring ids ``ids`` when given: their row table)."""
    el = np.asarray(elevations, np.float64)
    order = np.argsort(-el, kind="stable")
    beams = el[order]
    ring_rows: tuple[int, ...] = ()
    if ids is not None:
        lut = np.full(int(np.max(ids)) + 1, -1, np.int64)
        lut[np.asarray(ids)[order]] = np.arange(len(order))
        ring_rows = tuple(int(v) for v in lut)
    return SensorGeometry("spinning", int(rows), float(beams[0]), float(beams[-1]), source, n,
                          tuple(float(b) for b in beams), ring_rows)  # fmt: skip


def geometry_from_metadata(meta: dict | str) -> SensorGeometry | None:
    """The beam table of a sensor's metadata (a dict or JSON text): Ouster's
    ``beam_intrinsics.beam_altitude_angles`` (or the legacy top-level key), degrees; None when
    it holds none."""
    if isinstance(meta, str):
        try:
            meta = json.loads(meta)
        except ValueError as e:
            raise InputError(f"sensor metadata is not JSON ({e})", field="metadata") from e
    angles = (meta.get("beam_intrinsics") or {}).get("beam_altitude_angles")
    angles = angles if angles is not None else meta.get("beam_altitude_angles")
    if not angles:
        return None
    try:
        a = np.asarray(angles, np.float64)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.ndim != 1 or len(a) < 2 or not np.isfinite(a).all():
        raise InputError(
            f"beam_altitude_angles must be a list of >= 2 angles, got {angles!r:.80}",
            field="beam_altitude_angles",
        )
    return _spinning(a, len(a), "metadata", 0)


def elevations_deg(points: np.ndarray, min_range: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Elevation (deg) of each point and the mask of the points used (finite, beyond
    ``min_range``)."""
    p = np.asarray(points, np.float64)
    r = np.linalg.norm(p, axis=1)
    ok = np.isfinite(r) & (r > min_range)
    el = np.full(len(p), np.nan)
    el[ok] = np.degrees(np.arcsin(np.clip(p[ok, 2] / r[ok], -1, 1)))
    return el, ok


def _from_ring(el: np.ndarray, ok: np.ndarray, ring: np.ndarray) -> SensorGeometry | None:
    """Rings as beams, or None when the rings are not beams (their points spread wide)."""
    ring = np.asarray(ring).astype(np.int64)
    if len(ring) != len(el):
        raise InputError(f"{len(ring)} ring values for {len(el)} points", field="ring")
    keep = ok & (ring >= 0)
    if not keep.any():
        return None
    ids = np.unique(ring[keep])
    med, spread = [], []
    for i in ids:
        e = el[keep & (ring == i)]
        q1, q2, q3 = np.percentile(e, [25, 50, 75])
        med.append(q2)
        spread.append(q3 - q1)
    if np.median(spread) > BEAM_SPREAD_DEG:
        return None
    return _spinning(np.asarray(med), int(ids.max()) + 1, "ring", int(ok.sum()), ids)


def _from_order(points: np.ndarray, el: np.ndarray, ok: np.ndarray) -> SensorGeometry | None:
    """Rings from the scan order, or None when the order shows none: the azimuth unwrapped
    along the scan counts the turns, ring k = the k-th turn from the first point's azimuth."""
    if len(points) < 100:
        return None
    ring = _turns(points)
    if ring.max() < MIN_BEAMS - 1:
        return None
    counts = np.bincount(ring[ok])
    beams = np.flatnonzero(counts >= MIN_RUN_FRACTION * len(points))
    g = _from_ring(el, ok & np.isin(ring, beams), ring)
    if g is None or len(beams) < MIN_BEAMS:
        return None
    return SensorGeometry("spinning", len(beams), g.fov_up_deg, g.fov_down_deg, "order",
                          g.points, g.beam_elevations_deg, g.ring_rows)  # fmt: skip


def _turns(points: np.ndarray) -> np.ndarray:
    """The turn of each point along the scan order (its azimuth unwrapped from the first
    point's): the ring of a driver that writes one ring after the other."""
    p = np.asarray(points, np.float64)
    if len(p) == 0:
        return np.zeros(0, np.int64)
    turns = np.unwrap(np.arctan2(p[:, 1], p[:, 0]))
    return np.floor(np.abs(turns - turns[0]) / (2 * np.pi)).astype(np.int64)


def _from_histogram(el: np.ndarray) -> SensorGeometry | None:
    """Beams as peaks of the elevation histogram, or None when it has no fine structure.

    Fine structure: the 0.05 deg histogram against its own 1 deg smoothing, as a Poisson
    chi-square per bin (~1 for a pattern without beams, far above for beams); the peaks are
    those that stand out of that background by 3 Poisson sigmas."""
    from scipy.ndimage import gaussian_filter1d
    from scipy.signal import find_peaks

    if len(el) < 100:
        return None
    lo, hi = np.floor(el.min()) - 1, np.ceil(el.max()) + 1
    h, edges = np.histogram(el, bins=np.arange(lo, hi + _BIN_DEG, _BIN_DEG))
    h = h.astype(np.float64)
    background = gaussian_filter1d(h, 1.0 / _BIN_DEG)
    used = background > 0.5
    chi = np.mean((h[used] - background[used]) ** 2 / background[used])
    if chi < MIN_FINE_STRUCTURE:
        return None
    smooth = gaussian_filter1d(h, 1.0)
    peaks, _ = find_peaks(smooth, distance=3)
    strong = smooth[peaks] > background[peaks] + 3 * np.sqrt(np.maximum(background[peaks], 1))
    peaks = peaks[strong & (smooth[peaks] >= 3)]
    if len(peaks) < MIN_BEAMS:
        return None
    centres = edges[peaks] + 0.5 * _BIN_DEG
    return _spinning(centres, len(centres), "histogram", len(el))


def estimate_geometry(
    points: np.ndarray,
    ring: np.ndarray | None = None,
    *,
    metadata: dict | str | None = None,
    use_order: bool = True,
) -> SensorGeometry:
    """The scan's sensor geometry (see the module doc for the order of the methods).
    ``use_order=False`` skips the scan-order step (for clouds whose order means nothing)."""
    pts = check_points(points)
    if metadata is not None:
        g = geometry_from_metadata(metadata)
        if g is not None:
            return g
    el, ok = elevations_deg(pts)
    if ring is not None:
        g = _from_ring(el, ok, ring)
        if g is not None:
            return g
    if use_order and ring is None:
        g = _from_order(pts, el, ok)
        if g is not None:
            return g
    g = _from_histogram(el[ok])
    if g is not None:
        return g
    return _livox_geometry(el[ok], int(ok.sum()), "histogram")
