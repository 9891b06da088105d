"""Saving the app's edits: corrected poses, the pose graph and per-frame labels.

The SemanticKITTI-layout dataset export is :func:`mapweave.io.semantickitti.export_semantickitti`
(an io writer; the app's controller calls it).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_write_npz, atomic_write_text
from mapweave.io.npzfile import load_npz
from mapweave.io.versions import check_format_version, read_json
from mapweave.labels import LabelSet

log = logging.getLogger(__name__)

EDITS_FORMAT = "mapweave.ui_edits"
FORMAT_VERSION = 1
#: ``label_space`` of ui_labels.npz: labels are the label set's ids (training ids of a
#: SemanticKITTI input). Files without it come from an app that kept SemanticKITTI raw ids.
LABEL_SPACE = "labelset"


def save_edits(folder: str | Path, model) -> Path:
    """Corrected poses, the pose graph and the per-frame labels into ``folder`` (atomic files).

    ``folder/ui_edits.json`` (format ``mapweave.ui_edits`` v1: graph dict, corrected poses,
    stamps) and ``folder/ui_labels.npz`` (one int32 array ``frame_{i:06d}`` per frame, -1 = none,
    in the label set's ids, the training ids for SemanticKITTI input; ``label_space`` says so).
    """
    folder = Path(folder)
    doc = {
        "format": EDITS_FORMAT,
        "format_version": FORMAT_VERSION,
        "agent": model.frames.agent,
        "stamps": model.frames.stamps.tolist(),
        "poses": model.poses.tolist(),
        "graph": model.graph.to_dict(),
    }
    atomic_write_text(folder / "ui_edits.json", json.dumps(doc))
    arrays = {f"frame_{i:06d}": model.labels.frame(i) for i in range(len(model.frames))}
    atomic_write_npz(
        folder / "ui_labels.npz",
        compresslevel=6,
        format_version=np.array(FORMAT_VERSION),
        label_space=np.array(LABEL_SPACE),
        **arrays,
    )
    return folder


def load_edits(
    folder: str | Path, raw_labelset: LabelSet | None = None
) -> tuple[dict | None, list[np.ndarray] | None]:
    """What :func:`save_edits` wrote (``(None, None)`` when nothing was saved yet).

    ``raw_labelset``: the input's labels are raw ids read through this set; saved labels
    without ``label_space`` (an older app kept the raw ids) are mapped through it too.
    """
    folder = Path(folder)
    doc = labels = None
    f = folder / "ui_edits.json"
    if f.is_file():
        doc = read_json(f, what="edits file")
        if not isinstance(doc, dict) or doc.get("format") != EDITS_FORMAT:
            raise InputError(f"not a {EDITS_FORMAT} file", path=f, field="format")
        check_format_version(doc.get("format_version"), FORMAT_VERSION, path=f, what="edits file")
    g = folder / "ui_labels.npz"
    if g.is_file():
        z = load_npz(g, what="UI label export", newest_version=FORMAT_VERSION)
        labels = [z[k] for k in sorted(z) if k.startswith("frame_")]
        if raw_labelset is not None and "label_space" not in z:
            log.warning("%s: saved raw ids read through %s's learning_map", g, raw_labelset.name)
            labels = [np.where(x < 0, x, raw_labelset.map_raw(x)).astype(np.int32) for x in labels]
    return doc, labels
