"""mapweave: collaborative semantic 3D mapping.

Importing the package is cheap: no heavy module is imported here, so ``mapweave --help``
answers at once. Stages live in subpackages (io, sim, odometry, mapping, fusion, ...).

Importing it sets ``OMP_WAIT_POLICY=PASSIVE`` unless the variable is already set: numba's
OpenMP layer (libgomp) otherwise lets idle workers spin after every parallel region, and on a
machine whose cores are busy with other work a spinning worker takes the core the main thread
needs (mapping, localization and map-quality kernels are parallel; see mapweave.mapping).
libgomp reads the variable once, when numba first runs parallel code, hence here.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"

#: Version stamped into every file mapweave writes (manifests, maps, messages).
FORMAT_VERSION = 1
