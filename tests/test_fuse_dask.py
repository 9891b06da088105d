"""EM voxel fusion on dask, tile by tile, against the one-process fusion (issue 18 item 6).

The claim is bit-for-bit equality (not a tolerance): every voxel's E-step reads the same
candidates (the halo is exactly the neighbours' border cells) and the M-step fuses the same
voxels in the same order with the same elementwise float32 arithmetic
(mapweave.fusion.tiles). Tiles are made small here (a metre or a few) so that most voxels
sit near a tile border. The reference is mapweave.fusion.em_fusion run in this process, which
the fusion tests check against hand-computed values; the mission test compares with the tiny
mission's fused map of the shared fixture.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("distributed", reason="dask.distributed (the cluster extra) not installed")

from mapweave.fusion import tiles  # noqa: E402
from mapweave.fusion.em_fusion import EMVoxelFusion, VoxelMapArrays  # noqa: E402
from mapweave.fusion.lattice import cell_index  # noqa: E402
from mapweave.geometry import make_pose, so3_exp  # noqa: E402
from mapweave.pipeline.dask_fusion import DaskFusion, TiledVoxels, dask_client  # noqa: E402


@pytest.fixture(scope="module")
def client():
    with dask_client(n_workers=2) as c:
        yield c


def random_map(n: int, rng, C: int = 6, v: float = 0.2) -> VoxelMapArrays:
    """n voxels on the lattice in a 2:1:1 box, half the cells filled, random classes (a
    third of the voxels unlabelled: uniform)."""
    side = int(np.ceil((n / 2) ** (1 / 3)))
    cells = rng.choice(2 * side**3, n, replace=False)
    ijk = np.column_stack(np.unravel_index(cells, (2 * side, side, side)))
    q = rng.random((n, C), dtype=np.float32) ** 4
    q /= q.sum(axis=1, keepdims=True)
    q[rng.random(n) < 1 / 3] = 1.0 / C
    return VoxelMapArrays((ijk + 0.5) * v, rng.uniform(0.5, 0.95, n), q)


def agent_maps(k: int, n: int, seed: int = 0):
    """k agents' maps of one box (each on the lattice of its own frame, as a session's map
    is) and their ``T_global_agent``: small rotations and sub-voxel shifts, so cells split
    and merge between the maps."""
    rng = np.random.default_rng(seed)
    return [
        (
            random_map(n, rng),
            make_pose(so3_exp([0, 0, 0.05 * i]), [0.37 * i, 0.21 * i, 0.03 * i]),
        )
        for i in range(k)
    ]


def assert_same_map(a: VoxelMapArrays, b: VoxelMapArrays) -> None:
    assert len(a) == len(b)
    assert np.array_equal(a.centers, b.centers)
    assert np.array_equal(a.occupancy, b.occupancy)
    assert np.array_equal(a.class_probs, b.class_probs)


@pytest.mark.parametrize("association", ["cell", "em"])
def test_tiled_sequence_equals_one_process(client, association):
    maps = agent_maps(3, 4000)
    base = EMVoxelFusion(association=association, class_model="categorical")
    ref, ref_stats = base.fuse_sequence(maps)
    out, stats = DaskFusion(base, client, tile_m=1.0).fuse_sequence(maps)
    assert isinstance(out, TiledVoxels) and len(out) == len(ref)
    assert len(out.cores) >= 6  # many tiles, so many voxels near a border
    assert_same_map(out.local(), ref)
    for s, r in zip(stats, ref_stats, strict=True):
        assert (s.matched, s.added, s.duplicates, s.label_changed) == (
            r.matched,
            r.added,
            r.duplicates,
            r.label_changed,
        )
        assert np.array_equal(s.T_correction, r.T_correction)
        assert not np.allclose(r.T_correction, np.eye(4))  # the alignment step did run


def test_border_voxels_need_the_halo(client):
    """Without the halo the E-step of border voxels would miss candidates: the shuffled maps
    have many incoming voxels whose own cell is on a tile edge, and the tiled fusion still
    equals the one-process one (the previous test); here, the halo is what they read."""
    maps = agent_maps(2, 4000, seed=1)
    f = EMVoxelFusion()
    g = f.to_lattice(*maps[0])
    ijk = cell_index(g.centers, f.voxel)
    tc = int(round(1.0 / f.voxel))
    on_edge = np.any((ijk[:, :2] % tc == 0) | (ijk[:, :2] % tc == tc - 1), axis=1)
    assert on_edge.mean() > 0.3
    parts = tiles.split(ijk, tc)
    some = max(parts, key=lambda t: len(parts[t]))
    borders = [
        tiles.border(tiles.TileVoxels(tiles.subset(g, r), np.zeros(len(r), np.int64)), t, tc, 0.2)
        for t, r in parts.items()
        if t != some
    ]
    own = tiles.TileVoxels(tiles.subset(g, parts[some]), np.zeros(len(parts[some]), np.int64))
    ctx = tiles.context(f, own, some, borders)
    halo = len(ctx.centers) - ctx.n_core
    assert halo > 0
    # the halo is exactly the voxels of other tiles within one cell (in x and y) of this one
    t = tiles.tile_of(ijk, tc)
    lo, hi = np.array(some) * tc - 1, (np.array(some) + 1) * tc
    near = np.all((ijk[:, :2] >= lo) & (ijk[:, :2] <= hi), axis=1) & np.any(t != some, axis=1)
    assert halo == int(near.sum())


def test_global_map_rebuild_on_dask(client):
    """GlobalMap with the dask fusion: arrivals, then a moved agent (rebuild from snapshots)
    give the same map as the one-process GlobalMap."""
    from mapweave.fusion.global_map import GlobalMap
    from mapweave.fusion.messages import MapMessage, encode_message

    maps = agent_maps(3, 3000, seed=2)
    msgs = [encode_message(MapMessage(f"uav{i}", 0, 0.2, m)) for i, (m, _) in enumerate(maps)]
    one, tiled = (
        GlobalMap(EMVoxelFusion()),
        GlobalMap(DaskFusion(EMVoxelFusion(), client, tile_m=1.6)),
    )
    for g in (one, tiled):
        for data, (_, T) in zip(msgs, maps, strict=True):
            assert g.receive(data, T)
    assert_same_map(tiled.voxels.local(), one.voxels)
    moved = {"uav1": make_pose(so3_exp([0, 0, 0.07]), [0.5, 0.2, 0.0])}
    assert one.replace_transforms(moved) and tiled.replace_transforms(moved)
    assert_same_map(tiled.voxels.local(), one.voxels)
    assert [c.__dict__ for c in tiled.history] == [c.__dict__ for c in one.history]


def test_class_count_mismatch_is_an_input_error(client):
    from mapweave.errors import InputError

    (m, T), (m2, T2) = agent_maps(2, 500)
    f = DaskFusion(EMVoxelFusion(), client, tile_m=1.0)
    g = f.to_lattice(m, T)
    bad = VoxelMapArrays(m2.centers, m2.occupancy, m2.class_probs[:, :3])
    with pytest.raises(InputError, match="class counts differ"):
        f.fuse(g, bad, T2)


@pytest.mark.slow
def test_mission_fused_on_dask_equals_fixture(client, sessions, fused):
    """The tiny mission's sessions fused with the agents' maps rendered and the global map
    fused on dask (small tiles) give the fused fixture's maps, bit for bit."""
    from mapweave.pipeline.dask_fusion import gathered, run_each, wrapper
    from mapweave.pipeline.mission import MissionPipeline
    from missions import mission_config

    pipe = MissionPipeline(
        mission_config(), fusion_wrapper=wrapper(client, tile_m=3.2), run_each=run_each(client)
    )
    res = gathered(pipe.run_mission(sessions))
    assert isinstance(res.global_map.voxels, VoxelMapArrays)
    for agent, m in fused.local_maps.items():
        assert_same_map(res.local_maps[agent], m)
    assert_same_map(res.global_map.voxels, fused.global_map.voxels)
    assert res.global_map.order == fused.global_map.order


