"""Map messages: round trip, size, corruption, and a receiver facing loss and duplicates."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.fusion.em_fusion import EMVoxelFusion, VoxelMapArrays
from mapweave.fusion.messages import MapMessage, MapReceiver, decode_message, encode_message
from mapweave.fusion.registration import LandmarkSet

V = 0.2


def lattice_map(rng, n=20_000, C=19, origin=(0, 0, 0)):
    ijk = np.unique(rng.integers(-200, 200, (n, 3)), axis=0) + np.asarray(origin)
    q = rng.dirichlet(np.full(C, 0.3), len(ijk)).astype(np.float32)
    return VoxelMapArrays((ijk + 0.5) * V, rng.uniform(0.5, 1.0, len(ijk)), q)


def message(rng, agent="uav1", seq=0, **kw):
    lm = LandmarkSet(
        rng.normal(size=(4, 3)) * 10,
        rng.normal(size=(4, 8)),
        ["text", "object:car", "text", "object:sign"],
    )
    return MapMessage(agent, seq, V, lattice_map(rng, **kw), lm, np.array([1, 2, 3, 4.0]))


def test_round_trip_keeps_geometry_exact_and_probabilities_close():
    rng = np.random.default_rng(0)
    msg = message(rng)
    data = encode_message(msg, top_k=3)
    back = decode_message(data)
    assert back.agent == "uav1" and back.seq == 0 and back.nbytes == len(data)
    order = np.lexsort(msg.voxels.centers.T[::-1])
    back_order = np.lexsort(back.voxels.centers.T[::-1])
    a, b = msg.voxels, back.voxels
    assert np.allclose(a.centers[order], b.centers[back_order], atol=1e-9)
    assert np.abs(a.occupancy[order] - b.occupancy[back_order]).max() <= 0.5 / 255 + 1e-6
    q_a, q_b = a.class_probs[order], b.class_probs[back_order]
    assert np.allclose(q_b.sum(axis=1), 1.0, atol=1e-5)
    top = np.argsort(-q_a, axis=1)[:, :3]
    # top-3 values survive within quantisation plus the renormalisation of the rest
    assert np.abs(np.take_along_axis(q_a, top, 1) - np.take_along_axis(q_b, top, 1)).max() < 0.02
    margin = np.diff(np.sort(q_a, axis=1)[:, -2:], axis=1)[:, 0]
    clear = margin > 0.01
    assert np.all(q_a[clear].argmax(1) == q_b[clear].argmax(1))
    assert np.allclose(back.landmarks.positions, msg.landmarks.positions, atol=1e-4)
    assert list(back.landmarks.classes) == list(msg.landmarks.classes)
    assert back.landmark_obs.tolist() == [1, 2, 3, 4]


def test_message_is_compact():
    rng = np.random.default_rng(1)
    msg = message(rng, n=50_000)
    n = len(msg.voxels)
    raw = n * (3 * 4 + 4 + 19 * 4)  # float32 centres, occupancy, class probabilities
    assert len(encode_message(msg)) < 0.12 * raw


@pytest.mark.parametrize("where", [5, 20, 40, 100, -1])
def test_corrupt_messages_rejected(where):
    data = bytearray(encode_message(message(np.random.default_rng(2), n=500)))
    data[where] ^= 0x41
    with pytest.raises(InputError):
        decode_message(bytes(data))


def test_truncated_and_foreign_messages_rejected():
    data = encode_message(message(np.random.default_rng(3), n=500))
    for cut in (10, 36, len(data) - 1):
        with pytest.raises(InputError, match="truncated|payload"):
            decode_message(data[:cut])
    with pytest.raises(InputError, match="magic"):
        decode_message(b"XXXX" + data[4:])
    newer = data[:4] + struct.pack("<H", 99) + data[6:]
    with pytest.raises(InputError, match="version"):
        decode_message(newer)
    with pytest.raises(InputError, match="agent"):
        encode_message(MapMessage("a" * 17, 0, V, lattice_map(np.random.default_rng(0), 10)))


def test_receiver_survives_loss_duplicates_corruption_and_dropout():
    rng = np.random.default_rng(4)
    a = [message(rng, "uav1", s, n=3000) for s in range(4)]
    b = [message(rng, "uav2", s, n=3000, origin=(50, 0, 0)) for s in range(3)]
    wire = {(m.agent, m.seq): encode_message(m) for m in a + b}
    corrupt = bytearray(wire[("uav1", 3)])
    corrupt[60] ^= 0xFF
    rx = MapReceiver()
    sequence = [
        wire[("uav1", 0)],
        wire[("uav2", 0)],
        wire[("uav1", 1)],
        wire[("uav1", 1)],
        # uav1 seq 2 is lost; uav2 seq 1 arrives after seq 2 (reordered: too old)
        wire[("uav2", 2)],
        wire[("uav2", 1)],
        bytes(corrupt),
    ]
    # ... and uav2 then drops out of the mission
    accepted = [rx.receive(d) for d in sequence]
    assert [m is not None for m in accepted] == [True, True, True, False, True, False, False]
    assert rx.stats.duplicates == 2 and rx.stats.corrupt == 1 and rx.stats.lost == 1
    snaps = rx.snapshots()
    assert [(m.agent, m.seq) for m in snaps] == [("uav1", 1), ("uav2", 2)]
    # bytes are counted for every decodable message, duplicates included
    assert rx.stats.bytes["uav1"] == len(wire[("uav1", 0)]) + 2 * len(wire[("uav1", 1)])
    # the global map from the snapshots equals fusing the last good maps directly
    fusion = EMVoxelFusion(voxel=V, iterations=0)
    from_rx, _ = fusion.fuse_sequence([(m.voxels, np.eye(4)) for m in snaps])
    direct, _ = fusion.fuse_sequence(
        [
            (decode_message(wire[("uav1", 1)]).voxels, np.eye(4)),
            (decode_message(wire[("uav2", 2)]).voxels, np.eye(4)),
        ]
    )
    assert np.array_equal(from_rx.centers, direct.centers)
    assert np.array_equal(from_rx.class_probs, direct.class_probs)
