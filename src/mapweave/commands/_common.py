"""What every command module shares: the top-level options' state, the effective configuration
and a progress bar.

It lives here, not in :mod:`mapweave.cli`, so that command modules never import the CLI: the
CLI imports the commands (to register them) and sets :data:`state` from its top-level callback;
the commands read it through :func:`get_config`. Only typer and the standard library are
imported at top level (``mapweave --help`` stays instant).
"""

from __future__ import annotations

from pathlib import Path


class State:
    """Options shared by every command (set by the top-level callback in :mod:`mapweave.cli`)."""

    config_path: Path | None = None
    verbose: int = 0


state = State()


def get_config(overrides: dict | None = None):
    """The effective configuration: defaults, ``--config`` file, overrides, environment."""
    from mapweave.config import load_config

    return load_config(state.config_path, overrides)


def progress_bar():
    """A context manager yielding ``progress(step, done, total)`` on a rich bar (one bar per
    step name; the bars vanish when it exits)."""
    from contextlib import contextmanager

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from mapweave.errors import raise_if_stopped

    @contextmanager
    def bar():
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            transient=True,
        ) as p:
            tasks: dict[str, int] = {}

            def prog(step, done, total):
                raise_if_stopped()  # a Ctrl-C that a C callback swallowed stops here
                if step not in tasks:
                    tasks[step] = p.add_task(step, total=total)
                p.update(tasks[step], completed=done, total=total)

            yield prog

    return bar()


def mission_semantics(res) -> dict:
    """``metrics.semantics`` of a fused mission: its sessions' combined (docs/run_folder.md)."""
    from mapweave.pipeline.session import combined_semantics

    return combined_semantics([a.semantics for a in res.agents])


def print_semantics(semantics: dict | None) -> None:
    """Where the map's classes came from (``metrics.semantics``): one line, and a banner when
    they are the simulator's ground truth (oracle)."""
    from rich.console import Console

    if not semantics:
        return
    src = f"image {semantics.get('image')}, lidar {semantics.get('lidar')}"
    if semantics.get("oracle"):
        Console().print(
            f"[bold white on red] GROUND-TRUTH SEMANTICS [/] classes from the simulator's "
            f"labels ({src}): an upper bound, not what a robot's segmenters give"
        )
    else:
        Console().print(f"semantics: learned ({src})")


# -- the semantics options of map and demo (issue 16) --------------------------------------
def point_seg_overrides(point_seg: str | None, segmenter: str | None) -> dict:
    """Config overrides of the ``point_segmentation`` section from the two options."""
    from mapweave.errors import InputError

    section: dict = {}
    if segmenter is not None:
        if point_seg not in (None, "onnx"):
            raise InputError(
                f"--segmenter needs --point-seg onnx (got {point_seg!r})", field="--point-seg"
            )
        section = {"source": "onnx", "model": segmenter}
    elif point_seg is not None:
        if point_seg not in ("none", "onnx", "labels"):
            raise InputError(
                f"--point-seg must be none, onnx or labels (got {point_seg!r})",
                field="--point-seg",
            )
        section = {"source": point_seg}
    return {"point_segmentation": section} if section else {}


def image_seg_overrides(image_seg: str | None, label_map: Path | None) -> dict:
    """Config overrides of the ``mapping.segmentation`` section from the two options."""
    from mapweave.errors import InputError

    if image_seg is None:
        if label_map is not None:
            raise InputError("--image-label-map needs --image-seg MODEL.onnx", field="--image-seg")
        return {}
    if image_seg == "labels":
        if label_map is not None:
            raise InputError(
                "--image-label-map applies to an ONNX model, not --image-seg labels",
                field="--image-label-map",
            )
        return {"mapping": {"segmentation": {"source": "labels"}}}
    from mapweave.perception.image_segmenter import SHIPPED

    if image_seg not in (*SHIPPED, "auto") and not Path(image_seg).is_file():  # before work
        raise InputError(
            f"no such image segmentation model (a .onnx file or one of auto, {', '.join(SHIPPED)})",
            path=image_seg,
            field="--image-seg",
        )
    section: dict = {"source": "onnx", "model": image_seg}
    if label_map is not None:
        section["label_map"] = str(label_map)
    return {"mapping": {"segmentation": section}}
