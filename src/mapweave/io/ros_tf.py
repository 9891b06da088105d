"""Static transforms of a bag (tf_static) as a small frame tree, and first-message look-ups."""

from __future__ import annotations

import logging
from collections import deque

import numpy as np

from mapweave.geometry import inv
from mapweave.io import ros_msgs as rm

log = logging.getLogger(__name__)


def first_message(bag, raw, topic: str):
    """The first decodable message of ``topic`` (None when it has none)."""
    for conn, _, data in raw({topic}):
        try:
            return bag.deserialize(data, conn.msgtype)
        except Exception as err:  # rosbags raises several types on undecodable data
            log.warning("%s: first message cannot be decoded (%s)", topic, err)
            return None
    return None


class TransformTree:
    """Transforms ``T_parent_child`` keyed by (parent, child); look-ups chain through frames."""

    def __init__(self, edges: dict[tuple[str, str], np.ndarray] | None = None):
        self.edges: dict[tuple[str, str], np.ndarray] = dict(edges or {})

    @classmethod
    def from_bag(cls, bag, raw, topics) -> TransformTree:
        """Every entry of the tf_static topics among ``topics`` (later entries win)."""
        edges = {}
        for conn, _, data in raw({t for t in topics if t.rstrip("/").endswith("tf_static")}):
            try:
                msg = bag.deserialize(data, conn.msgtype)
            except Exception as err:  # keep what is decodable
                log.warning("%s: undecodable message skipped (%s)", conn.topic, err)
                continue
            for tf in msg.transforms:
                parent = tf.header.frame_id.lstrip("/")
                child = tf.child_frame_id.lstrip("/")
                edges[(parent, child)] = rm.transform_matrix(tf.transform)
        return cls(edges)

    def __len__(self) -> int:
        return len(self.edges)

    def lookup(self, parent: str, child: str) -> np.ndarray | None:
        """4x4 ``T_parent_child`` (points of ``child`` into ``parent``), None if not connected."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        adj: dict[str, list[tuple[str, np.ndarray]]] = {}
        for (p, c), T in self.edges.items():
            adj.setdefault(p, []).append((c, T))
            adj.setdefault(c, []).append((p, inv(T)))
        seen = {parent: np.eye(4)}
        todo = deque([parent])
        while todo:
            frame = todo.popleft()
            if frame == child:
                return seen[frame]
            for nxt, T in adj.get(frame, []):
                if nxt not in seen:
                    seen[nxt] = seen[frame] @ T
                    todo.append(nxt)
        return None

    def describe(self) -> list[str]:
        return [
            f"{p} -> {c} (t = {np.round(T[:3, 3], 3).tolist()})"
            for (p, c), T in sorted(self.edges.items())
        ]
