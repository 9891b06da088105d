"""Fusion speed: EM voxel fusion of two large maps, its growth with size, the pose graph.

* ``fusion_2x{N}_wall`` / ``_cpu``: :class:`mapweave.fusion.em_fusion.EMVoxelFusion` fusing two
  random lattice maps of N voxels each (19 classes, ~70% overlap, a 0.1 rad / 0.5 m relative
  pose), against the conventional association step alone: a scipy cKDTree on the global map
  plus a 1-NN query of all incoming voxels (no EM, no Bayes update). Target: 2 x 1 M in 5 s.
* ``fusion_2x{N}_em_association_wall``: the same fusion with ``association="em"`` (eq. 14's
  argmin picks the pairs, issue 24) against ``"cell"`` (the default) on the same maps.
* ``fusion_class_{variant}_accuracy`` / ``_log_loss`` / ``_broken``: the class model of eqs.
  (9) and (19) (issue 24 item 6; ``mixed`` = before issue 24, ``categorical``, ``binary`` as
  printed) on two agents' maps of a wall with known labels (:mod:`bench.fusion_class_model`):
  fused voxel label accuracy and true-class log loss against the local maps', voxels whose
  label fusion broke against those it corrected.
* ``fusion_demo[_quick]_{setting}_{agent}_colabelled_accuracy`` / ``_corrected``, ``_min_gain``,
  ``_min_fused_accuracy``: fusion with learned semantics on the demo's mission, co-labelled
  overlap, fused against local, corrected against broken voxels, beside the label-image run as
  upper bound (:mod:`bench.fusion_semantics`, issue 16 item 4; target: fused >= local + 0.02
  for every agent and >= 0.95).
* ``fusion_scaling_exponent``: slope of log(time) over log(N) for N = 1/8 .. 1 of the full
  size (N log N gives slightly above 1); reference 1.0.
* ``pose_graph_1000_loop``: batch Levenberg-Marquardt of
  :class:`mapweave.graph.pose_graph.MultiAgentPoseGraph` on 1000 odometry poses plus one loop
  closure (Cauchy kernel), against gtsam ISAM2 adding the same loop to a 1000-pose graph;
  the design notes' reference figure is 40 ms.
* ``pose_graph_1000_loop_incremental_one_update``: the same loop added to the solved chain
  through :class:`mapweave.graph.incremental.IncrementalPoseGraph` with one ISAM2 update
  (Gaussian loop), against gtsam's own ISAM2 update of the same kind in the same run (target:
  within 2x). ``pose_graph_1000_loop_incremental``: converged (default ``max_updates``, Cauchy
  kernel: equal to batch LM within tolerance) against 40 ms; ``_vs_batch``: against the batch
  LM of the same graph.
* ``map_message_bytes_per_voxel``: encoded size of a 1/8-size map against float32 raw arrays.
"""

from __future__ import annotations

import time

import numpy as np

from bench.common import result


def _random_map(n: int, rng, C: int = 19, v: float = 0.2):
    from mapweave.fusion.em_fusion import VoxelMapArrays

    side = int(np.ceil((n / 2) ** (1 / 3)))
    cells = rng.choice(2 * side**3, n, replace=False)
    ijk = np.column_stack(np.unravel_index(cells, (2 * side, side, side)))
    q = rng.random((n, C), dtype=np.float32)
    q /= q.sum(axis=1, keepdims=True)
    return VoxelMapArrays((ijk + 0.5) * v, rng.uniform(0.5, 0.95, n), q)


def _time_fusion(n: int, rng, association: str = "cell") -> tuple[float, float, float]:
    """(wall s, cpu s, k-d tree reference wall s) for fusing two n-voxel maps."""
    from scipy.spatial import cKDTree

    from mapweave.fusion.em_fusion import EMVoxelFusion, VoxelMapArrays
    from mapweave.geometry import inv, make_pose, so3_exp, transform_points

    a, b = _random_map(n, rng), _random_map(n, rng)
    T = make_pose(so3_exp([0, 0, 0.1]), [0.5, 0.3, 0.0])
    b = VoxelMapArrays(transform_points(inv(T), b.centers), b.occupancy, b.class_probs)
    t0, c0 = time.perf_counter(), time.process_time()
    EMVoxelFusion(association=association).fuse(a, b, T)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    cKDTree(a.centers).query(
        transform_points(T, b.centers), k=1, distance_upper_bound=0.3, workers=2
    )
    return wall, cpu, time.perf_counter() - t0


