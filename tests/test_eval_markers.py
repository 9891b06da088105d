"""Marker detection, matching and paper 000's error table on synthetic clouds."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mapweave.errors import InputError
from mapweave.eval.files import read_markers_json, read_pair_distances_csv
from mapweave.eval.markers import (
    PairError,
    detect_markers,
    match_markers,
    pair_errors,
    summarize,
    truth_from_positions,
)
from mapweave.geometry import make_pose, transform_points

MARKERS = {
    "A": [0.0, 0.0, 0.5],
    "B": [3.0, 4.0, 0.5],
    "C": [8.0, 1.0, 1.5],
    "D": [5.0, 7.0, 2.0],
}


def synthetic_cloud(rng, markers=MARKERS, per_marker=40, background=20000):
    """Dim floor and wall points plus a 10 cm square of bright tape around each marker."""
    floor = np.c_[
        rng.uniform(-2, 10, background),
        rng.uniform(-2, 10, background),
        rng.normal(0, 0.01, background),
    ]
    pts, inten = [floor], [rng.uniform(0, 40, background)]
    for p in markers.values():
        patch = (
            np.asarray(p) + np.c_[rng.uniform(-0.05, 0.05, (per_marker, 2)), np.zeros(per_marker)]
        )
        pts.append(patch)
        inten.append(rng.uniform(200, 255, per_marker))
    return np.vstack(pts), np.concatenate(inten)


def test_detect_markers_finds_each_tape_at_its_centroid():
    rng = np.random.default_rng(0)
    pts, inten = synthetic_cloud(rng)
    # a few isolated bright returns (speckle) must not become markers
    pts = np.vstack([pts, [[9.0, 9.0, 0.0], [-1.0, 9.0, 0.0]]])
    inten = np.concatenate([inten, [250.0, 250.0]])
    det = detect_markers(pts, inten, threshold=150.0)
    assert len(det) == 4
    truth = np.array(list(MARKERS.values()))
    for c in det.centroids:
        assert np.min(np.linalg.norm(truth - c, axis=1)) < 0.02
    assert np.all(det.sizes == 40)


def test_match_after_alignment_recovers_names_and_distances():
    rng = np.random.default_rng(1)
    pts, inten = synthetic_cloud(rng)
    T_map_world = make_pose(Rotation.from_euler("z", 8, degrees=True).as_matrix(), [0.3, -0.2, 0])
    det = detect_markers(transform_points(T_map_world, pts), inten, threshold=150.0)
    m = match_markers(det.centroids, MARKERS, align=True, max_distance=1.0)
    assert sorted(m.names) == ["A", "B", "C", "D"]
    assert m.unmatched == []
    assert np.all(m.residuals < 0.02)
    rows = pair_errors(m.as_dict(), truth_from_positions(MARKERS, [("A", "B")]))
    assert rows[0].truth == pytest.approx(5.0)  # (3, 4, 0) apart
    assert rows[0].measured == pytest.approx(5.0, abs=0.02)  # rigid motion keeps distances


def test_match_without_alignment_leaves_far_markers_unmatched():
    det = np.array([[0.05, 0.0, 0.5], [3.0, 4.1, 0.5]])
    m = match_markers(det, MARKERS, max_distance=0.3)
    assert m.names == ["A", "B"]
    assert sorted(m.unmatched) == ["C", "D"]


def test_paper_equations_5_and_6():
    # first row of paper 000's Table 1: truth 5.56 m, measured 5.78 m
    r = PairError("M1", "M2", 5.56, 5.78)
    assert r.absolute == pytest.approx(0.22)
    assert r.relative == pytest.approx(0.22 / 5.56 * 100)
    assert r.signed == pytest.approx(0.22)
    s = PairError("M3", "M4", 7.58, 7.45)
    assert s.signed == pytest.approx(-0.13)
    assert s.absolute == pytest.approx(0.13)
    summary = summarize([r, s])
    assert summary["mean_abs_m"] == pytest.approx((0.22 + 0.13) / 2)
    assert summary["max_rel_pct"] == pytest.approx(0.22 / 5.56 * 100)
    assert summary["rmse_m"] == pytest.approx(np.sqrt((0.22**2 + 0.13**2) / 2))


def test_pair_errors_from_measured_csv(tmp_path):
    csv_path = tmp_path / "distances.csv"
    csv_path.write_text("name_a,name_b,distance_m\nA,B,5.1\nA,Z,3.0\n")
    truth = read_pair_distances_csv(csv_path)
    rows = pair_errors({"A": [0, 0, 0], "B": [3, 4, 0]}, truth)
    assert len(rows) == 1  # Z not in the map
    assert rows[0].absolute == pytest.approx(0.1)
    assert rows[0].relative == pytest.approx(0.1 / 5.1 * 100)


def test_markers_json_and_errors(tmp_path):
    p = tmp_path / "markers.json"
    p.write_text(
        json.dumps(
            {
                "format_version": 1,
                "markers": [{"name": k, "position": v} for k, v in MARKERS.items()],
                "pairs": [["A", "C"]],
            }
        )
    )
    pos, pairs = read_markers_json(p)
    assert pairs == [("A", "C")]
    assert truth_from_positions(pos, pairs)[("A", "C")] == pytest.approx(np.sqrt(64 + 1 + 1))
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(InputError, match="header"):
        read_pair_distances_csv(bad)
    bad.write_text("name_a,name_b,distance_m\nA,B,-1\n")
    with pytest.raises(InputError, match="positive"):
        read_pair_distances_csv(bad)
    p.write_text(json.dumps({"markers": [{"name": "A"}]}))
    with pytest.raises(InputError, match="position"):
        read_markers_json(p)


def test_table1_layout():
    from mapweave.eval.markers import table1_rows

    rows = table1_rows(
        {
            "1": [PairError("a", "b", 5.56, 5.78), PairError("c", "d", 7.58, 7.45)],
            "2": [PairError("e", "f", 7.94, 7.43)],
        }
    )
    assert [r["Experiment"] for r in rows] == ["1", "", "2"]
    assert rows[0]["Absolute Error(m)"] == 0.22 and rows[0]["Relative Error(%)"] == 3.96
    assert rows[1]["Absolute Error(m)"] == -0.13 and rows[1]["Relative Error(%)"] == 1.72
    assert rows[2]["Relative Error(%)"] == 6.42  # 0.51 / 7.94, as printed in the paper
