"""The simulator: synthetic worlds, LiDAR/IMU/camera models, multi-agent missions, ground truth.

Modules: :mod:`.world` (primitives, materials), :mod:`.raycast` (numba grid ray caster, exact
point-to-surface distances), :mod:`.shading` (albedo, reflectivity, dropout at a hit),
:mod:`.textures` (text signs), :mod:`.scene` (what a scenario builds, shared builders),
:mod:`.scenarios` (the registry) + :mod:`.canyon` + :mod:`.garage` (the scenes),
:mod:`.trajectory` (quintic-spline trajectories with analytic derivatives), :mod:`.lidar`,
:mod:`.imu`, :mod:`.camera`, :mod:`.agent` (one agent's recording) and :mod:`.mission` (all
agents, the output folder).

Frames and conventions (a pose ``T_a_b`` maps points from frame b into frame a):

- ``world``: the scenario frame, metres, z up; gravity is -9.81 m/s^2 along z. Ground truth
  (trajectories, markers, signs, primitives) is given in it.
- ``origin`` (per agent): ``T_world_origin = T_world_lidar`` at the agent's first sweep stamp,
  when the agent rests level on the ground; the agents do not know each other's origins.
- ``base_link`` = ``imu``: the body, x forward, y left, z up. The IMU reports angular rate and
  specific force (``R_world_base^T (a + 9.81 e_z)``, +9.81 on z at rest) in this frame.
- ``lidar``: ``T_base_lidar`` (translation (0.05, 0, 0.08) m, no rotation); x forward, z up.
  Points are in this frame *at each point's firing time* (``stamp + time_offset``).
- ``camera``: optical frame (z forward, x right, y down); ``T_cam_lidar`` on the CameraModel
  and as ``lidar -> camera`` in tf_static (which stores ``T_parent_child``).

Times: every mission starts at ROS time 1.7e9 s; scan stamps are sweep starts (10 Hz), camera
stamps are sweep stamps + 23 ms, IMU samples at 200 Hz from the start.
"""
