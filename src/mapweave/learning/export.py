"""ONNX export of a trained :class:`.model.RangeSegNet` plus the metadata file beside it.

The exported graph includes the softmax: input ``input`` (B, 6, H, W) float32 (the projection
of :mod:`mapweave.perception.range_projection`), output ``probs`` (B, C, H, W) float32 summing
to one over C.
Metadata ``<model>.json`` (format ``mapweave.segmodel``): label set, the label-set id of each
output channel, the projection (rows, cols, FOV, ranges, channels), the sensor it serves
(``sensor``: pattern spinning | livox, rows, field of view; what ``mapweave map`` matches the
input's LiDAR against, :mod:`mapweave.perception.sensor_geometry`), training data and command.
Both files are written atomically (the ONNX first, then the metadata that points at it).

:func:`load_onnx_weights` goes the other way, for fine-tuning (``train-seg --init``): the
exported graph has every batch norm folded into the convolution before it (eval mode), so the
ONNX initializers are the folded weights and biases. They are put back into a fresh
:class:`.model.RangeSegNet` of the same width and classes as ``conv.weight`` = the folded
weight and the batch norm after it made the identity plus the folded bias (weight 1, running
mean 0, running variance ``1 - eps``): in eval mode the torch model computes what the ONNX
file does (``tests/test_finetune.py`` checks the round trip); the original batch-norm
statistics are not recoverable, which is why fine-tuning keeps the batch norms frozen.
"""

from __future__ import annotations

import io
import json
import re
import warnings
from pathlib import Path

import torch
from torch import nn

from mapweave.errors import InputError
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
    pattern: str = "spinning",
) -> Path:
    """Write ``out`` (.onnx) and its metadata; returns the metadata path. ``pattern``: the
    scan pattern of the sensor the model serves (its rows and field of view are ``spec``'s)."""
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
        sensor=dict(
            pattern=pattern,
            rows=spec.rows,
            fov_up_deg=spec.fov_up_deg,
            fov_down_deg=spec.fov_down_deg,
        ),  # fmt: skip
        output=dict(name="probs", layout="NCHW", softmax=True),
        opset=OPSET,
        torch=torch.__version__,
        training=training,
    )
    atomic_write_bytes(out, data)
    meta_path = metadata_path(out)
    atomic_write_text(meta_path, json.dumps(meta, indent=1) + "\n")
    return meta_path


def architecture_width(meta: dict, path: Path) -> int:
    """The width of a ``RangeSegNet(width=N)`` model's metadata, else InputError."""
    m = re.fullmatch(r"RangeSegNet\(width=(\d+)\)", str(meta.get("architecture", "")))
    if m is None:
        raise InputError(
            f"architecture {meta.get('architecture')!r} is not a RangeSegNet(width=N): "
            "train-seg can only start from its own range-image networks",
            path=path,
            field="architecture",
        )
    return int(m.group(1))


def load_onnx_weights(path: str | Path, meta: dict) -> RangeSegNet:
    """A :class:`RangeSegNet` whose eval-mode output is the ONNX model's (see the module doc);
    ``meta`` is the model's metadata. InputError when the graph is not that architecture."""
    import onnx
    from onnx import numpy_helper

    path = Path(path)
    width = architecture_width(meta, path)
    ch = len(meta["input"].get("channels", CHANNELS))
    model = RangeSegNet(len(meta["class_ids"]), in_channels=ch, width=width)
    graph = onnx.load(str(path)).graph
    inits = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    convs = [n for n in graph.node if n.op_type == "Conv"]
    modules = dict(model.named_modules())
    mine = [n for n, m in modules.items() if isinstance(m, nn.Conv2d)]
    if len(convs) != len(mine):
        raise InputError(
            f"{len(convs)} convolutions in the graph, RangeSegNet(width={width}) has {len(mine)}",
            path=path,
            field="architecture",
        )
    with torch.no_grad():
        for node in convs:
            name = _module_name(node)
            conv = modules.get(name)
            w = inits.get(node.input[1])
            b = inits.get(node.input[2]) if len(node.input) > 2 else None
            if (
                not isinstance(conv, nn.Conv2d)
                or w is None
                or tuple(w.shape) != tuple(conv.weight.shape)
            ):
                raise InputError(
                    f"convolution {name!r} of the graph does not fit RangeSegNet(width={width})",
                    path=path,
                    field="architecture",
                )
            conv.weight.copy_(torch.from_numpy(w.copy()))
            bias = torch.zeros(conv.out_channels) if b is None else torch.from_numpy(b.copy())
            norm = _norm_after(modules, name)
            if conv.bias is not None:
                conv.bias.copy_(bias)
            elif norm is not None:
                norm.weight.fill_(1.0)
                norm.bias.copy_(bias)
                norm.running_mean.zero_()
                norm.running_var.fill_(1.0 - norm.eps)
    return model.eval()


def _module_name(node) -> str:
    """The torch module of a Conv node from its output's scope names, one per level, where a
    sequence's child is named ``parent.i`` (``/model/stem/stem.1/a/a.0/Conv_output_0`` ->
    ``stem.1.a.0``; the first level is the export wrapper's ``model``)."""
    full, prev = "", None
    for c in node.output[0].strip("/").split("/")[1:-1]:
        if prev is not None and c.startswith(prev + "."):
            full += c[len(prev) :]
        else:
            full = f"{full}.{c}" if full else c
        prev = c
    return full


def _norm_after(modules: dict, conv_name: str) -> nn.BatchNorm2d | None:
    """The batch norm that follows a convolution in its nn.Sequential (``a.0`` -> ``a.1``)."""
    head, _, idx = conv_name.rpartition(".")
    if not idx.isdigit():
        return None
    nxt = modules.get(f"{head}.{int(idx) + 1}" if head else str(int(idx) + 1))
    return nxt if isinstance(nxt, nn.BatchNorm2d) else None
