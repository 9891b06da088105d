"""Issue 24 item 3: ignored labels follow the label set in use, and paper 003 eq. (2) as
printed (``localization.mode = "labels"``: label images only, mean over every compared pixel).

The expected ids and distances are worked out by hand here from data/labelsets.yaml and
hand-built images, not by the code under test.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.config import load_config
from mapweave.labels import builtin
from mapweave.localization.mcl import (
    MonteCarloLocalizer,
    ignored_labels,
    label_distances,
    noise_labels,
)
from mapweave.localization.range_image import project_scan
from mapweave.localization.render import MapGrid
from mapweave.sim import analytic_garage as S

Z = 0.45


# ---------------------------------------------------------------- ignored labels
def test_noise_labels_of_each_builtin_set():
    # garage8: 7 = noise; cityscapes19: 255 = unlabeled (7 is traffic sign, a real class)
    assert noise_labels(builtin("garage8")) == (7,)
    assert noise_labels(builtin("cityscapes19")) == (255,)
    assert builtin("cityscapes19").name_of(7) == "traffic sign"
    # semantickitti scans carry raw ids: those learning_map sends to training id 0
    # (unlabeled): raw 0 unlabeled, 1 outlier, 52 other-structure, 99 other-object; raw 7
    # is not a raw id at all, training id 7 (bicyclist, raw 31 / 253) is a real class
    assert noise_labels(builtin("semantickitti")) == (0, 1, 52, 99)
    assert builtin("semantickitti").name_of(7) == "bicyclist"


def _cfg(**loc):
    return load_config(overrides={"localization": loc} if loc else None, environ={})


def test_ignored_labels_follow_the_label_set_in_use():
    assert _cfg().localization.ignore_labels is None
    assert ignored_labels(_cfg()) == (7,)  # no set named anywhere: garage8 (the demo's)
    assert ignored_labels(_cfg(labelset="cityscapes19")) == (255,)
    # the input's set (a reader's point_labelset) when the configuration names none
    assert ignored_labels(_cfg(), "semantickitti") == (0, 1, 52, 99)
    assert ignored_labels(_cfg(), "cityscapes19") == (255,)
    # the configured set wins over the input's
    assert ignored_labels(_cfg(labelset="garage8"), "semantickitti") == (7,)
    # a user's explicit list wins over both; an empty list compares every label
    assert ignored_labels(_cfg(ignore_labels=[3, 4], labelset="cityscapes19")) == (3, 4)
    assert ignored_labels(_cfg(ignore_labels=[]), "semantickitti") == ()


@pytest.fixture(scope="module")
def garage():
    scene = S.garage(0)
    pts, labels = scene.surface_points(0.15)
    return scene, MapGrid.from_points(pts, labels)


def test_from_config_ignores_the_sets_noise_only(garage):
    grid = garage[1]
    city = MonteCarloLocalizer.from_config(grid, _cfg(labelset="cityscapes19"))
    assert np.flatnonzero(city.ignore).tolist() == [255]  # traffic sign (7) is compared
    kitti = MonteCarloLocalizer.from_config(grid, _cfg(), labelset="semantickitti")
    assert np.flatnonzero(kitti.ignore).tolist() == [0, 1, 52, 99]
    default = MonteCarloLocalizer.from_config(grid, _cfg())
    assert np.flatnonzero(default.ignore).tolist() == [7]


# ---------------------------------------------------------------- eq. (2) as printed
def test_label_distances_hand_values():
    # observed 2 x 2 pixels (azimuth, row): a label-2 return, an empty pixel, a return of the
    # ignored label 7, a label-1 return
    obs_r = np.array([[5.0, 0.0], [3.0, 4.0]])
    obs_l = np.array([[2, -1], [7, 1]])
    ignore = np.zeros(8, dtype=bool)
    ignore[7] = True
    exp_r = np.array(
        [
            [[5.0, 6.0], [0.0, 4.0]],  # pose 0
            [[5.0, 0.0], [9.0, 4.0]],  # pose 1
        ]
    )
    exp_l = np.array(
        [
            [[2, 3], [-1, 4]],
            [[2, -1], [5, 1]],
        ]
    )
    d = label_distances(exp_r, exp_l, obs_r, obs_l, ignore)
    # pose 0: same label 0, return in the expected image only 1, ignored 0, 1 vs 4 -> 1;
    # mean over all W x H = 4 pixels (not over the 2 compared observed returns): 2 / 4
    # pose 1: 0, both empty 0, ignored 0 (whatever is expected), same label 0
    assert d.tolist() == [0.5, 0.0]
    # the literal index difference |1 - 4| / 6 = 0.5 for the last pixel: (0 + 1 + 0 + 0.5) / 4
    d6 = label_distances(exp_r, exp_l, obs_r, obs_l, ignore, label_scale=6.0)
    assert d6.tolist() == [0.375, 0.0]
    # a return observed where nothing is expected counts 1 as well
    d_none = label_distances(np.zeros((1, 2, 2)), np.full((1, 2, 2), -1), obs_r, obs_l, ignore)
    assert d_none.tolist() == [0.5]  # pixels (0, 0) and (1, 1): 2 / 4


def test_labels_mode_from_config_prefers_true_pose(garage):
    scene, grid = garage
    cfg = _cfg(mode="labels")
    mcl = MonteCarloLocalizer.from_config(grid, cfg, n_particles=100)
    assert mcl.mode == "labels" and mcl.sigma == 0.01  # labels_sigma, not sigma (0.05)
    assert MonteCarloLocalizer.from_config(grid, _cfg(labels_sigma=0.03)).sigma == 0.05
    assert (
        MonteCarloLocalizer.from_config(grid, _cfg(mode="labels", labels_sigma=0.03)).sigma == 0.03
    )
    rng = np.random.default_rng(4)
    pose = S.random_free_pose(scene, rng, Z)
    pts, lab = S.simulate_scan(scene, pose, Z, rng)
    img = project_scan(pts, lab, mcl.spec)
    others = pose + np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 0.1], [3.0, 2.0, 1.0]])
    d = mcl.distances(img, np.vstack([pose, others]))
    assert d.shape == (5,) and d.argmin() == 0
    assert 0.0 <= d.min() and d.max() <= 1.0


def test_localize_files_takes_the_inputs_label_set(monkeypatch, tmp_path):
    """`mapweave localize` on a SemanticKITTI folder ignores raw 0/1/52/99, not 7."""
    import contextlib

    import mapweave.io
    import mapweave.localization.prior as prior
    from mapweave.localization import files
    from mapweave.types import Scan

    class Reader:
        point_labelset = "semantickitti"

        def scans(self):
            yield Scan(0.0, np.zeros((3, 3), np.float32), labels=np.zeros(3, np.int64))

        def point_labels(self):
            return None

    seen = {}

    class Stop(Exception):
        pass

    def fake_scan_frames(reader, spec, odo, labeller, cfg, *, scans):
        seen["oracle"] = labeller.oracle
        raise Stop

    real = MonteCarloLocalizer.from_config

    def spy(grid, cfg, **kw):
        mcl = real(grid, cfg, **kw)
        seen["ignore"] = np.flatnonzero(mcl.ignore).tolist()
        return mcl

    pts = np.array([[0.0, 0, 0], [5.0, 0, 0], [0.0, 5, 0], [5.0, 5, 2]])
    monkeypatch.setattr(prior, "read_labelled_cloud", lambda p, need_labels: (pts, np.zeros(4)))
    monkeypatch.setattr(mapweave.io, "open_input", lambda p: contextlib.nullcontext(Reader()))
    monkeypatch.setattr(files, "scan_frames", fake_scan_frames)
    monkeypatch.setattr(files.MonteCarloLocalizer, "from_config", staticmethod(spy))
    with pytest.raises(Stop):
        files.localize_files(tmp_path / "m.ply", tmp_path, _cfg(mode="labels"), segmenter="labels")
    assert seen == {"ignore": [0, 1, 52, 99], "oracle": True}
