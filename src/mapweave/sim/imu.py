"""IMU model: exact angular rate and specific force of the trajectory, plus MEMS errors.

The IMU frame is ``base_link`` itself (x forward, y left, z up), so the measurements are

    gyro  = omega_b(t)                        + b_g(t) + n_g
    accel = R_wb(t)^T (a_w(t) + g e_z)         + b_a(t) + n_a      (g = 9.81; at rest +9.81 on z)

with white noise ``n`` of the given continuous-time density (discrete sigma = density *
sqrt(rate)) and biases that start from N(0, initial sigma) and random-walk with the given
density (step sigma = density * sqrt(dt)). Defaults are those of a consumer MEMS IMU (a
BMI088 / ICM-4xxxx class part, like the one inside a Mid-360), in Kalibr's units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.sim.trajectory import SplineTrajectory


@dataclass(frozen=True)
class ImuModel:
    rate: float = 200.0
    gyro_noise: float = 2.0e-4  # rad/s/sqrt(Hz)
    accel_noise: float = 2.0e-3  # m/s^2/sqrt(Hz)
    gyro_bias_walk: float = 2.0e-5  # rad/s^2/sqrt(Hz)
    accel_bias_walk: float = 3.0e-4  # m/s^3/sqrt(Hz)
    gyro_bias_init: float = 2.0e-3  # rad/s (1 sigma)
    accel_bias_init: float = 2.0e-2  # m/s^2 (1 sigma)

    def noise_free(self) -> ImuModel:
        return ImuModel(
            rate=self.rate,
            gyro_noise=0,
            accel_noise=0,
            gyro_bias_walk=0,
            accel_bias_walk=0,
            gyro_bias_init=0,
            accel_bias_init=0,
        )


def simulate_imu(
    traj: SplineTrajectory, model: ImuModel, duration: float, rng: np.random.Generator
) -> dict:
    """All samples over [0, duration]: stamps (s from start), gyro, accel, and the true biases."""
    dt = 1.0 / model.rate
    t = np.arange(int(np.floor(duration * model.rate + 1e-9)) + 1) * dt
    n = len(t)
    bg = model.gyro_bias_init * rng.standard_normal(3) + np.cumsum(
        model.gyro_bias_walk * np.sqrt(dt) * rng.standard_normal((n, 3)), axis=0
    )
    ba = model.accel_bias_init * rng.standard_normal(3) + np.cumsum(
        model.accel_bias_walk * np.sqrt(dt) * rng.standard_normal((n, 3)), axis=0
    )
    sd = np.sqrt(model.rate)
    gyro = traj.angular_velocity(t) + bg + model.gyro_noise * sd * rng.standard_normal((n, 3))
    accel = traj.specific_force(t) + ba + model.accel_noise * sd * rng.standard_normal((n, 3))
    return dict(stamps=t, gyro=gyro, accel=accel, gyro_bias=bg, accel_bias=ba)
