"""Semantic landmark descriptors (class + text) robust to OCR character errors.

A descriptor is the concatenation of two signed-hashing blocks, L2-normalised as a whole so the
cosine similarity of paper 000 eq. (2) is a plain dot product:

- a **text block** (``text_dim`` bins): the string is normalised (Unicode accents stripped,
  case folded, the usual OCR confusions folded onto one character -- ``0/o/q -> o``,
  ``1/l/i/|/! -> l``, ``5/s -> s``, ``8/b -> b``, ``2/z -> z``, ``6/g -> g`` -- and everything but
  letters and digits dropped, so spacing and punctuation do not matter); its character n-grams
  (``n_min``..``n_max``, with ``^``/``$`` marking the ends) are hashed into bins with a +-1
  sign (feature hashing), n-grams of length n weighted by ``n`` so that longer, order-carrying
  n-grams count more than single letters;
- a **class block** (``class_dim`` bins): the class name hashed into one signed bin, scaled so
  that it holds ``class_weight`` of the squared norm when there is text (an object without text
  is its class block alone).

Trade-off (why these choices): one wrong character changes at most ``n_max`` n-grams of each
length out of ~``len`` each, so 'Ro0m B-214' vs 'Room B-214' stays near 1 (after folding they
are identical; a non-confusable substitution still keeps ~0.8 on 10-character strings). Swapped
digits ('214' vs '241') keep the same 1-grams but lose the 2- and 3-grams, so short numbers are
far apart (< 0.5). The price: a *long* string that differs in a short number ('Room B-214' vs
'Room B-241') shares most n-grams and stays similar (~0.7), so a similarity threshold cannot
both forgive one OCR error and tell two house numbers apart inside long text; fusion should
combine descriptor similarity with geometry (as eq. (1) does) rather than trust text alone.
Folding also makes genuinely different strings equal ('B0' vs 'BO'). Hash collisions between
unrelated n-grams add +-1/len noise per shared bin (D = 256 keeps it small for sign-sized text).
"""

from __future__ import annotations

import unicodedata
import zlib

import numpy as np

from mapweave.errors import InputError

OCR_FOLD = str.maketrans(
    {
        "0": "o",
        "q": "o",
        "1": "l",
        "i": "l",
        "|": "l",
        "!": "l",
        "j": "l",
        "5": "s",
        "8": "b",
        "2": "z",
        "6": "g",
    }
)


def normalize_text(text: str) -> str:
    """Accent-free, case-folded, OCR-confusion-folded letters and digits only."""
    nfkd = unicodedata.normalize("NFKD", text)
    base = "".join(c for c in nfkd if not unicodedata.combining(c)).casefold()
    return "".join(c for c in base.translate(OCR_FOLD) if c.isalnum())


def _hash(token: str, salt: str) -> int:
    return zlib.crc32((salt + token).encode("utf-8"))


def cosine_similarity(a: np.ndarray, b: np.ndarray) -> float:
    """Paper 000 eq. (2): a.b / (|a||b|); 0 when either vector is zero."""
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise InputError(
            f"descriptor sizes differ: {a.shape[0]} vs {b.shape[0]}", field="descriptor"
        )
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    return 0.0 if na == 0 or nb == 0 else float(a @ b / (na * nb))


class DescriptorEncoder:
    """Builds descriptors of ``text_dim + class_dim`` float32 values (see the module doc)."""

    def __init__(
        self,
        *,
        text_dim: int = 256,
        class_dim: int = 64,
        n_min: int = 1,
        n_max: int = 3,
        class_weight: float = 0.2,
    ):
        if text_dim < 1 or class_dim < 1 or not 1 <= n_min <= n_max or not 0 < class_weight < 1:
            raise InputError(
                "text_dim, class_dim >= 1, 1 <= n_min <= n_max, 0 < class_weight < 1 expected",
                field="descriptor",
            )
        self.text_dim, self.class_dim = int(text_dim), int(class_dim)
        self.n_min, self.n_max = int(n_min), int(n_max)
        self.class_weight = float(class_weight)

    @classmethod
    def from_config(cls, cfg) -> DescriptorEncoder:
        """From a :class:`mapweave.config.LandmarksConfig`."""
        return cls(text_dim=cfg.text_dim, class_dim=cfg.class_dim)

    @property
    def dim(self) -> int:
        return self.text_dim + self.class_dim

    def params(self) -> dict:
        """What a stored descriptor depends on (written next to descriptors on disk)."""
        return {
            "text_dim": self.text_dim,
            "class_dim": self.class_dim,
            "n_min": self.n_min,
            "n_max": self.n_max,
            "class_weight": self.class_weight,
            "hash": "crc32-signed",
            "fold": "ocr-v1",
        }

    def encode(self, class_name: str, text: str = "") -> np.ndarray:
        """The unit-norm descriptor of an object of ``class_name`` carrying ``text``."""
        t = self.text_vector(text)
        c = self.class_vector(class_name)
        if t.any():
            t *= np.sqrt(1.0 - self.class_weight)
            c *= np.sqrt(self.class_weight)
        d = np.concatenate([t, c]).astype(np.float32)
        n = np.linalg.norm(d)
        return d / n if n > 0 else d

    def text_vector(self, text: str) -> np.ndarray:
        """Unit-norm signed n-gram hashing of the normalised text (zeros for empty text)."""
        v = np.zeros(self.text_dim, dtype=np.float64)
        s = normalize_text(text)
        if not s:
            return v
        padded = f"^{s}$"
        for n in range(self.n_min, self.n_max + 1):
            src = s if n == 1 else padded
            for i in range(len(src) - n + 1):
                h = _hash(src[i : i + n], "t")
                v[h % self.text_dim] += n * (1.0 if (h >> 16) & 1 else -1.0)
        nrm = np.linalg.norm(v)
        return v / nrm if nrm > 0 else v

    def class_vector(self, class_name: str) -> np.ndarray:
        v = np.zeros(self.class_dim, dtype=np.float64)
        name = class_name.strip().casefold()
        if name:
            h = _hash(name, "c")
            v[h % self.class_dim] = 1.0 if (h >> 16) & 1 else -1.0
        return v

    def similarity(self, class_a: str, text_a: str, class_b: str, text_b: str) -> float:
        return cosine_similarity(self.encode(class_a, text_a), self.encode(class_b, text_b))
