"""Simulated Ouster packet bags: one agent's flight recorded as an Ouster ROS 2 driver would.

The bag (ROS 2, mcap) holds what ``ouster-ros`` records and nothing else: ``/ouster/metadata``
(std_msgs/String, the sensor's metadata JSON), ``/ouster/lidar_packets`` and
``/ouster/imu_packets`` (``ouster_sensor_msgs/msg/PacketMsg``, the UDP payloads). No tf, no
PointCloud2, no camera: a reader must decode the packets (:mod:`mapweave.io.ouster`).

Sensor: ouster-sdk's design-value OS-1-64 (``SensorInfo.from_default``, LEGACY profiles; mode
1024x10 unless asked), with the IMU-to-sensor extrinsic set to the simulated rig's (the IMU is
``base_link``, the sensor frame is the simulator's ``lidar`` frame). The rays are the sensor's
own beams: a beam's direction and origin come from the SDK's ``XYZLut`` (range r maps to
``origin + r * direction``), so its beam altitude/azimuth angles and the 15.8 mm
beam-origin offset are those a real decoder uses; column ``c`` fires at ``c / 1024`` of the
period and every ray is cast from the pose at its firing time
(:func:`mapweave.sim.lidar.simulate_sweep` with the os1-64 preset's measurement model: noise,
dropout, intensity). Ranges are quantised to millimetres, intensity to the 8-bit
REFLECTIVITY field; packets come from ``ouster.sdk.core.frame_to_packets``.

IMU packets are written by hand in the LEGACY IMU layout of the Ouster firmware user manual
(48 bytes, little-endian: system, accelerometer and gyroscope timestamps as uint64 ns, then
acceleration x, y, z in g and angular velocity x, y, z in deg/s as float32); the SDK has no IMU
packet writer. Its ``g`` is :data:`G`.

Clocks: the sensor counts from power-on (TIME_FROM_INTERNAL_OSC, :data:`SENSOR_CLOCK0` s at the
flight's start); each packet's record time is the bag time of its last column plus
:data:`LATENCY`, as a driver stamps what it receives. Ground truth files are the simulator's
usual ones (:meth:`mapweave.sim.agent.AgentRecorder.write_ground_truth`; labels in the order
a decoder yields the points: beam row, then column).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from mapweave.geometry import inv
from mapweave.sim.agent import AgentRecorder
from mapweave.sim.imu import ImuModel, simulate_imu
from mapweave.sim.lidar import lidar_model, simulate_sweep
from mapweave.sim.mission import T0, MissionSpec, agent_plans, sensors_for
from mapweave.sim.scenarios import build_scene
from mapweave.sim.trajectory import SplineTrajectory

G = 9.80665  # ouster-sdk converts the packets' g to m/s^2 with this
SENSOR_CLOCK0 = 1234.5  # sensor clock at the flight's start (s since power-on)
LATENCY = 0.0002  # record time after the packet's last column (s)
TOPICS = dict(lidar="/ouster/lidar_packets", imu="/ouster/imu_packets", metadata="/ouster/metadata")
PACKET_TYPE = "ouster_sensor_msgs/msg/PacketMsg"


def sensor_info(mode: str = "1024x10", T_base_lidar: np.ndarray | None = None):
    """An OS-1-64 SensorInfo (design values) whose IMU extrinsic is the simulated rig's."""
    from ouster.sdk import core

    info = core.SensorInfo.from_default(getattr(core.LidarMode, f"_{mode}"))
    T_sensor_imu = inv(np.eye(4) if T_base_lidar is None else T_base_lidar)
    T_sensor_imu[:3, 3] *= 1000.0  # the metadata is in millimetres
    info.imu_to_sensor_transform = T_sensor_imu
    info.config.timestamp_mode = core.TimestampMode.TIME_FROM_INTERNAL_OSC
    info.config.udp_port_lidar, info.config.udp_port_imu = 7502, 7503  # port 0 reads as "off"
    return info


def beam_rays(info) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(directions, column, row, origins) of every pixel, row-major, from the SDK's XYZLut."""
    from ouster.sdk import core

    lut = core.XYZLut(info)
    h, w = info.format.pixels_per_column, info.format.columns_per_frame
    one = lut(np.full((h, w), 1000, np.uint32))
    two = lut(np.full((h, w), 2000, np.uint32))
    dirs = (two - one).reshape(-1, 3)
    origins = (one.reshape(-1, 3) - dirs).astype(np.float64)
    rows, cols = np.divmod(np.arange(h * w), w)
    return dirs, cols, rows, origins


