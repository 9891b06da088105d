"""FPFH descriptors: moved to :mod:`mapweave.globalreg.fpfh` (issue 23), so the odometry's
recovery and the fusion stage share one implementation; the names stay importable here."""

from mapweave.globalreg.fpfh import BINS, compute_fpfh, estimate_normals

__all__ = ["BINS", "compute_fpfh", "estimate_normals"]
