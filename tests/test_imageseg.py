"""The image segmenter (mapweave.perception.image_segmenter): the shipped ONNX model on
held-out simulator frames, user ONNX models with label maps, bad inputs. No torch needed."""

from __future__ import annotations

import json
import shutil
from functools import cache

import numpy as np
import pytest

from mapweave.config import MapweaveConfig
from mapweave.errors import ConfigError, InputError
from mapweave.labels import load_labelset
from mapweave.perception.image_segmenter import OnnxImageSegmenter, shipped_image_model
from mapweave.perception.source_registry import source_from_config
from mapweave.types import CameraFrame

CITY = load_labelset("cityscapes19")
TEST_SEED = 23  # never used in training (seeds 1-8), validation (9) or the bench (11)


@cache
def held_out() -> dict:
    """Three full-resolution urban-canyon frames of seed 23 with the simulator's labels."""
    from mapweave.learning.imageseg_data import simulate_frames

    return simulate_frames("urban-canyon", TEST_SEED, 1, duration=9.0, every=3.0, scale=1)


@cache
def urban() -> OnnxImageSegmenter:
    return OnnxImageSegmenter("urban", num_classes=19, threads=1)


def _cfg(**seg) -> MapweaveConfig:
    return MapweaveConfig.model_validate({"mapping": {"segmentation": seg}})


def test_shipped_model_gives_probability_maps():
    seg = urban()
    meta = json.loads(shipped_image_model("urban").with_suffix(".json").read_text())
    img = held_out()["images"][0]
    p = seg.segment(img)
    assert p.shape == (meta["input"]["height"], meta["input"]["width"], 19)
    assert p.dtype == np.float32 and p.min() >= 0
    np.testing.assert_allclose(p.sum(axis=2), 1.0, atol=1e-4)
    assert seg.labelset.name == "cityscapes19" and seg.num_classes == 19


def test_shipped_model_beats_chance_on_held_out_frames():
    """Pixel accuracy against the simulator's label image (subsampled to the model's output
    grid) well above the majority-class rate and above a loose absolute floor."""
    d, seg = held_out(), urban()
    hits = total = majority = 0
    for img, lab in zip(d["images"], d["labels"], strict=True):
        pred = seg.predict(img)
        s = lab.shape[0] // pred.shape[0]
        gt = lab[::s, ::s]
        hits += int((pred == gt).sum())
        total += gt.size
        majority += int(np.bincount(gt.ravel()).max())
    acc = hits / total
    assert acc > 0.75, acc
    assert acc > majority / total + 0.2, (acc, majority / total)


def test_config_selects_the_shipped_model_and_the_projection_consumes_it():
    """Points on the rendered surfaces (from the simulator's range image) take the classes
    the segmenter gives their pixels; most of them are the simulator's classes."""
    from mapweave.geometry import inv
    from mapweave.perception.projection import SemanticProjector
    from mapweave.sim.camera import (
        AutoExposure,
        default_T_cam_lidar,
        pinhole,
        pixel_rays,
        render,
    )
    from mapweave.sim.scenarios import build_scene

    source = source_from_config(_cfg(source="onnx", model="urban", threads=1))
    assert isinstance(source, OnnxImageSegmenter)
    scene = build_scene("urban-canyon", TEST_SEED)
    cam = pinhole(512, 384, 80.0, default_T_cam_lidar())
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # look along +x
    T_world_cam[:3, 3] = [2.0, 0.0, 1.6]
    r = render(scene.world, cam, T_world_cam)
    pix = np.flatnonzero(np.isfinite(r["range"].ravel()))[::37]
    pts_cam = pixel_rays(cam)[pix] * r["range"].ravel()[pix, None]
    pts = (inv(cam.T_cam_lidar) @ np.c_[pts_cam, np.ones(len(pix))].T).T[:, :3]
    img = AutoExposure().expose(r["radiance"], np.random.default_rng(0))
    frame = CameraFrame(stamp=0.0, image=img, camera=cam, labels=None)
    cloud = SemanticProjector().label(pts, cam, source.probabilities(frame))
    assert cloud.mask.mean() > 0.8
    agree = (cloud.labels == r["labels"].ravel()[pix])[cloud.mask].mean()
    assert agree > 0.7, agree