class OusterRecorder(AgentRecorder):
    """An :class:`AgentRecorder` whose LiDAR and IMU are an Ouster's packets (module docstring)."""

    def __init__(self, *args, mode: str = "1024x10", **kwargs):
        super().__init__(*args, **kwargs)
        from ouster.sdk import core

        self.core = core
        self.info = sensor_info(mode, self.s.T_base_lidar)
        self.format = core.PacketFormat(self.info)
        self.rate = float(self.info.format.fps)
        self.n = int(np.floor(self.traj.duration * self.rate + 1e-9))
        self.dirs, self.cols, self.rows, self.origins = beam_rays(self.info)

    def _sensor_ns(self, t) -> np.ndarray:
        return np.round((SENSOR_CLOCK0 + np.asarray(t)) * 1e9).astype(np.int64)

    def _bag_ns(self, t: float) -> int:
        return int(round((self.t0 + t) * 1e9))

    def record(self, bag, progress=None) -> dict:
        """Write metadata, LiDAR and IMU packets to ``bag``; returns the ground truth."""
        bag.add_message(TOPICS["metadata"], "std_msgs/msg/String", self._bag_ns(0.0), self._meta())
        imu = simulate_imu(self.traj, self.s.imu, self.traj.duration, self.rng(0))
        w, per = self.info.format.columns_per_frame, 1.0 / self.rate
        toff = self.cols * per / w
        rays = (self.dirs, toff, self.rows.astype(np.uint16), self.origins)
        gt = dict(scan_stamps=[], counts=[], labels=[], instances=[], image_stamps=[])
        gt["label_images"], done_imu = [], 0
        for k in range(self.n):
            tk = k * per
            sw = simulate_sweep(
                self.world, self.s.lidar, self.lidar_poses, tk, k, self.rng(1, k), rays
            )
            for t_rec, buf in self._lidar_packets(k, tk, sw):
                while done_imu < len(imu["stamps"]) and imu["stamps"][done_imu] <= t_rec:
                    self._imu_packet(bag, imu, done_imu)
                    done_imu += 1
                bag.add_message(TOPICS["lidar"], PACKET_TYPE, self._bag_ns(t_rec), self._msg(buf))
            gt["scan_stamps"].append(self.t0 + tk)
            gt["counts"].append(len(sw["ray_index"]))
            gt["labels"].append(sw["labels"])
            gt["instances"].append(sw["instances"])
            if progress:
                progress(k + 1, self.n)
        for i in range(done_imu, len(imu["stamps"])):
            self._imu_packet(bag, imu, i)
        gt["imu"] = imu
        return gt

    def _lidar_packets(self, k: int, tk: float, sw: dict):
        """(record time s, payload) of each LiDAR packet of sweep ``k``."""
        core, info = self.core, self.info
        h, w = info.format.pixels_per_column, info.format.columns_per_frame
        frame = core.LidarFrame(info)
        rng_mm = np.zeros(h * w, np.uint32)
        rng_mm[sw["ray_index"]] = np.round(sw["ranges"] * 1000.0).astype(np.uint32)
        refl = np.zeros(h * w, np.uint8)
        refl[sw["ray_index"]] = np.clip(np.round(sw["intensity"]), 0, 255).astype(np.uint8)
        frame.field("RANGE")[:] = rng_mm.reshape(h, w)
        frame.field("REFLECTIVITY")[:] = refl.reshape(h, w)
        col_t = tk + np.arange(w) / w / self.rate
        frame.timestamp[:] = self._sensor_ns(col_t)
        frame.measurement_id[:] = np.arange(w)
        frame.status[:] = 1
        frame.frame_id = k % 65536
        per_packet = info.format.columns_per_packet
        frame.packet_timestamp[:] = self._sensor_ns(col_t[per_packet - 1 :: per_packet])
        packets = core.frame_to_packets(frame, self.format, info.init_id, info.sn)
        for i, p in enumerate(packets):
            yield col_t[(i + 1) * per_packet - 1] + LATENCY, np.asarray(p.buf).tobytes()

    def _imu_packet(self, bag, imu: dict, i: int) -> None:
        t = float(imu["stamps"][i])
        ns = int(self._sensor_ns(t))
        a = imu["accel"][i] / G
        g = np.degrees(imu["gyro"][i])
        buf = struct.pack("<QQQ6f", ns, ns, ns, *a, *g)
        bag.add_message(TOPICS["imu"], PACKET_TYPE, self._bag_ns(t + LATENCY), self._msg(buf))

    def _msg(self, buf: bytes):
        from mapweave.io.ros_msgs import typestore

        return typestore().types[PACKET_TYPE](buf=np.frombuffer(buf, np.uint8).copy())

    def _meta(self):
        from mapweave.io.ros_msgs import typestore

        return typestore().types["std_msgs/msg/String"](data=self.info.to_json_string())


def write_ouster_bag(
    out: str | Path,
    *,
    scenario: str = "urban-canyon",
    seed: int = 0,
    duration: float = 5.0,
    agents: int = 1,
    index: int = 0,
    mode: str = "1024x10",
    imu: ImuModel | None = None,
) -> dict:
    """Simulate agent ``index`` of a mission and write ``out/bag`` (the Ouster packet bag)
    and its ground truth beside it (``out/gt_lidar.tum``, ...); returns the files' names.

    The IMU runs at 100 Hz like an Ouster's unless ``imu`` says otherwise.
    """
    from mapweave.io.ros2_writer import Ros2BagWriter

    spec = MissionSpec(scenario=scenario, agents=agents, seed=seed, duration=duration)
    spec.validate()
    scene = build_scene(spec.scenario, spec.seed)
    plan = agent_plans(scene, spec.agents)[index]
    traj = SplineTrajectory.from_route(plan.waypoints, plan.speed, spec.duration, tilt=plan.tilt)
    sensors = sensors_for(scene, spec)
    sensors.lidar = lidar_model("os1-64")  # its measurement model: noise, dropout, intensity
    sensors.imu = imu or ImuModel(rate=100.0)
    rec = OusterRecorder(scene.world, traj, sensors, seed=seed, index=index, t0=T0, mode=mode)
    out = Path(out)
    with Ros2BagWriter(out / "bag", storage="mcap") as bag:
        gt = rec.record(bag)
    return rec.write_ground_truth(out, gt)
