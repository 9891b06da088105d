"""Multi-agent pose graph (gtsam): odometry, loop and inter-agent edges with robust kernels."""
