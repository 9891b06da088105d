"""Semantic descriptors: OCR-error robustness on hand-picked pairs, eq. (2) cosine similarity."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.config import LandmarksConfig
from mapweave.errors import InputError
from mapweave.perception.descriptor import DescriptorEncoder, cosine_similarity, normalize_text


@pytest.fixture(scope="module")
def enc() -> DescriptorEncoder:
    return DescriptorEncoder()


def sim(enc, a, b, ca="text", cb="text"):
    return enc.similarity(ca, a, cb, b)


def test_normalisation_folds_ocr_confusions_case_accents_and_punctuation():
    assert normalize_text("Ro0m B-214") == normalize_text("room b214")
    assert normalize_text("R00M 8-2I4") == normalize_text("Room B-214")
    assert normalize_text("Musée") == normalize_text("MUSEE")
    assert normalize_text(" - ") == ""


@pytest.mark.parametrize(
    "a,b",
    [
        ("Ro0m B-214", "Room B-214"),  # the example (0 for o)
        ("Palais du L0UVRE", "Palais du LOUVRE"),
        ("Rue de Rivol1", "Rue de Rivoli"),
        ("Octavia Hil", "Octavia Hill"),  # a dropped character
        ("Musee du LOUVRE", "Musée du LOUVRE"),
        ("ALLYEAR", "ALL YEAR"),  # OCR merged the words
    ],
)
def test_ocr_variants_are_close(enc, a, b):
    assert sim(enc, a, b) > 0.8


@pytest.mark.parametrize(
    "a,b",
    [
        ("214", "241"),  # swapped digits of a house number
        ("12", "21"),
        ("Main Street", "Oak Avenue"),
        ("Baker Street", "Abbey Road"),
        ("Rue de Rivoli", "Palais du LOUVRE"),
    ],
)
def test_different_names_and_numbers_are_far(enc, a, b):
    assert sim(enc, a, b) < 0.5


def test_trade_off_long_text_with_one_different_number(enc):
    """Documented limit: a short number inside long text moves the descriptor only partly."""
    same = sim(enc, "Ro0m B-214", "Room B-214")
    other = sim(enc, "Room B-214", "Room B-241")
    assert other < same - 0.2
    assert 0.5 < other < 0.8


def test_descriptor_is_unit_norm_and_sized_from_config():
    e = DescriptorEncoder.from_config(LandmarksConfig(text_dim=128, class_dim=16))
    d = e.encode("sign", "EXIT")
    assert d.shape == (144,) and d.dtype == np.float32
    assert np.linalg.norm(d) == pytest.approx(1.0, abs=1e-6)
    assert e.encode("sign", "").any() and not e.encode("", "").any()


def test_class_block(enc):
    assert sim(enc, "", "", "car", "car") == pytest.approx(1.0)
    assert abs(sim(enc, "", "", "car", "pole")) < 1e-9  # different (non-colliding) bins
    # same text, different class: only the class part (weight 0.2) is lost
    assert sim(enc, "214", "214", "text", "door") == pytest.approx(0.8, abs=1e-6)


def test_cosine_similarity_matches_eq2_and_checks_sizes():
    a, b = np.array([1.0, 2.0, 2.0]), np.array([2.0, 0.0, 0.0])
    assert cosine_similarity(a, b) == pytest.approx(2.0 / (3.0 * 2.0))
    assert cosine_similarity(a, np.zeros(3)) == 0.0
    with pytest.raises(InputError, match="sizes differ"):
        cosine_similarity(a, np.ones(4))
    with pytest.raises(InputError):
        DescriptorEncoder(n_min=3, n_max=2)