def _user_copy(tmp_path):
    """The shipped ONNX graph without its metadata: what a user model looks like."""
    onnx_path = tmp_path / "user.onnx"
    shutil.copy(shipped_image_model("urban"), onnx_path)
    meta = json.loads(shipped_image_model("urban").with_suffix(".json").read_text())
    return onnx_path, meta


def test_user_model_with_a_yaml_label_map_matches_the_shipped_model(tmp_path):
    onnx_path, meta = _user_copy(tmp_path)
    lm = tmp_path / "labels.yaml"
    lm.write_text(
        json.dumps(
            dict(names=meta["class_names"], mean=meta["input"]["mean"], std=meta["input"]["std"])
        )
    )
    user = OnnxImageSegmenter(onnx_path, label_map=lm, num_classes=19, threads=1)
    img = held_out()["images"][1]
    # the user's model has no calibration: the shipped one's raw softmax (T = 1)
    raw = OnnxImageSegmenter("urban", num_classes=19, threads=1, temperature=1.0)
    np.testing.assert_allclose(user.segment(img), raw.segment(img), atol=1e-5)


def test_user_label_map_order_and_dropped_channels(tmp_path):
    """Channel k goes to the column of the class the label map names for it; an 'ignore'
    channel is dropped and the rest renormalised."""
    onnx_path, meta = _user_copy(tmp_path)
    names = list(meta["class_names"])
    names[0], names[2] = names[2], names[0]  # claim channel 0 is building and 2 is road
    names[10] = "ignore"  # drop sky
    lm = tmp_path / "names.yaml"
    lm.write_text(
        json.dumps(dict(names=names, mean=meta["input"]["mean"], std=meta["input"]["std"]))
    )
    user = OnnxImageSegmenter(onnx_path, label_map=lm, threads=1)
    img = held_out()["images"][1]
    q = OnnxImageSegmenter("urban", num_classes=19, threads=1, temperature=1.0).segment(img)
    p = user.segment(img)
    np.testing.assert_allclose(p.sum(axis=2), 1.0, atol=1e-4)
    assert np.all(p[..., 10] == 0)
    keep = 1.0 - q[..., 10]
    ok = keep > 1e-3
    np.testing.assert_allclose(p[..., 2][ok], (q[..., 0] / keep)[ok], rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(p[..., 0][ok], (q[..., 2] / keep)[ok], rtol=1e-3, atol=1e-5)


def test_user_logit_model_gets_a_softmax(tmp_path):
    """A hand-built 1x1-convolution model emitting logits: probabilities by hand."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    W = np.array([[1, 0, 0], [0, 2, 0], [0, 0, -1]], np.float32).reshape(3, 3, 1, 1)
    graph = helper.make_graph(
        [helper.make_node("Conv", ["x", "w"], ["y"])],
        "logits",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, "h", "w"])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, "h", "w"])],
        [numpy_helper.from_array(W, "w")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "logits.onnx"
    onnx.save(model, str(path))
    lm = tmp_path / "lm.yaml"
    lm.write_text("names: [road, car, sky]\nsoftmax: auto\n")
    seg = OnnxImageSegmenter(path, label_map=lm, num_classes=19, threads=1)
    img = np.zeros((2, 2, 3), np.uint8)
    img[0, 0] = (255, 0, 0)
    img[1, 1] = (0, 255, 255)
    p = seg.segment(img)
    assert p.shape == (2, 2, 19)
    logits = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, -1.0]])  # pixels (0,0), (1,1)
    want = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    np.testing.assert_allclose(p[0, 0, [0, 13, 10]], want[0], atol=1e-5)
    np.testing.assert_allclose(p[1, 1, [0, 13, 10]], want[1], atol=1e-5)
    np.testing.assert_allclose(p[0, 1, [0, 13, 10]], 1 / 3, atol=1e-5)


def test_bad_inputs_name_the_file_and_field(tmp_path):
    with pytest.raises(InputError, match="model file not found") as e:
        OnnxImageSegmenter(tmp_path / "nope.onnx")
    assert e.value.path == tmp_path / "nope.onnx"
    onnx_path, meta = _user_copy(tmp_path)
    with pytest.raises(InputError, match="needs a label map") as e:
        OnnxImageSegmenter(onnx_path)
    assert e.value.field == "label_map"
    with pytest.raises(InputError, match="label map file not found"):
        OnnxImageSegmenter(onnx_path, label_map=tmp_path / "missing.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text("\n".join(meta["class_names"][:-1] + ["spaceship"]))
    with pytest.raises(InputError, match="spaceship") as e:
        OnnxImageSegmenter(onnx_path, label_map=bad)
    assert e.value.path == bad and e.value.field == "names"
    short = tmp_path / "short.txt"
    short.write_text("road\nsky\n")
    with pytest.raises(InputError, match="outputs 19 channels") as e:
        OnnxImageSegmenter(onnx_path, label_map=short)
    assert e.value.field == "names"
    with pytest.raises(InputError, match="metadata says") as e:  # shipped model, wrong map
        OnnxImageSegmenter("urban", label_map=bad.with_name("short.txt"))
    with pytest.raises(InputError, match="num_classes"):
        OnnxImageSegmenter("urban", num_classes=7)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(InputError, match="not a loadable ONNX") as e:
        OnnxImageSegmenter(junk, label_map=short)
    assert e.value.path == junk


@pytest.mark.parametrize(
    "image",
    [np.zeros((384, 512), np.uint8), np.zeros((384, 512, 4), np.uint8), np.zeros((8, 8, 3))],
)
def test_wrong_image_shape_or_type(image):
    with pytest.raises(InputError, match=r"\(H, W, 3\) uint8") as e:
        urban().segment(image)
    assert e.value.field == "image"


def test_onnx_source_without_a_model_is_a_config_error():
    with pytest.raises(ConfigError, match="needs a model"):
        source_from_config(_cfg(source="onnx"))


def test_unknown_or_unbuilt_shipped_model():
    from mapweave.perception.image_segmenter import SHIPPED

    with pytest.raises(InputError, match="unknown shipped image model"):
        shipped_image_model("forest")
    built = (shipped_image_model("urban").parent / SHIPPED["garage"]).is_file()
    if not built:
        with pytest.raises(InputError, match="train-imageseg --only garage"):
            OnnxImageSegmenter("garage")


@pytest.mark.slow
def test_pipeline_maps_with_the_shipped_segmenter(sim_bag, tmp_path):
    """`mapping.segmentation.source: onnx` end to end on a short simulated mission (test_pipeline's
    ``sim_bag``): the map's voxel classes agree with the simulator's point labels (0.90
    measured; the confusion-model source at error rate 0.3 gives 0.79 on the same mission)."""
    import sys
    from pathlib import Path

    from mapweave.pipeline.agent import AgentPipeline

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.bench_pipeline import gt_points, voxel_label_accuracy

    bag = sim_bag
    cfg = _cfg(source="onnx", model="urban")
    cfg.sync.keyframe_interval = 1.0
    cfg.point_segmentation.source = "none"  # the image segmenter's classes alone (under test)
    res = AgentPipeline(cfg, perception=False, every_frame=True).run(bag, tmp_path / "S")
    pts, lab, _ = gt_points(bag, res.trajectory)
    acc, n = voxel_label_accuracy(res.submaps.merge(), pts, lab)
    assert n > 1000
    assert acc > 0.8, acc


def test_shipped_garage_model_beats_chance_on_a_held_out_frame():
    from mapweave.learning.imageseg_data import simulate_frames

    try:
        seg = OnnxImageSegmenter("garage", threads=1)
    except InputError as e:
        pytest.skip(f"garage image model not built: {e}")
    assert seg.labelset.name == "garage8" and seg.num_classes == 7
    d = simulate_frames("garage", TEST_SEED, 0, duration=6.0, every=3.0, scale=1)
    hits = total = majority = 0
    for img, lab in zip(d["images"], d["labels"], strict=True):
        p = seg.segment(img)
        np.testing.assert_allclose(p.sum(axis=2), 1.0, atol=1e-4)
        gt = lab[::2, ::2]
        ok = gt < 7  # 7 = noise (no hit), ignored
        hits += int((p.argmax(axis=2) == gt)[ok].sum())
        total += int(ok.sum())
        majority += int(np.bincount(gt[ok]).max())
    assert hits / total > 0.8 and hits / total > majority / total + 0.2, (hits, total, majority)
