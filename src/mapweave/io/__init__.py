"""Readers and writers of sensor data, chosen from the input path by an explicit registry.

``open_input(path)`` returns the reader for a path. Detection functions are cheap (they look at
names and headers only) and the reader modules are imported only when chosen, so importing
``mapweave.io`` stays fast.
"""

from mapweave.io.registry import READERS, detect, open_input

__all__ = ["READERS", "detect", "open_input"]