def test_unreachable_scheduler_names_the_address():
    import socket

    from mapweave.errors import InputError

    with socket.socket() as s:  # a free port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(InputError, match="address") as err:
        with dask_client(f"tcp://127.0.0.1:{port}"):
            pass
    assert f"127.0.0.1:{port}" in str(err.value)


def test_cli_address_needs_dask_scheduler(tmp_path):
    from mapweave.cli import main

    rc = main(["fuse", str(tmp_path), "--out", str(tmp_path / "o"), "--address", "tcp://x:1"])
    assert rc == 2
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_fuse_cli_scheduler_dask(sessions, fused, tmp_path):
    """``mapweave fuse S1 S2 --scheduler dask`` (its own LocalCluster) writes the run folder
    with the one-process fusion's global map."""
    from mapweave.cli import main
    from mapweave.fusion.em_fusion import EMVoxelFusion
    from mapweave.fusion.global_map import GlobalMap

    out = tmp_path / "run"
    env_cfg = ["--config", str(_config_file(tmp_path))]
    rc = main([*env_cfg, "fuse", *map(str, sessions), "--out", str(out), "--scheduler", "dask"])
    assert rc == 0
    assert (out / "map.ply").is_file()
    g = GlobalMap.load(out, EMVoxelFusion())
    assert_same_map(g.voxels, fused.global_map.voxels)


def _config_file(folder):
    """The tiny mission's config (missions.mission_config) as a --config file."""
    import yaml

    from missions import mission_config

    f = folder / "mission.yaml"
    f.write_text(yaml.safe_dump(mission_config().model_dump(mode="json")))
    return f
