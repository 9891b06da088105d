"""RANSAC and pairwise consistency: moved to :mod:`mapweave.globalreg.robust` (issue 23), so
the odometry's recovery and the fusion stage share one implementation; the names stay
importable here."""

from mapweave.globalreg.robust import batch_kabsch, consistent_subset, ransac_rigid, refit

__all__ = ["batch_kabsch", "consistent_subset", "ransac_rigid", "refit"]
