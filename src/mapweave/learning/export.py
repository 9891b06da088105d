"""ONNX export of a trained :class:`.model.RangeSegNet` plus the metadata file beside it.

The exported graph includes the softmax: input ``input`` (B, 6, H, W) float32 (the projection
of :mod:`mapweave.perception.range_projection`), output ``probs`` (B, C, H, W) float32 summing
to one over C.
Metadata ``<model>.json`` (format ``mapweave.segmodel``): label set, the label-set id of each
output channel, the projection (rows, cols, FOV, ranges, channels), training data and command.
Both files are written atomically (the ONNX first, then the metadata that points at it).
"""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path

import torch
from torch import nn

from mapweave.io.atomic import atomic_write_bytes, atomic_write_text
from mapweave.learning.model import RangeSegNet
from mapweave.perception.range_projection import CHANNELS, ProjectionSpec

FORMAT = "mapweave.segmodel"
FORMAT_VERSION = 1
OPSET = 17


class _WithSoftmax(nn.Module):
    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.model(x), dim=1)


def onnx_bytes(model: RangeSegNet, spec: ProjectionSpec) -> bytes:
    """The serialized ONNX graph (batch dimension dynamic, image size fixed by ``spec``).

    The model is exported (and left) in eval mode: the exporter restores the wrapper's mode,
    so a wrapper in training mode would switch the model back to training afterwards."""
    buf = io.BytesIO()
    dummy = torch.zeros(1, model.in_channels, spec.rows, spec.cols)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            _WithSoftmax(model).eval(),
            (dummy,),
            buf,
            input_names=["input"],
            output_names=["probs"],
            opset_version=OPSET,
            dynamo=False,
            dynamic_axes={"input": {0: "batch"}, "probs": {0: "batch"}},
        )
    return buf.getvalue()


def metadata_path(model_path: str | Path) -> Path:
    return Path(model_path).with_suffix(".json")


def export_model(
    model: RangeSegNet,
    out: str | Path,
    spec: ProjectionSpec,
    *,
    labelset: str,
    class_ids: list[int],
    class_names: list[str],
    training: dict,
) -> Path:
    """Write ``out`` (.onnx) and its metadata; returns the metadata path."""
    out = Path(out)
    data = onnx_bytes(model, spec)
    meta = dict(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        model=out.name,
        architecture=f"RangeSegNet(width={model.width})",
        parameters=int(sum(p.numel() for p in model.parameters())),
        labelset=labelset,
        class_ids=list(map(int, class_ids)),
        class_names=list(class_names),
        input=dict(name="input", layout="NCHW", channels=list(CHANNELS), projection=spec.to_dict()),
        output=dict(name="probs", layout="NCHW", softmax=True),
        opset=OPSET,
        torch=torch.__version__,
        training=training,
    )
    atomic_write_bytes(out, data)
    meta_path = metadata_path(out)
    atomic_write_text(meta_path, json.dumps(meta, indent=1) + "\n")
    return meta_path
