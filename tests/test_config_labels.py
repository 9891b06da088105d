"""Configuration layering and the built-in label sets."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.config import dump_config, load_config
from mapweave.errors import ConfigError, InputError
from mapweave.labels import LabelSet, builtin


def test_yaml_then_env_override(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("io:\n  max_range: 50\n  lidar_topic: /points\n")
    cfg = load_config(f, environ={"MAPWEAVE__IO__MAX_RANGE": "80"})
    assert cfg.io.max_range == 80.0
    assert cfg.io.lidar_topic == "/points"
    assert "max_range: 80.0" in dump_config(cfg)


def test_unknown_field_is_named(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("io:\n  max_rnage: 50\n")
    with pytest.raises(ConfigError, match=r"c.yaml.*io.max_rnage"):
        load_config(f)


def test_bad_yaml_names_file(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("io: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(f)


def test_negative_range_rejected():
    with pytest.raises(ConfigError, match="max_range"):
        load_config(environ={"MAPWEAVE__IO__MAX_RANGE": "-1"})


def test_builtin_label_sets():
    cs = builtin("cityscapes19")
    assert cs.num_classes == 19 and cs.name_of(13) == "car"
    garage = builtin("garage8")
    assert garage.names[:4] == ("vehicle", "motorcycle", "pedestrian", "road")
    sk = builtin("semantickitti")
    # semantic-kitti.yaml: car 10 -> 1, road 40 -> 9, moving-person 254 -> 6, outlier 1 -> 0
    np.testing.assert_array_equal(sk.map_raw(np.array([10, 40, 254, 1, 81])), [1, 9, 6, 0, 19])
    assert sk.num_classes == 19


def test_labelset_file_errors(tmp_path):
    f = tmp_path / "l.yaml"
    f.write_text("classes:\n  - [0, a]\n")
    with pytest.raises(InputError, match="each class must be"):
        LabelSet.from_file(f)
    with pytest.raises(InputError, match="unknown label set"):
        builtin("nope")


def test_mission_accepts_inter_agent_edges_by_its_own_thresholds():
    """A mission's registration is the fusion section's, accepted by ``mission.min_fitness`` /
    ``mission.min_feature_inliers``; ``mapweave register`` keeps the fusion section's pair."""
    from mapweave.fusion.keyframe_registration import KeyframeRegistration

    cfg = load_config(environ={"MAPWEAVE__MISSION__MIN_FITNESS": "0.5"})
    mission = KeyframeRegistration.from_config(cfg.fusion, accept=cfg.mission)
    assert mission.geometric.min_feature_inliers == 8
    assert mission.geometric.refiner.min_fitness == mission.semantic.refiner.min_fitness == 0.5
    pairwise = KeyframeRegistration.from_config(cfg.fusion)
    assert pairwise.geometric.min_feature_inliers == 30
    assert pairwise.geometric.refiner.min_fitness == pairwise.semantic.refiner.min_fitness == 0.3
    assert pairwise.geometric.voxel == mission.geometric.voxel == cfg.fusion.fpfh_voxel_m


def test_mode_settings_name_their_choices():
    """Mode settings are Literals: a wrong value names the setting and every choice."""
    with pytest.raises(ConfigError, match=r"graph.robust = tukey .*'none', 'huber', 'cauchy'"):
        load_config(environ={"MAPWEAVE__GRAPH__ROBUST": "tukey"})
    with pytest.raises(ConfigError, match=r"mapping.point_fusion = sum .*'mean' or 'product'"):
        load_config(environ={"MAPWEAVE__MAPPING__POINT_FUSION": "sum"})
    cfg = load_config(environ={"MAPWEAVE__LOCALIZATION__MODE": "range"})
    assert cfg.localization.mode == "range"
