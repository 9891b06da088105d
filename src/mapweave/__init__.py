"""mapweave: collaborative semantic 3D mapping.

Importing the package is cheap: no heavy module is imported here, so ``mapweave --help``
answers at once. Stages live in subpackages (io, sim, odometry, mapping, fusion, ...).
"""

__version__ = "0.1.0"

#: Version stamped into every file mapweave writes (manifests, maps, messages).
FORMAT_VERSION = 1
