"""Perception (paper 000 §3.2): text detection recall, words read, dim frames, time per stage.

Reference system: rapidocr called directly with its own defaults (the bundled models, its
default 0.5 text score, no mapweave preprocessing), on the same images in the same run.

- ``icdar_recall``: ten real ICDAR 2015 street photos (../shared/data/text_photos/icdar2015, read
  in place), with and without mapweave's preprocessing. A ground-truth polygon not marked
  ``ignore`` is found when a text line's polygon overlaps it with IoU >= 0.5 (one-to-one,
  greedy by IoU; polygons made convex by their hull, an approximation for the rare non-convex
  quadrilateral). Precision leaves out lines matching an ``ignore`` region, as ICDAR does.
- ``sign_words``: share of the obvious words (chosen by eye) read in the sign photos.
- ``dim_ocr_recall``: synthetic dim frames made like the simulator's camera (sRGB albedo to
  linear, indoor light, auto-exposure gain capped at 1.6, gamma 1/2.2, 2 DN read noise): a text
  plate on a wall; a sign counts when a line is within edit distance 1 of its text. Measured
  with the default preprocessing against none (the reference there).
- ``*_time``: mean wall seconds per 1280x720 photo and stage, 2 inference threads (the 2-core
  target); ``landmarks`` places every text line from a 32k-point synthetic cloud. Wall time
  grows with other load on the machine; ``ocr_cpu_time`` (CPU seconds of this process, both
  threads) is the load-independent figure: on two idle cores wall ~ cpu / 2 at best.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from bench.common import machine as common_machine
from bench.common import result

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "text_photos"
SIGN_WORDS = {
    "demo_text_det.jpg": ["OCTAVIA", "HILL", "SOCIAL", "REFORMER", "ARMY", "CADETS"],
    "demo_text_ocr.jpg": ["ALL YEAR", "ROUND", "SALE", "OCBC", "BANK"],
    "demo_text_recog.jpg": ["STAR"],  # curved letters on a shop window
    "french.jpg": ["MAIRIE", "LOUVRE", "PALAIS", "MUSEE", "DECORATIFS", "THEATRE", "ROYAL"],
}
DIM_SIGNS = [
    "ROOM B-214",
    "EXIT 7",
    "MAIN STREET",
    "OAK AVENUE 12",
    "PLATFORM 9",
    "STOP",
    "LEVEL -2",
    "GATE 41",
    "BAKER ST 221",
    "CAFE ROMA",
    "NO PARKING",
    "ZONE C",
]
PLATES = [
    ((20, 110, 60), (255, 255, 255)),
    ((25, 60, 150), (255, 255, 255)),
    ((240, 230, 200), (30, 30, 30)),
    ((250, 250, 250), (20, 20, 20)),
]


def polygon_iou(a: np.ndarray, b: np.ndarray) -> float:
    import cv2

    ha = cv2.convexHull(np.asarray(a, np.float32).reshape(-1, 1, 2))
    hb = cv2.convexHull(np.asarray(b, np.float32).reshape(-1, 1, 2))
    inter, _ = cv2.intersectConvexConvex(ha, hb)
    union = cv2.contourArea(ha) + cv2.contourArea(hb) - inter
    return float(inter / union) if union > 0 else 0.0


def match_counts(preds: list, gts: list, ignore: list) -> tuple[int, int, int]:
    """(matched ground truth, ground truth, predictions not on ignore regions)."""
    pairs = sorted(
        ((polygon_iou(p, g), i, j) for i, p in enumerate(preds) for j, g in enumerate(gts)),
        reverse=True,
    )
    used_p, used_g = set(), set()
    for iou, i, j in pairs:
        if iou >= 0.5 and i not in used_p and j not in used_g:
            used_p.add(i)
            used_g.add(j)
    free = [p for i, p in enumerate(preds) if i not in used_p]
    cared = sum(1 for p in free if not any(polygon_iou(p, g) >= 0.5 for g in ignore))
    return len(used_g), len(gts), len(used_p) + cared


def _icdar(limit: int):
    doc = json.loads((DATA / "icdar2015" / "textdet_test.json").read_text())
    for item in doc["data_list"][:limit]:
        polys = [
            (np.array(i["polygon"], float).reshape(-1, 2), i["ignore"]) for i in item["instances"]
        ]
        yield (
            DATA / "icdar2015" / Path(item["img_path"]).name,
            [p for p, ign in polys if not ign],
            [p for p, ign in polys if ign],
        )


def _rgb(path: Path) -> np.ndarray:
    import cv2

    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def _reference_engine():
    import rapidocr

    return rapidocr.RapidOCR(params={"Global.log_level": "error"})


def _reference_polys(engine, rgb):
    import cv2

    res = engine(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return [] if getattr(res, "boxes", None) is None else [np.asarray(b) for b in res.boxes]


def _timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t


def _fake_cloud(n=32000, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform([2, -20, -2], [40, 20, 6], (n, 3))
    uv = np.stack([640 - 600 * pts[:, 1] / pts[:, 0], 360 - 600 * pts[:, 2] / pts[:, 0]], 1)
    return pts, uv, (uv[:, 0] >= 0) & (uv[:, 0] < 1280) & (uv[:, 1] >= 0) & (uv[:, 1] < 720)


def _icdar_rows(stages, ref, limit: int) -> tuple[dict, dict]:
    from mapweave.perception.landmarks import LandmarkBuilder

    pre, rec, fid = stages
    builder, cloud = LandmarkBuilder(), _fake_cloud()
    counts = {"ours": np.zeros(3), "ref": np.zeros(3), "plain": np.zeros(3)}
    times: dict[str, list[float]] = {
        k: [] for k in ("preprocess", "ocr", "fiducials", "landmarks", "ref", "ocr_cpu", "ref_cpu")
    }
    for path, gts, ign in _icdar(limit):
        rgb = _rgb(path)
        img, t = _timed(pre, rgb)
        times["preprocess"].append(t)
        c = time.process_time()
        texts, t = _timed(rec.read, img)
        times["ocr"].append(t)
        times["ocr_cpu"].append(time.process_time() - c)
        times["fiducials"].append(_timed(fid.detect, img)[1])
        t = time.perf_counter()
        builder.build(*cloud, texts=texts)
        times["landmarks"].append(time.perf_counter() - t)
        c = time.process_time()
        ref_polys, t = _timed(_reference_polys, ref, rgb)
        times["ref"].append(t)
        times["ref_cpu"].append(time.process_time() - c)
        counts["ours"] += match_counts([r.polygon for r in texts], gts, ign)
        counts["plain"] += match_counts([r.polygon for r in rec.read(rgb)], gts, ign)
        counts["ref"] += match_counts(ref_polys, gts, ign)
    return counts, {k: float(np.mean(v)) for k, v in times.items()}


def _levenshtein(a: str, b: str) -> int:
    d = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        prev, d[0] = d[0], i
        for j, cb in enumerate(b, 1):
            prev, d[j] = d[j], min(d[j] + 1, d[j - 1] + 1, prev + (ca != cb))
    return d[-1]


def dim_frame(text: str, plate, light: float, rng, text_px: int = 16) -> np.ndarray:
    """A 480x270 frame of a text plate on a grey wall, exposed like the simulator's camera."""
    import cv2

    img = np.full((270, 480, 3), (90, 85, 80), np.uint8)
    scale = text_px / 22.0
    thick = max(1, int(round(2 * scale)))
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    x0, y0 = int(rng.integers(20, 440 - tw)), int(rng.integers(40, 210))
    cv2.rectangle(img, (x0 - 10, y0 - th - 10), (x0 + tw + 10, y0 + 12), plate[0], -1)
    cv2.putText(img, text, (x0, y0), cv2.FONT_HERSHEY_SIMPLEX, scale, plate[1], thick, cv2.LINE_AA)
    rad = (img / 255.0) ** 2.2 * light
    gain = float(np.clip(0.30 / (rad.mean() + 1e-6), 0.5, 1.6)) * np.exp(rng.normal(0, 0.05))
    out = 255.0 * np.clip(gain * rad, 0, 1) ** (1 / 2.2) + rng.normal(0, 2.0, rad.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _dim_recall(rec, pre, light: float, n: int) -> tuple[float, float]:
    from mapweave.perception.descriptor import normalize_text

    rng = np.random.default_rng(0)
    hits = np.zeros(2)
    for i, text in enumerate(DIM_SIGNS[:n]):
        frame = dim_frame(text, PLATES[i % len(PLATES)], light, rng)
        for k, img in enumerate((pre(frame), frame)):
            found = [normalize_text(r.text) for r in rec.read(img)]
            hits[k] += any(_levenshtein(f, normalize_text(text)) <= 1 for f in found)
    return hits[0] / n, hits[1] / n


def _sign_share(rec, pre) -> tuple[float, float]:
    from mapweave.perception.descriptor import normalize_text

    found = total = 0
    for name, words in SIGN_WORDS.items():
        text = normalize_text(" ".join(r.text for r in rec.read(pre(_rgb(DATA / "signs" / name)))))
        found += sum(normalize_text(w) in text for w in words)
        total += len(words)
    return found / total, float(total)


def _row(name, value, unit, reference, ref_value, machine):
    return result(name, value, unit, reference, ref_value, machine=machine)


def run(quick: bool) -> list[dict]:
    from mapweave.perception.fiducials import FiducialDetector
    from mapweave.perception.ocr import RapidOcrRecognizer
    from mapweave.perception.preprocess import Preprocessor

    if not (DATA / "icdar2015" / "textdet_test.json").is_file():
        return []  # the real photos live only in the development checkout
    machine = f"{common_machine()}, 2 threads"
    pre, rec = Preprocessor(), RapidOcrRecognizer(threads=2)
    fid, ref = FiducialDetector(), _reference_engine()
    counts, times = _icdar_rows((pre, rec, fid), ref, limit=5 if quick else 10)
    rows = []
    (rm, rg, rp) = counts["ref"]
    for key, suffix in (("ours", ""), ("plain", "_no_preprocess")):
        m, g, p = counts[key]
        rows += [
            _row(
                f"perception_icdar_recall{suffix}",
                m / g,
                "fraction",
                "rapidocr defaults",
                rm / rg,
                machine,
            ),
            _row(
                f"perception_icdar_precision{suffix}",
                m / max(p, 1),
                "fraction",
                "rapidocr defaults",
                rp and rm / rp,
                machine,
            ),
        ]
    ours, _ = _sign_share(rec, pre)
    plain, _ = _sign_share(rec, Preprocessor(equalize="none", blur_sigma=0))
    rows.append(_row("perception_sign_words", ours, "fraction", "no preprocessing", plain, machine))
    for light in (0.03,) if quick else (0.10, 0.015):
        with_pre, without = _dim_recall(rec, pre, light, 6 if quick else len(DIM_SIGNS))
        rows.append(
            _row(
                f"perception_dim_ocr_recall_light{light}",
                with_pre,
                "fraction",
                "no preprocessing",
                without,
                machine,
            )
        )
    for stage in ("preprocess", "ocr", "fiducials", "landmarks"):
        rows.append(
            _row(
                f"perception_{stage}_time",
                times[stage],
                "s",
                "rapidocr defaults (whole OCR call)",
                times["ref"],
                machine,
            )
        )
    rows.append(
        _row(
            "perception_ocr_cpu_time",
            times["ocr_cpu"],
            "cpu-s",
            "rapidocr defaults (whole OCR call)",
            times["ref_cpu"],
            machine,
        )
    )
    total = sum(times[s] for s in ("preprocess", "ocr", "fiducials", "landmarks"))
    rows.append(
        _row(
            "perception_total_time",
            total,
            "s",
            "rapidocr defaults (whole OCR call)",
            times["ref"],
            machine,
        )
    )
    return rows


if __name__ == "__main__":
    import sys

    for r in run(quick="--full" not in sys.argv):
        print(r)
