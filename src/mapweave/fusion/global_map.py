"""The global map: EM-fused voxels of every agent, versioned, updated as agents arrive.

Paper 000's dynamic update: a new agent's local map is fused into the existing global map
without touching the maps already fused (eq. 10, sequential pairwise fusion in arrival order).
The global map keeps each agent's last map message (the compact snapshot of
:mod:`mapweave.fusion.messages`), so when a re-optimised pose graph moves an agent that is
already fused, the map is rebuilt from the snapshots in arrival order under the new transforms
(the scans are never re-integrated). Every change bumps ``version``.

Saved as ``global_map.npz`` (format ``mapweave.global_map``, version 1: fused voxels, merged
landmarks, version, arrival order, per-agent ``T_global_agent``) plus ``messages/<agent>.mwmp``
(the raw snapshots). A lost or duplicated message never reaches the map: snapshots go through a
:class:`MapReceiver`, which drops duplicates, old sequence numbers and corrupt messages.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.fusion.em_fusion import EMVoxelFusion, VoxelMapArrays
from mapweave.fusion.landmarks import merge_landmarks
from mapweave.fusion.messages import AGENT_ID_BYTES, MapMessage, MapReceiver, decode_message
from mapweave.fusion.registration import LandmarkSet
from mapweave.geometry import pose_distance
from mapweave.io.atomic import atomic_write_bytes, atomic_write_npz
from mapweave.io.npzfile import load_npz, require_arrays
from mapweave.io.versions import check_format_version

log = logging.getLogger(__name__)

FORMAT = "mapweave.global_map"
FORMAT_VERSION = 1


#: Where a map message's header holds its agent id: after magic (4 B), version and kind (2 B
#: each); :data:`~mapweave.fusion.messages.AGENT_ID_BYTES` long (the layout in
#: :mod:`mapweave.fusion.messages`).
AGENT_ID_OFFSET = 8


def message_agent(data: bytes) -> str:
    """The agent a map message names in its header (read without checking or decoding the
    message, to route it on arrival); '' for bytes too short to hold the id."""
    end = AGENT_ID_OFFSET + AGENT_ID_BYTES
    if len(data) < end:
        return ""
    return data[AGENT_ID_OFFSET:end].rstrip(b"\0").decode("utf-8", errors="replace")


def _no_landmarks() -> LandmarkSet:
    return LandmarkSet(np.zeros((0, 3)), np.zeros((0, 1)), np.zeros(0, dtype=str))


@dataclass
class Contribution:
    """One fusion step: which agent's snapshot went in, at which map version, what it did."""

    agent: str
    seq: int
    version: int
    matched: int
    added: int
    label_changed: int
    bytes: int
    # the EM alignment correction (4x4, global frame) fusion applied on top of T_global_agent
    T_correction: list = field(default_factory=lambda: np.eye(4).tolist())


