"""Long sequences: a lost frame found from the fit's own numbers, and speed.

A warm-started fit can lose a limb (a fast knee lift, the start from the previous
frame's pose stuck in a wrong minimum) and the frames after it start from the lost
pose and drift. ``LostFrames`` compares each frame's RMSE with its recent neighbours':
a frame that fits its depth much worse than they did is refitted from the tracker's
skeleton (pipeline.fit_sequence), and the better of the two fits is kept, so a false
alarm costs time only, never accuracy.
"""
from __future__ import annotations

from collections import deque

import numpy as np

#: A frame is lost when its RMSE is more than this many times the median RMSE of the
#: last LOST_WINDOW accepted frames ... On the calibration videos (bench_feet.py
#: --calibrate, true rig, 220 frames) the ratio's median is 0.99 (a steady fit keeps its
#: RMSE), and the frames above 2 were all frames with a limb off or a hand lost (RMSE
#: 8 -> 20-32 mm); a real turn or a hand leaving the view changes the RMSE gradually.
LOST_RMSE_RATIO = 2.0
#: ... and at least this much larger (m): the fit's RMSE on a good frame is 7-10 mm
#: (sensor noise and the rig's shape); a step under 1 cm is within its spread.
LOST_RMSE_STEP = 0.01
#: Accepted frames the recent median is taken over (a sixth of a second at 30 fps).
LOST_WINDOW = 5


class LostFrames:
    """The recent accepted RMSEs of a sequence and the lost-frame test on them."""

    def __init__(self, window: int = LOST_WINDOW):
        self.recent: deque = deque(maxlen=window)

    def reference(self) -> float | None:
        """The recent accepted frames' median RMSE (m), or None before any."""
        return float(np.median(self.recent)) if self.recent else None

    def is_lost(self, rmse: float) -> bool:
        """True when ``rmse`` (m) jumps against the recent accepted frames."""
        ref = self.reference()
        return ref is not None and rmse > LOST_RMSE_RATIO * ref and rmse - ref > LOST_RMSE_STEP

    def accept(self, rmse: float) -> None:
        """Record a frame's RMSE (m) unless it is itself lost (a lost run never becomes
        the reference its own frames are judged by)."""
        if np.isfinite(rmse) and not self.is_lost(rmse):
            self.recent.append(float(rmse))


def frames_per_second(frames: int, seconds: float) -> float:
    """Frames fitted per second of wall time (0 when nothing was timed)."""
    return frames / seconds if seconds > 0 else 0.0
