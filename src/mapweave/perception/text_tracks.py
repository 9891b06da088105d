"""Text readings kept per landmark track, so a sign is recognised once, not at every keyframe.

A keyframe image's text detector proposes line boxes; a proposal whose LiDAR depth
(:func:`mapweave.perception.landmarks.locate_box` on the scans before the image) puts it within
``radius`` of a line already read, in the map frame, belongs to that line's *track* and takes
its reading (text, confidence) instead of being recognised again. A proposal much larger than
the view its track was read from (box height more than ``max_growth`` times) is read again, as
is one without depth: a nearer view can read what a far one misread, and without a position the
proposal cannot be told from another sign. The text detector still runs on every keyframe
image (it gives the boxes that place the landmark and count its observations).

Approximate: the positions carry the odometry's drift between the two keyframes (centimetres
on the simulated missions); two plates closer than ``radius`` (the canyon's street-name plates
on one pole are 0.5 m apart) would share a reading, which is why ``radius`` is small (0.3 m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class TextTracks:
    """The lines read so far: position (map frame), reading, box height when read."""

    radius: float = 0.3
    max_growth: float = 1.5
    positions: list = field(default_factory=list)
    readings: list = field(default_factory=list)  # (text, confidence)
    heights: list = field(default_factory=list)

    def reading(self, position: np.ndarray, height_px: float) -> tuple[str, float] | None:
        """The reading of the nearest track within ``radius`` of ``position``, unless the
        proposal is more than ``max_growth`` times the height it was read at; else None."""
        if not self.positions:
            return None
        d = np.linalg.norm(np.asarray(self.positions) - np.asarray(position), axis=1)
        k = int(np.argmin(d))
        if d[k] > self.radius or height_px > self.max_growth * self.heights[k]:
            return None
        return self.readings[k]

    def add(self, position: np.ndarray, text: str, confidence: float, height_px: float) -> None:
        """A line read at ``position``: a new track, or its track's reading renewed."""
        if self.positions:
            d = np.linalg.norm(np.asarray(self.positions) - np.asarray(position), axis=1)
            k = int(np.argmin(d))
            if d[k] <= self.radius:
                self.readings[k] = (text, float(confidence))
                self.heights[k] = max(self.heights[k], float(height_px))
                return
        self.positions.append(np.asarray(position, dtype=np.float64))
        self.readings.append((text, float(confidence)))
        self.heights.append(float(height_px))
