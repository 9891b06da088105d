"""The viser layer: widgets and scene nodes forwarding to :class:`~.controller.AppController`.

Kept thin on purpose: every handler reads widget values, calls one controller/model action
under a lock (viser runs callbacks on worker threads) and redraws. Screen-space selection
uses the clicking client's camera (``event.client.camera``): box = viser's rect-select
gesture, lasso = one click per vertex then "Close lasso", brush = one click per dab.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np

from mapweave.errors import InputError, MapweaveError
from mapweave.labels import LabelSet
from mapweave.ui.controller import (
    AppController,
    ColorBy,
    SelectMode,
    class_counts,
    export_dataset,
    export_poses,
)
from mapweave.ui.selection import CameraView

log = logging.getLogger(__name__)

EDGE_COLORS = {
    "odometry": (90, 90, 90),
    "loop": (30, 200, 60),
    "inter_agent": (40, 120, 255),
    "manual": (255, 40, 200),
}


class MapweaveApp:
    """Builds the GUI on a :class:`viser.ViserServer` for one controller."""

    def __init__(
        self,
        server,
        ctl: AppController,
        *,
        save_dir: Path,
        export_dir: Path,
        class_names: list[str],
        class_ids: list[int],
        labelset: LabelSet | None = None,
    ) -> None:
        self.server, self.ctl = server, ctl
        self.save_dir, self.export_dir = Path(save_dir), Path(export_dir)
        self.class_names, self.class_ids = class_names, class_ids
        self.labelset = labelset
        self.lock = threading.Lock()
        self._edges: dict = {}
        self.message = ""
        self.url = ""  # set by serve(): the URL to open (with the token off loopback)
        self.gate = None  # set by serve(): the TokenGate in front of viser, off loopback
        self._build_gui()
        self.redraw()

    def stop(self) -> None:
        """Stop serving: the token gate (when there is one), then viser."""
        if self.gate is not None:
            self.gate.stop()
        self.server.stop()

    # -- gui --------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        g, n = self.server.gui, len(self.ctl.model.frames)
        self.status = g.add_markdown("")
        self.color = g.add_dropdown("Color by", [c.value for c in ColorBy], initial_value="class")
        self.color.on_update(lambda _: self._run(self._set_color))
        with g.add_folder("Pose graph"):
            self.kf_a = g.add_number("Keyframe A", 0, min=0, max=n - 1, step=1)
            self.kf_b = g.add_number("Keyframe B", n - 1, min=0, max=n - 1, step=1)
            g.add_button("Propose loop").on_click(lambda _: self._run(self._propose))
            g.add_button("Accept").on_click(lambda _: self._run(self.ctl.accept))
            g.add_button("Reject").on_click(lambda _: self._run(self.ctl.reject))
            self.edge_id = g.add_number("Edge id", 0, min=0, step=1)
            g.add_button("Remove edge").on_click(
                lambda _: self._run(lambda: self.ctl.model.remove_edge(int(self.edge_id.value)))
            )
            g.add_button("Undo").on_click(lambda _: self._run(self.ctl.model.undo))
            g.add_button("Redo").on_click(lambda _: self._run(self.ctl.model.redo))
            self.pose_fmt = g.add_dropdown("Pose format", ["tum", "kitti"], initial_value="tum")
            g.add_button("Save session").on_click(lambda _: self._run(self._save))
            g.add_button("Export poses").on_click(lambda _: self._run(self._export_poses))
        with g.add_folder("Labels"):
            self.mode = g.add_dropdown("Select", [m.value for m in SelectMode], initial_value="off")
            self.mode.on_update(lambda _: self._run(self._set_mode))
            self.cls = g.add_dropdown("Class", self.class_names, initial_value=self.class_names[0])
            self.cls.on_update(lambda _: self._run(self._set_class))
            self.radius = g.add_slider("Brush radius", 0.01, 0.3, 0.01, 0.05)
            g.add_button("Close lasso").on_click(lambda _: self._run(self._close_lasso))
            self.hide_ground = g.add_checkbox("Hide ground", False)
            self.hide_ceiling = g.add_checkbox("Hide ceiling", False)
            self.z_min = g.add_number("Slab z min", -1000.0, step=0.1)
            self.z_max = g.add_number("Slab z max", 1000.0, step=0.1)
            self.tile = g.add_number("Tile size (0 = off)", 0.0, min=0.0, step=1.0)
            g.add_button("Apply filters").on_click(lambda _: self._run(self._filters))
            g.add_button("Export dataset").on_click(lambda _: self._run(self._export_dataset))
        self.ctl.view.class_id = self.class_ids[0]

    def _run(self, action) -> None:
        """One action under the lock, then redraw; errors (mapweave's, or the system refusing
        a file: a save into a folder that became read-only) go to the status panel."""
        with self.lock:
            try:
                self.message = ""
                action()
            except (MapweaveError, OSError) as e:
                self.message = f"**error:** {e}"
                log.warning("ui action failed: %s", e)
            self.redraw()

    # -- actions ----------------------------------------------------------------------------
    def _set_color(self) -> None:
        self.ctl.view.color_by = ColorBy(self.color.value)

    def _set_class(self) -> None:
        self.ctl.view.class_id = self.class_ids[self.class_names.index(self.cls.value)]

    def _propose(self) -> None:
        p = self.ctl.propose(int(self.kf_a.value), int(self.kf_b.value))
        self.message = (
            f"proposal {p.a}-{p.b}: fitness {p.fitness:.2f}, rmse "
            f"{p.inlier_rmse:.3f} m, moves {p.correction_m:.2f} m / "
            f"{np.rad2deg(p.correction_rad):.1f} deg"
        )

    def _save(self) -> None:
        from mapweave.ui.export import save_edits

        save_edits(self.save_dir, self.ctl.model)
        self.message = f"saved to {self.save_dir}"

    def _export_poses(self) -> None:
        fmt = self.pose_fmt.value
        p = export_poses(self.ctl.model, self.save_dir / f"corrected_keyframes.{fmt}", fmt)
        self.message = f"poses written to {p}"

    def _export_dataset(self) -> None:
        p = export_dataset(self.ctl.model, self.export_dir, overwrite=True)
        self.message = f"dataset written to {p}"

    def _filters(self) -> None:
        f = self.ctl.view.filters
        f.hide_ground, f.hide_ceiling = bool(self.hide_ground.value), bool(self.hide_ceiling.value)
        f.z_min, f.z_max = float(self.z_min.value), float(self.z_max.value)
        size = float(self.tile.value)
        f.tile_size = size or None
        if size:
            from mapweave.ui.selection import tile_of

            f.tile = tile_of(self.ctl.model.poses[int(self.kf_a.value)][:3, 3], size)

    def _set_mode(self) -> None:
        self.ctl.view.mode = SelectMode(self.mode.value)
        self.ctl.view.lasso = []
        scene = self.server.scene
        scene.remove_click_callback()
        scene.remove_rect_select_callback()
        if self.ctl.view.mode is SelectMode.BOX:
            scene.on_rect_select()(lambda ev: self._run(lambda: self._box(ev)))
        elif self.ctl.view.mode in (SelectMode.LASSO, SelectMode.BRUSH, SelectMode.PICK):
            scene.on_click()(lambda ev: self._run(lambda: self._click(ev)))

    def _box(self, ev) -> None:
        n = self.ctl.label(camera_of(ev.client), box=(ev.screen_min, ev.screen_max))
        self.message = f"labelled {n} points"

    def _click(self, ev) -> None:
        if self.ctl.view.mode is SelectMode.PICK:
            k = self.ctl.pick_keyframe(ev.ray_origin, ev.ray_direction)
            if k is not None:  # clicks alternate between keyframe A and B
                target = self.kf_b if getattr(self, "_picked_a", False) else self.kf_a
                self._picked_a = target is self.kf_a
                target.value = k
            self.message = f"picked keyframe {k}"
            return
        if self.ctl.view.mode is SelectMode.LASSO:
            self.ctl.lasso_point(ev.screen_pos)
            self.message = f"lasso: {len(self.ctl.view.lasso)} vertices"
            self._lasso_client = ev.client
            return
        self.ctl.view.brush_radius = float(self.radius.value)
        n = self.ctl.label(camera_of(ev.client), brush=ev.screen_pos)
        self.message = f"brushed {n} points"

    def _close_lasso(self) -> None:
        client = getattr(self, "_lasso_client", None)
        if client is None:
            self.message = "click lasso vertices on the map first"
            return
        self.message = f"labelled {self.ctl.close_lasso(camera_of(client))} points"

    # -- drawing ----------------------------------------------------------------------------
    def redraw(self) -> None:
        d = self.ctl.display()
        scene = self.server.scene
        scene.add_point_cloud("/map", d.points, d.colors, point_size=0.06, point_shading="flat")
        P = self.ctl.model.poses[:, :3, 3]
        scene.add_point_cloud(
            "/keyframes", P.astype(np.float32), (255, 200, 0), point_size=0.35, point_shape="circle"
        )
        for kind, color in EDGE_COLORS.items():
            f = self.ctl.model.frames
            segs = [
                (P[f.frame_of_node(e.a)], P[f.frame_of_node(e.b)])
                for e in self.ctl.model.edges()
                if e.kind == kind
            ]
            old = self._edges.pop(kind, None)
            if old is not None:
                old.remove()
            if segs:
                self._edges[kind] = scene.add_line_segments(
                    f"/edges/{kind}",
                    np.array(segs, np.float32),
                    color,
                    thickness=0.08 if kind != "odometry" else 0.04,
                )
        self.status.content = self._status_text(len(d.points))

    def _status_text(self, shown: int) -> str:
        from mapweave.ui.edits import summarize

        s = summarize(self.ctl.model)
        edges = ", ".join(f"{k} {v}" for k, v in sorted(s.edges.items()))
        ate = "n/a" if s.ate_rmse is None else f"{s.ate_rmse:.3f} m"
        p = self.ctl.view.proposal
        prop = "none" if p is None else f"{p.a}-{p.b} (fitness {p.fitness:.2f})"
        return (
            f"**{s.frames} frames**, {s.points} points ({shown} shown)  \n"
            f"edges: {edges}  \nATE RMSE: {ate}  \n"
            f"proposal: {prop}  \nlabelled: {s.labelled}{self._counts_text()}  \n"
            f"undo {s.undo} / redo {s.redo}  \n{self.message}"
        )

    def _counts_text(self) -> str:
        """`` (road 51234, car 812, ...)``: points per class, the 8 largest."""
        if self.labelset is None:
            return ""
        counts = list(class_counts(self.ctl.model, self.labelset).items())
        more = ", ..." if len(counts) > 8 else ""
        return " (" + ", ".join(f"{k} {v}" for k, v in counts[:8]) + more + ")" if counts else ""


def camera_of(client) -> CameraView:
    cam = client.camera
    return CameraView.from_wxyz(cam.wxyz, cam.position, cam.fov, cam.aspect)


def build_controller(
    path: str | Path | list,
    *,
    poses: str | Path | None = None,
    labelset: str | None = None,
    every: int = 1,
    edits: str | Path | None = None,
):
    """Frames of ``path`` (one or several agents' inputs) + saved edits (when present).

    Returns (controller, label set, save dir). Edits are kept in the session folder of a
    single session, else in ``edits`` or ``<first input>.mapweave-edits``. A SemanticKITTI
    sequence (the reader's ``point_labelset`` is ``semantickitti``) picks that set without
    ``labelset``; its raw ids are shown and edited as the set's training ids.
    """
    from mapweave.labels import load_labelset
    from mapweave.pipeline.session import is_session
    from mapweave.ui.edits import EditModel
    from mapweave.ui.export import load_edits
    from mapweave.ui.frames import load_frames, merge_frame_sets

    paths = [Path(p) for p in (path if isinstance(path, list | tuple) else [path])]
    first = paths[0]
    save_dir = (
        Path(edits)
        if edits
        else (
            first
            if len(paths) == 1 and is_session(first)
            else first.with_name(first.name + ".mapweave-edits")
        )
    )
    check_save_dir(save_dir)
    frames = merge_frame_sets([load_frames(p, poses=poses, every=every) for p in paths])
    ls = load_labelset(labelset or frames.labelset or "semantickitti")
    if frames.raw_labels is not None and ls != frames.raw_labelset:
        frames.read_raw_ids(ls)  # --labelset names another set: read the raw ids with it
    raw = frames.raw_labelset
    doc, labels = load_edits(save_dir, raw) if save_dir.is_dir() else (None, None)
    model = EditModel.restore(frames, doc, labels)
    ctl = AppController(model, lut=ls.color_lut(max(256, max(ls.ids) + 1)))
    return ctl, ls, save_dir


def check_save_dir(folder: Path) -> None:
    """Edits can be saved into ``folder`` (it is, or can be made as, a writable folder);
    else an InputError naming ``--edits``. Creates nothing: the folder is made on the first
    save."""
    from mapweave.io.outputs import FILE, check_output

    try:
        check_output(folder / "ui_edits.json", FILE)
    except InputError as e:
        raise InputError(
            f"cannot save edits: {e.bare_message} (choose a folder with --edits)",
            path=e.path,
            field="--edits",
        ) from None


def serve(
    path: str | Path | list,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    poses: str | Path | None = None,
    labelset: str | None = None,
    export_dir: str | Path | None = None,
    every: int = 1,
    edits: str | Path | None = None,
):
    """Starts the viser server with the app on it; returns (server, app).

    The address is checked before anything is loaded (:func:`~.gate.listen_address`: a bad
    host or a taken port is an InputError at once). On loopback viser listens on ``host``
    itself; on any other host viser listens on 127.0.0.1 and a :class:`~.gate.TokenGate` on
    ``host`` lets in only ``app.url`` (it carries a random token). ``app.url`` is the URL to
    open; ``app.stop()`` stops the gate and the server.
    """
    from mapweave.ui.gate import listen_address

    address = listen_address(host, port)
    ctl, ls, save_dir = build_controller(
        path, poses=poses, labelset=labelset, every=every, edits=edits
    )
    server, gate, url = _start_server(address)
    server.gui.configure_theme(control_width="large")
    if len(ctl.model.frames):
        c = ctl.model.poses[:, :3, 3].mean(axis=0)
        server.initial_camera.look_at = tuple(c)
        server.initial_camera.position = tuple(c + np.array([0.0, -25.0, 30.0]))
    export_dir = Path(export_dir) if export_dir else save_dir / "semantickitti"
    app = MapweaveApp(
        server,
        ctl,
        save_dir=save_dir,
        export_dir=export_dir,
        class_names=list(ls.names),
        class_ids=list(ls.ids),
        labelset=ls,
    )
    app.url, app.gate = url, gate
    return server, app


def _viser_server(host: str, port: int):
    """A started viser server, without viser's banner (``mapweave ui`` prints the URL to open:
    behind a token gate, viser's own address is not it)."""
    import contextlib
    import io

    import viser

    with contextlib.redirect_stdout(io.StringIO()):
        return viser.ViserServer(host=host, port=port, verbose=False)


def _start_server(address):
    """(viser server, token gate or None, URL to open) for a checked listen address."""
    from mapweave.ui.gate import TokenGate, new_token, url_host

    if address.loopback:
        server = _viser_server(address.bind_host, address.port)
        if address.port and server.get_port() != address.port:  # taken since the check
            server.stop()
            raise InputError(f"port {address.port} is already in use", field="--port")
        return server, None, f"http://{url_host(address.host)}:{server.get_port()}/"
    server = _viser_server("127.0.0.1", 0)
    token = new_token()
    try:
        gate = TokenGate(address, server.get_port(), token)
        gate.start()
    except BaseException:
        server.stop()
        raise
    return server, gate, f"http://{url_host(address.host)}:{gate.port}/{token}/"