def _odometry_chain(n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Drifting odometry around a circle of n 1 m steps, and the true loop T_last_first."""
    from mapweave.geometry import make_pose, se3_exp

    step = make_pose(None, [1.0, 0, 0]) @ se3_exp([0, 0, 0, 0, 0, 2 * np.pi / n])
    poses = [np.eye(4)]
    for _ in range(n - 1):
        poses.append(
            poses[-1] @ step @ se3_exp(np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.001, 3)])
        )
    return np.stack(poses), step


def _time_pose_graph(n: int, rng) -> tuple[float, float, float]:
    """(our batch LM wall s, its cpu s, gtsam ISAM2 loop-update wall s) for n poses + a loop."""
    import gtsam

    from mapweave.graph.pose_graph import EdgeKind, MultiAgentPoseGraph, PoseEdge

    poses, loop_T = _odometry_chain(n, rng)
    g = MultiAgentPoseGraph()
    g.add_agent("a", poses)
    g.add_edge(PoseEdge(("a", n - 1), ("a", 0), loop_T, EdgeKind.LOOP))
    g.optimize()  # warm-up (imports, first allocation)
    g2 = MultiAgentPoseGraph()
    g2.add_agent("a", poses)
    g2.add_edge(PoseEdge(("a", n - 1), ("a", 0), loop_T, EdgeKind.LOOP))
    t0, c0 = time.perf_counter(), time.process_time()
    g2.optimize()
    ours, ours_cpu = time.perf_counter() - t0, time.process_time() - c0

    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.005] * 3 + [0.05] * 3))
    isam = gtsam.ISAM2()
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(poses[0]), noise))
    for k in range(n):
        values.insert(k, gtsam.Pose3(poses[k]))
        if k:
            graph.add(
                gtsam.BetweenFactorPose3(
                    k - 1, k, gtsam.Pose3(np.linalg.inv(poses[k - 1]) @ poses[k]), noise
                )
            )
    isam.update(graph, values)
    loop = gtsam.NonlinearFactorGraph()
    loop.add(gtsam.BetweenFactorPose3(n - 1, 0, gtsam.Pose3(loop_T), noise))
    t0 = time.perf_counter()
    isam.update(loop, gtsam.Values())
    isam.calculateEstimate()
    return ours, ours_cpu, time.perf_counter() - t0


def _time_incremental(n: int, rng) -> dict[str, float]:
    """Wall s of adding one loop to an n-pose chain already solved: gtsam's own ISAM2 update
    (Gaussian loop, one update call), mapweave's :class:`IncrementalPoseGraph` with one update
    (Gaussian, the same work plus its bookkeeping) and converged to the batch solution
    (Cauchy kernel, the default), and the batch LM of the same graph (Cauchy)."""
    import gtsam

    from mapweave.graph.incremental import IncrementalPoseGraph
    from mapweave.graph.pose_graph import EdgeKind, PoseEdge

    poses, loop_T = _odometry_chain(n, rng)
    out = {}
    for name, robust, updates in (("one", "none", 1), ("converged", "cauchy", 30)):
        g = IncrementalPoseGraph(robust=robust, max_updates=updates)
        g.add_agent("a", poses)
        g.optimize()
        g.add_edge(PoseEdge(("a", n - 1), ("a", 0), loop_T, EdgeKind.LOOP))
        t0 = time.perf_counter()
        g.optimize()
        out[name], out[name + "_updates"] = time.perf_counter() - t0, g.last_updates
        t0 = time.perf_counter()
        g.optimize_batch()
        out[name + "_batch"] = time.perf_counter() - t0
    isam = gtsam.ISAM2()
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(
        gtsam.PriorFactorPose3(0, gtsam.Pose3(poses[0]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6))
    )
    odo = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.005] * 3 + [0.05] * 3))
    for k in range(n):
        values.insert(k, gtsam.Pose3(poses[k]))
        if k:
            T = gtsam.Pose3(np.linalg.inv(poses[k - 1]) @ poses[k])
            graph.add(gtsam.BetweenFactorPose3(k - 1, k, T, odo))
    isam.update(graph, values)
    loop = gtsam.NonlinearFactorGraph()
    loop_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01] * 3 + [0.1] * 3))
    loop.add(gtsam.BetweenFactorPose3(n - 1, 0, gtsam.Pose3(loop_T), loop_noise))
    t0 = time.perf_counter()
    isam.update(loop, gtsam.Values())
    isam.calculateEstimate()
    out["gtsam"] = time.perf_counter() - t0
    return out


def _message_size(n: int, rng) -> float:
    from mapweave.fusion.messages import MapMessage, encode_message

    m = _random_map(n, rng)
    return len(encode_message(MapMessage("uav1", 0, 0.2, m))) / n


def _class_model_rows(quick: bool) -> list[dict]:
    from bench.fusion_class_model import VARIANTS, scores

    rows = []
    for v in VARIANTS:
        s = scores(v, n_side=100 if quick else 200)
        rows += [
            result(
                f"fusion_class_{v}_accuracy",
                s["fused_accuracy"],
                "",
                "local maps",
                s["local_accuracy"],
            ),
            result(
                f"fusion_class_{v}_log_loss",
                s["fused_log_loss"],
                "nat",
                "local maps",
                s["local_log_loss"],
            ),
            result(f"fusion_class_{v}_broken", s["broken"], "voxels", "corrected", s["corrected"]),
        ]
    return rows


def run(quick: bool) -> list[dict]:
    rng = np.random.default_rng(0)
    full = 200_000 if quick else 1_000_000
    sizes = [full // 8, full // 4, full // 2, full]
    times = {n: _time_fusion(n, rng) for n in sizes}
    wall, cpu, kd = times[full]
    slope = float(np.polyfit(np.log(sizes), np.log([times[n][0] for n in sizes]), 1)[0])
    cell_wall = _time_fusion(full, np.random.default_rng(1), "cell")[0]
    em_wall = _time_fusion(full, np.random.default_rng(1), "em")[0]
    ours, ours_cpu, isam = _time_pose_graph(1000, rng)
    inc = _time_incremental(1000, np.random.default_rng(2))
    bpv = _message_size(full // 8, rng)
    tag = f"2x{full // 1000}k"
    return [
        result(
            f"fusion_{tag}_wall",
            wall,
            "s",
            "cKDTree 1-NN only",
            kd,
        ),
        result(
            f"fusion_{tag}_cpu",
            cpu,
            "s",
            "target (issue 6)",
            5.0 * full / 1_000_000,
        ),
        result(
            f"fusion_{tag}_em_association_wall",
            em_wall,
            "s",
            "association cell",
            cell_wall,
        ),
        result(
            "fusion_scaling_exponent",
            slope,
            "",
            "linear",
            1.0,
        ),
        result(
            "pose_graph_1000_loop",
            ours,
            "s",
            "gtsam ISAM2 update",
            isam,
        ),
        result(
            "pose_graph_1000_loop_cpu",
            ours_cpu,
            "s",
            "design notes (40 ms)",
            0.040,
        ),
        result(
            "pose_graph_1000_loop_incremental_one_update",
            inc["one"],
            "s",
            "gtsam ISAM2 update (target 2x)",
            inc["gtsam"],
        ),
        result(
            "pose_graph_1000_loop_incremental",
            inc["converged"],
            "s",
            "design notes (40 ms)",
            0.040,
            updates=inc["converged_updates"],
        ),
        result(
            "pose_graph_1000_loop_incremental_vs_batch",
            inc["converged"],
            "s",
            "batch LM, same graph",
            inc["converged_batch"],
        ),
        result(
            "map_message_bytes_per_voxel",
            bpv,
            "B",
            "float32 arrays",
            92.0,
        ),
    ] + _extra_rows(quick)


def _extra_rows(quick: bool) -> list[dict]:
    """The class-model rows and the learned-semantics demo rows (:mod:`bench.fusion_semantics`)."""
    from bench.fusion_semantics import BENCH_SETTINGS
    from bench.fusion_semantics import run as semantics

    return _class_model_rows(quick) + semantics(quick, BENCH_SETTINGS)


if __name__ == "__main__":
    for row in run(quick=True):
        print(row)