@dataclass
class GlobalMap:
    """Fused voxels in the global frame plus the snapshots they were fused from."""

    fusion: EMVoxelFusion
    voxels: VoxelMapArrays | None = None
    landmarks: LandmarkSet = field(default_factory=_no_landmarks)
    landmark_obs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    version: int = 0
    order: list[str] = field(default_factory=list)  # arrival order of the fused agents
    transforms: dict[str, np.ndarray] = field(default_factory=dict)  # T_global_agent
    messages: dict[str, bytes] = field(default_factory=dict)  # raw snapshot per agent
    history: list[Contribution] = field(default_factory=list)
    receiver: MapReceiver = field(default_factory=MapReceiver)

    def __len__(self) -> int:
        return 0 if self.voxels is None else len(self.voxels)

    # ------------------------------------------------------------------ updates
    def receive(self, data: bytes, T_global_agent: np.ndarray) -> bool:
        """Take one message; fuse it when it is a new snapshot. Returns whether the map changed.

        A new snapshot of an agent already fused rebuilds the map from all snapshots (EM fusion
        is not reversible); a duplicated, old or corrupt message changes nothing.
        """
        msg = self.receiver.receive(data)
        if msg is None:
            return False
        known = msg.agent in self.messages
        self.messages[msg.agent] = bytes(data)
        self.transforms[msg.agent] = np.asarray(T_global_agent, dtype=np.float64)
        if known:
            self._rebuild()
        else:
            self.order.append(msg.agent)
            self._fuse(msg, self.transforms[msg.agent], len(data))
        return True

    def replace_transforms(
        self,
        transforms: dict[str, np.ndarray],
        tol_m: float = 0.01,
        tol_rad: float = np.deg2rad(0.05),
    ) -> bool:
        """New ``T_global_agent`` (after re-optimisation); rebuilds when any fused agent moved
        more than the tolerances. Returns whether it rebuilt."""
        moved = [
            a
            for a in self.order
            if a in transforms
            and any(np.greater(pose_distance(self.transforms[a], transforms[a]), (tol_m, tol_rad)))
        ]
        self.transforms.update(
            {a: np.asarray(T, float) for a, T in transforms.items() if a in self.transforms}
        )
        if moved:
            log.info("global map: agents %s moved; rebuilding from snapshots", moved)
            self._rebuild()
        return bool(moved)

    def _rebuild(self) -> None:
        self.voxels, self.landmarks, self.landmark_obs = None, _no_landmarks(), np.zeros(0)
        self.history = []
        for agent in self.order:
            data = self.messages[agent]
            self._fuse(decode_message(data), self.transforms[agent], len(data))

    def _fuse(self, msg: MapMessage, T: np.ndarray, nbytes: int) -> None:
        T_total = T @ msg.T_agent_map
        if self.voxels is None or len(self.voxels) == 0:
            self.voxels = self.fusion.to_lattice(msg.voxels, T_total)
            matched = added = changed = 0
            added, T_corr = len(self.voxels), np.eye(4)
        else:
            self.voxels, s = self.fusion.fuse(self.voxels, msg.voxels, T_total)
            matched, added, changed = s.matched, s.added, s.label_changed
            T_corr = s.T_correction
        if msg.landmarks is not None and len(msg.landmarks):
            if (
                len(self.landmarks)
                and self.landmarks.descriptors.shape[1] != msg.landmarks.descriptors.shape[1]
            ):
                raise InputError(
                    "landmark descriptor sizes differ between agents",
                    field=f"{msg.agent}.landmarks",
                )
            base = (
                self.landmarks
                if len(self.landmarks)
                else LandmarkSet(
                    np.zeros((0, 3)),
                    np.zeros((0, msg.landmarks.descriptors.shape[1])),
                    np.zeros(0, dtype=str),
                )
            )
            self.landmarks, self.landmark_obs, _ = merge_landmarks(
                base,
                msg.landmarks,
                T_total,
                global_obs=self.landmark_obs,
                incoming_obs=msg.landmark_obs,
            )
        self.version += 1
        self.history.append(
            Contribution(
                msg.agent,
                msg.seq,
                self.version,
                int(matched),
                int(added),
                int(changed),
                int(nbytes),
                np.asarray(T_corr, dtype=np.float64).tolist(),
            )
        )

    def placed(self, agent: str) -> np.ndarray:
        """The transform that placed ``agent``'s map voxels in the fused map: the EM alignment
        correction of its last fusion step times ``T_global_agent`` (times the message's
        ``T_agent_map``, identity for the mission's maps). Evaluations that compare a local map
        with the fused map cell by cell must snap the local map with this, not with
        ``T_global_agent`` alone: a correction of a centimetre moves voxels near a cell border
        into the neighbouring cell."""
        steps = [c for c in self.history if c.agent == agent]
        T_corr = np.asarray(steps[-1].T_correction, float) if steps else np.eye(4)
        return T_corr @ self.transforms[agent]

    # ------------------------------------------------------------------ files
    def save(self, folder: str | Path) -> None:
        """``folder/global_map.npz`` and ``folder/messages/<agent>.mwmp`` (atomic writes)."""
        folder = Path(folder)
        v = self.voxels or VoxelMapArrays(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 1)))
        meta = {
            "order": self.order,
            "version": self.version,
            "transforms": {a: T.tolist() for a, T in self.transforms.items()},
            "history": [c.__dict__ for c in self.history],
            "voxel": self.fusion.voxel,
        }
        for agent, data in self.messages.items():
            atomic_write_bytes(folder / "messages" / f"{agent}.mwmp", data)
        atomic_write_npz(
            folder / "global_map.npz",
            compresslevel=6,
            format=FORMAT,
            format_version=FORMAT_VERSION,
            meta=json.dumps(meta),
            centers=v.centers,
            occupancy=v.occupancy,
            class_probs=v.class_probs,
            landmark_positions=self.landmarks.positions,
            landmark_descriptors=self.landmarks.descriptors,
            landmark_classes=self.landmarks.classes.astype(str),
            landmark_obs=self.landmark_obs,
        )

    @classmethod
    def load(cls, folder: str | Path, fusion: EMVoxelFusion) -> GlobalMap:
        """Read what :meth:`save` wrote; the snapshots are re-checked (CRC) on the way in."""
        path = Path(folder) / "global_map.npz"
        d = load_npz(path, what="global map")
        if str(d.get("format", "")) != FORMAT:
            raise InputError(f"expected a {FORMAT} file", path=path, field="format")
        check_format_version(d.get("format_version"), FORMAT_VERSION, path=path, what="global map")
        arrays = ("meta", "centers", "occupancy", "class_probs", "landmark_positions")
        arrays += ("landmark_descriptors", "landmark_classes", "landmark_obs")
        require_arrays(d, arrays, path=path, what="global map")
        try:
            meta = json.loads(str(d["meta"]))
            order, version = list(meta["order"]), int(meta["version"])
            transforms = {a: np.asarray(T, float) for a, T in meta["transforms"].items()}
            history = [Contribution(**c) for c in meta["history"]]
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as e:
            raise InputError(f"corrupt map metadata ({e})", path=path, field="meta") from None
        gm = cls(fusion)
        gm.voxels = VoxelMapArrays(d["centers"], d["occupancy"], d["class_probs"])
        gm.landmarks = LandmarkSet(
            d["landmark_positions"], d["landmark_descriptors"], d["landmark_classes"]
        )
        gm.landmark_obs = d["landmark_obs"]
        gm.version, gm.order, gm.transforms, gm.history = version, order, transforms, history
        for agent in gm.order:
            f = Path(folder) / "messages" / f"{agent}.mwmp"
            if not f.is_file():
                raise InputError("missing map message of a fused agent", path=f)
            data = f.read_bytes()
            if gm.receiver.receive(data) is None:
                raise InputError("corrupt map message", path=f)
            gm.messages[agent] = data
        return gm
