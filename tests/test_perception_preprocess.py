"""Preprocessing: smoothing and histogram equalisation against hand-checkable image statistics."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.config import PreprocessConfig
from mapweave.errors import InputError
from mapweave.perception.preprocess import Preprocessor, check_image, to_gray


def _dim_ramp(h=64, w=128, lo=20, hi=60):
    ramp = np.linspace(lo, hi, w).round().astype(np.uint8)
    return np.repeat(ramp[None, :], h, axis=0)


def test_global_equalisation_stretches_a_narrow_histogram_to_full_range():
    gray = _dim_ramp()
    out = Preprocessor(equalize="global", blur_sigma=0)(gray)
    assert out.shape == gray.shape and out.dtype == np.uint8
    assert gray.max() - gray.min() == 40
    assert out.max() == 255 and out.min() <= 10  # the 41 grey levels now span [~6, 255]
    assert np.all(np.diff(out[0].astype(int)) >= 0)  # monotone: order of intensities kept


def _dim_sign():
    import cv2

    gray = np.full((240, 320), 25, np.uint8)
    cv2.putText(gray, "ROOM 214", (20, 130), cv2.FONT_HERSHEY_SIMPLEX, 2.0, 50, 5)
    return gray, gray > 35


def test_equalisation_raises_text_contrast_of_a_dim_sign():
    gray, strokes = _dim_sign()
    before = gray[strokes].mean() - gray[~strokes].mean()  # 25 grey levels
    clahe = Preprocessor(equalize="clahe", blur_sigma=0)(gray)
    glob = Preprocessor(equalize="global", blur_sigma=0)(gray)
    # CLAHE's slope is capped by the clip limit (2): a moderate gain; global stretches fully
    assert 1.3 * before < clahe[strokes].mean() - clahe[~strokes].mean() < 2.0 * before
    assert glob[strokes].mean() - glob[~strokes].mean() > 200


def test_equalisation_of_a_colour_image_keeps_hue():
    gray, strokes = _dim_sign()
    rgb = np.stack([gray, gray // 2, gray // 4], axis=2)  # dark orange text on dark brown
    out = Preprocessor(equalize="clahe", blur_sigma=0)(rgb)
    assert out.shape == rgb.shape and out.dtype == np.uint8
    g = to_gray(out)
    assert g[strokes].mean() - g[~strokes].mean() > 1.3 * (
        to_gray(rgb)[strokes].mean() - to_gray(rgb)[~strokes].mean()
    )
    mean = out[strokes].mean(axis=0)
    assert mean[0] > mean[1] > mean[2]  # red still dominant, green above blue


def test_gaussian_smoothing_reduces_white_noise_as_expected():
    rng = np.random.default_rng(0)
    noisy = np.clip(128 + rng.normal(0, 20, (200, 200)), 0, 255).astype(np.uint8)
    out = Preprocessor(equalize="none", blur_sigma=1.0)(noisy)
    # iid noise through a unit-sum Gaussian of sigma 1: std factor ~ 1 / (2 sqrt(pi)) = 0.28
    ratio = out[10:-10, 10:-10].std() / noisy[10:-10, 10:-10].std()
    assert 0.22 < ratio < 0.36
    assert abs(out.mean() - noisy.mean()) < 1.0


def test_identity_and_from_config():
    img = _dim_ramp()
    p = Preprocessor(equalize="none", blur_sigma=0)
    assert p.is_identity
    np.testing.assert_array_equal(p(img), img)
    q = Preprocessor.from_config(PreprocessConfig(equalize="global", blur_sigma=0.0))
    assert q.equalize.value == "global" and q.blur_sigma == 0.0


def test_bad_images_and_settings_raise_input_errors():
    with pytest.raises(InputError, match="HxW"):
        check_image(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(InputError, match="empty"):
        check_image(np.zeros((0, 4), np.uint8))
    with pytest.raises(InputError):
        Preprocessor(blur_sigma=-1)
    with pytest.raises(ValueError):
        Preprocessor(equalize="sometimes")
    assert check_image(np.full((2, 2), 0.5)).max() == 127  # float [0, 1] images are scaled
