"""One way to open an ONNX model with onnxruntime for the perception stages (CPU provider),
and one way to read the metadata file that mapweave writes beside a model it trained."""

from __future__ import annotations

import json
from pathlib import Path

from mapweave.errors import InputError
from mapweave.io.versions import check_format_version


def load_model_json(path: Path, fmt: str, version: int) -> dict:
    """The model metadata file ``path``: a JSON object of format ``fmt`` whose
    ``format_version`` (default ``version``) is at most ``version``, the newest this reader
    knows; anything else is an InputError naming the file (and field)."""
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"not readable JSON ({e})", path=path) from e
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise InputError(f"expected format {fmt!r}", path=path, field="format")
    check_format_version(
        meta.get("format_version", version), version, path=path, what="model metadata"
    )
    return meta


def open_onnx(path: Path, threads: int):
    """An ``onnxruntime.InferenceSession`` on the CPU with ``threads`` intra-op threads and
    onnxruntime's own logging quietened; a file onnxruntime cannot load is an InputError naming
    it (onnxruntime raises its own untyped exceptions)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads, opts.inter_op_num_threads = int(threads), 1
    opts.log_severity_level = 3
    # No busy-waiting between ops: the spinning threads burned as much CPU as the network
    # itself (urban_hdl64 on 64 x 512, 2 threads: 93 -> 50 ms of CPU a run, wall no slower
    # on the shared 2 cores; issue 17).
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as e:
        first = (str(e).splitlines() or [""])[0][:200]
        raise InputError(
            f"not a loadable ONNX model; onnxruntime cannot load it ({type(e).__name__}: {first})",
            path=path,
        ) from e
