"""SemanticKITTI -> cityscapes19 truth, per-class scores over listed classes, and the voxel-label
agreement of a map with labelled scans (hand-built maps; the real sample when present)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.eval.kitti_labels import score_classes, to_cityscapes
from mapweave.eval.voxel_labels import truth_ids, voxel_label_agreement

SEQ00 = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "semantickitti"
SEQ00 = SEQ00 / "sequences" / "00"
needs_seq00 = pytest.mark.skipif(
    not (SEQ00 / "labels").is_dir(), reason="../shared/data/semantickitti not present"
)

# cityscapes19 ids, by hand from data/labelsets.yaml
ROAD, SIDEWALK, BUILDING, POLE, VEG, TERRAIN, CAR, RIDER = 0, 1, 2, 5, 8, 9, 13, 12


def test_raw_ids_to_cityscapes_by_hand():
    # raw: car, moving-car, road, lane-marking, parking, sidewalk, building, vegetation,
    # trunk, terrain, pole, traffic-sign, unlabeled, other-object, moving-motorcyclist;
    # an instance id in the upper bits must not matter
    raw = np.array([10, 252, 40, 60, 44, 48, 50, 70, 71, 72, 80, 81, 0, 99, 255])
    raw[0] |= 7 << 16
    want = [CAR, CAR, ROAD, ROAD, 255, SIDEWALK, BUILDING, VEG, VEG, TERRAIN, POLE, 7, 255, 255]
    assert to_cityscapes(raw, "raw").tolist() == [*want, RIDER]
    assert to_cityscapes(np.array([1, 9, 16, 12]), "semantickitti").tolist() == [CAR, 0, VEG, 255]
    assert to_cityscapes(np.array([3, 4]), "cityscapes19").tolist() == [3, 4]
    with pytest.raises(InputError, match="label space"):
        to_cityscapes(raw, "kitti")


def test_score_classes_by_hand():
    # truth: 4 road, 2 car, 1 person (not listed: dropped), 1 ignored (dropped)
    truth = np.array([ROAD] * 4 + [CAR] * 2 + [11, 255])
    # predictions: road right 3x, one road as sky (10, unlisted: a miss, not dropped),
    # one car right, one car as road; the dropped points' predictions do not count
    pred = np.array([ROAD, ROAD, ROAD, 10, CAR, ROAD, CAR, CAR])
    res = score_classes(truth, pred, ("road", "car"))
    # road: TP 3, FN 1 (sky), FP 1 (the car) -> 3/5; car: TP 1, FN 1, FP 0 -> 1/2
    assert res.iou == pytest.approx({"road": 0.6, "car": 0.5})
    assert res.miou == pytest.approx(0.55)
    assert res.points == 6 and res.accuracy == pytest.approx(4 / 6)
    with pytest.raises(InputError, match="neither truth nor prediction"):
        score_classes(truth, pred, ("road", "car", "building"))
    with pytest.raises(InputError, match="predictions"):
        score_classes(truth, pred[:-1], ("road",))


def _cube_points(centre, n, rng, half=0.09):
    return np.asarray(centre) + rng.uniform(-half, half, (n, 3))


def test_voxel_agreement_hand_built_map():
    rng = np.random.default_rng(0)
    vs = 0.2
    centres = np.array([[0.1, 0.1, 0.1], [0.3, 0.1, 0.1], [0.5, 0.1, 0.1], [0.7, 0.1, 0.1]])
    labels = np.array([ROAD, CAR, BUILDING, -1])  # the last voxel has no class
    pts, tru = [], []
    for c, cls in (
        (centres[0], [ROAD] * 5),  # agrees
        (centres[1], [ROAD] * 3 + [CAR] * 2),  # majority road, labelled car: disagrees
        (centres[2], [BUILDING] * 2 + [255] * 6),  # ignored points do not outvote
        (centres[3], [VEG] * 4),  # truth but no class: lowers coverage only
    ):
        pts.append(_cube_points(c, len(cls), rng))
        tru += cls
    pts.append(np.array([[5.0, 5.0, 5.0]]))  # far from every voxel: outside the map
    tru.append(CAR)
    res = voxel_label_agreement(
        centres,
        labels,
        vs,
        np.concatenate(pts),
        np.array(tru),
        classes=("road", "building", "car"),
    )
    assert res.voxels_with_truth == 4 and res.voxels_compared == 3
    assert res.agreement == pytest.approx(2 / 3)
    assert res.coverage == pytest.approx(3 / 4)
    # points on labelled voxels: 5 road ok, 3 road + 2 car in the car voxel (2 ok), 2 building
    assert res.point_agreement == pytest.approx((5 + 2 + 2) / 12)
    assert res.points_total == 17 and res.points_in_map == 16
    assert res.per_class_agreement == pytest.approx({"road": 0.5, "building": 1.0})
    # voxel IoU: road TP 1, FN 1 (labelled car); car no truth voxel, FP 1 -> 0; building 1
    assert res.classes.iou == pytest.approx({"road": 0.5, "building": 1.0, "car": 0.0})


def test_voxel_agreement_rotated_grid_and_ties():
    # a submap rendered at a rotated anchor: centres off the world grid
    rng = np.random.default_rng(1)
    a = np.deg2rad(30)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    local = np.array([[0.1, 0.1, 0.1], [0.3, 0.1, 0.1]])
    centres = local @ R.T + [10.0, -3.0, 1.0]
    p0 = _cube_points(local[0], 6, rng, 0.05) @ R.T + [10.0, -3.0, 1.0]
    p1 = _cube_points(local[1], 4, rng, 0.05) @ R.T + [10.0, -3.0, 1.0]
    truth = np.array([POLE] * 6 + [CAR, CAR, ROAD, ROAD])  # voxel 1: a tie -> the smaller id
    res = voxel_label_agreement(centres, np.array([POLE, ROAD]), 0.2, np.vstack([p0, p1]), truth)
    assert res.agreement == 1.0 and res.points_in_map == 10


def test_voxel_agreement_bad_input():
    c = np.zeros((2, 3))
    with pytest.raises(InputError, match="lengths differ"):
        voxel_label_agreement(c, np.zeros(3), 0.2, np.zeros((1, 3)), np.zeros(1))
    with pytest.raises(InputError, match="voxel_size"):
        voxel_label_agreement(c, np.zeros(2), 0.0, np.zeros((1, 3)), np.zeros(1))
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        voxel_label_agreement(c, np.zeros(2), 0.2, np.zeros((1, 2)), np.zeros(1))
    with pytest.raises(InputError, match="cannot be compared"):
        truth_ids(np.zeros(3), "garage8", "cityscapes19")


@pytest.mark.slow
@needs_seq00
def test_map_label_agreement_on_the_real_sample(tmp_path):
    """A map whose classes are the scans' own labels (point_segmentation.source labels,
    confidence 1, the input's label set semantickitti): nearly every compared voxel agrees
    with its majority truth; the rest are voxels at class borders, where the map's label is
    the fused evidence of three scans (odometry error moves points across voxels)."""
    from mapweave.config import MapweaveConfig
    from mapweave.eval.voxel_labels import map_label_agreement
    from mapweave.pipeline.agent import AgentPipeline

    cfg = MapweaveConfig()
    cfg.point_segmentation.source = "labels"
    cfg.point_segmentation.confidence = 1.0
    cfg.odometry.use_imu = False
    cfg.sync.expect_imu = False
    pipe = AgentPipeline.from_config(cfg, mapping=True, every_frame=True, perception=False)
    out = tmp_path / "s"
    pipe.run(SEQ00, out=out)
    res = map_label_agreement(out)
    assert res.voxels_compared > 20_000
    assert res.coverage > 0.95
    assert res.agreement > 0.9
