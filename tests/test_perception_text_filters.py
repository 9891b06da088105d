"""Text-line filters before landmarks: the script filter of the OCR base class and cut lines."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import MapweaveError
from mapweave.perception.descriptor import DescriptorEncoder
from mapweave.perception.landmarks import (
    LandmarkMerger,
    complete_texts,
    confirmed,
    fragment_of,
    locate_box,
    meaningful_texts,
)
from mapweave.perception.ocr import TextRecognizer, is_latin
from mapweave.types import Landmark


class _Fixed(TextRecognizer):
    """An engine that 'reads' fixed lines (text, confidence, box) whatever the image."""

    name = "fixed"

    def __init__(self, lines, **kw):
        super().__init__(**kw)
        self.lines = lines

    def _read_lines(self, image):
        out = []
        for text, conf, (x0, y0, x1, y1) in self.lines:
            poly = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float32)
            out.append((text, conf, poly))
        return out


LINES = [
    ("MAIN ST", 0.95, (10, 10, 60, 20)),
    ("MUSÉE 3", 0.9, (10, 30, 60, 40)),
    ("美", 0.78, (70, 10, 80, 20)),  # a CJK misreading of facade texture
    ("HALL Ⅲ", 0.9, (70, 30, 90, 40)),  # Roman-numeral code point: not Latin letters
    ("30 km/h", 0.5, (10, 50, 60, 60)),  # below the confidence threshold
]


def test_is_latin():
    assert is_latin("MAIN ST") and is_latin("Café 3, rue d'Été") and is_latin("£5 -10%")
    assert not is_latin("美") and not is_latin("口") and not is_latin("Ⅲ")


def test_script_filter_in_the_recognizer():
    img = np.zeros((100, 100, 3), np.uint8)
    latin = [r.text for r in _Fixed(LINES, script="latin").read(img)]
    anything = [r.text for r in _Fixed(LINES, script="any").read(img)]
    assert latin == ["MAIN ST", "MUSÉE 3"]
    assert anything == ["MAIN ST", "MUSÉE 3", "美", "HALL Ⅲ"]
    with pytest.raises(MapweaveError):
        _Fixed(LINES, script="cyrillic")


def test_complete_texts_drops_lines_cut_by_the_border():
    img = np.zeros((100, 200, 3), np.uint8)
    lines = [
        ("INSIDE", 0.9, (5, 5, 50, 20)),
        ("LEFT", 0.9, (0, 40, 30, 50)),
        ("RIGHT", 0.9, (170, 40, 199, 50)),
        ("BOTTOM", 0.9, (60, 90, 120, 99)),
        ("NEAR", 0.9, (2, 60, 30, 70)),  # 2 px from the left edge: kept at border 2
    ]
    texts = _Fixed(lines).read(img)
    kept = [t.text for t in complete_texts(texts, 200, 100, border=2.0)]
    assert kept == ["INSIDE", "NEAR"]
    assert [t.text for t in complete_texts(texts, 200, 100, border=-1)] == [t for t, *_ in lines]


def _text_lm(text: str, x: float, conf: float = 0.9) -> Landmark:
    return Landmark(
        kind="text",
        label=text,
        text=text,
        position=np.array([x, 0.0, 0.0]),
        descriptor=DescriptorEncoder().encode("text", text),
        confidence=conf,
        stamp=x,
        keyframe=int(x),
    )


def test_fragment_of():
    assert fragment_of("OKS", "BOOKS") and fragment_of("B", "Books")
    assert fragment_of("DOKS", "BOOKS")  # one substitution inside
    assert not fragment_of("BOOKS", "BOOKS") and not fragment_of("H", "BOOKS")
    assert fragment_of("241", "2145")  # "21" with an inserted "4": one edit
    assert not fragment_of("952", "2145")
    assert not fragment_of("DQXS", "BOOKS")  # 'dqxs' folds to 'doxs': two edits from 'ooks'


def test_fragments_join_the_full_reading():
    m = LandmarkMerger(max_distance=1.5)
    idx = m.add_all(
        [
            _text_lm("BOOKS", 8.0, 1.0),
            _text_lm("OKS", 8.6, 0.99),  # fragment of a known landmark: absorbed
            _text_lm("B", 7.2, 1.0),
            _text_lm("DOKS", 11.2, 0.94),  # 3.2 m away: a landmark of its own
            _text_lm("OKS", 20.0, 0.9),  # fragment first ...
            _text_lm("BOOKS", 20.5, 0.95),  # ... then the full reading replaces it
        ]
    )
    assert idx == [0, 0, 0, 1, 2, 2]
    a, b, c = m.landmarks
    assert (a.text, a.position[0], a.observations, a.confidence) == ("BOOKS", 8.0, 3, 1.0)
    assert b.text == "DOKS" and b.observations == 1
    assert (c.text, c.position[0], c.observations, c.stamp) == ("BOOKS", 20.5, 2, 20.0)
    off = LandmarkMerger(max_distance=1.5, merge_fragments=False)
    assert off.add_all([_text_lm("BOOKS", 8.0), _text_lm("OKS", 8.6)]) == [0, 1]


def test_thin_occluder_in_front_of_a_sign_is_skipped():
    """26 points in a box: 6 on a door-frame edge at 8.2 m, 20 on the sign at 11 m (the case of
    a mission keyframe); min_fraction 0.25 needs 7 points, so the sign's cluster wins."""
    rng = np.random.default_rng(0)
    edge = np.column_stack([np.full(6, 8.2), rng.uniform(-0.1, 0.1, 6), rng.uniform(0, 0.3, 6)])
    sign = np.column_stack([np.full(20, 11.0), rng.uniform(-1, 1, 20), rng.uniform(0, 0.3, 20)])
    pts = np.concatenate([edge, sign])
    uv = np.column_stack([-100 * pts[:, 1] / pts[:, 0], -100 * pts[:, 2] / pts[:, 0]])
    valid = np.ones(len(pts), bool)
    box = (-50, -50, 50, 50)
    near, n = locate_box(pts, uv, valid, box, box_shrink=0.0)
    assert n == 6 and near[0] == pytest.approx(8.2)  # min_points alone takes the edge
    pos, n = locate_box(pts, uv, valid, box, box_shrink=0.0, min_fraction=0.25)
    assert n == 20 and pos[0] == pytest.approx(11.0)


def test_meaningful_texts_drop_lone_letters_but_keep_single_digits():
    lines = [("r", 0.99, (0, 0, 5, 5)), ("7", 0.97, (0, 0, 5, 5)), ("-", 0.9, (0, 0, 5, 5))]
    lines += [("A.", 0.9, (0, 0, 5, 5)), ("ST", 0.9, (0, 0, 5, 5)), ("B2", 0.9, (0, 0, 5, 5))]
    lines += [("1", 0.84, (0, 0, 5, 5))]  # a lone digit read with less certainty: a fragment
    recs = _Fixed(lines, min_confidence=0.0).read(np.zeros((8, 8), np.uint8))
    assert [r.text for r in meaningful_texts(recs)] == ["7", "ST", "B2"]


def test_confirmed_drops_short_words_seen_once():
    def lm(text, obs, kind="text"):
        return Landmark(
            kind, text, np.zeros(3), np.ones(4, np.float32), 0.9, 0.0, 0, "map", obs, text
        )

    lms = [lm("EE", 1), lm("EE", 2), lm("30", 1), lm("CAFE", 1), lm("", 1, "object")]
    assert [(x.text, x.observations) for x in confirmed(lms)] == [
        ("EE", 2),
        ("30", 1),
        ("CAFE", 1),
        ("", 1),
    ]
