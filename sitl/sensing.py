"""The pose feed of a sensing profile: motion-capture frames at their rate, delivered late.

A sensing profile (sitl/config.py, sim.toml ``[sensing]``) sets the noise level and
the pose feed. The feed works on the sample grid (the 500 Hz sensor samples, index
j): frame n is taken at the first sample at or after n / pose_rate (every sample when
the rates are equal; 120 Hz on a 500 Hz grid is 6 frames every 25 samples, 4 or 5
apart), from that sample's noisy odometry, and delivered L = latency x sample rate
samples later, as a real feed delivers a frame after its exposure, processing and
transport. The simulator sends each delivered frame as an ODOMETRY stamped with the
time it was *taken*; the flight stack steps on the IMU every sample and uses the
newest pose delivered (docs/decisions.md, "Sensing profiles"). The in-process closed
loop (bench.closed_loop) composes the same feed the same way.

The first sample's frame (t = 0 in a run) is delivered at once as well: a run
starts from a state the feed has been measuring, and without it the flight stack
would have no pose for the first L samples. Every later frame is exactly L samples
late.
"""

from __future__ import annotations

from collections import deque
from fractions import Fraction


def _ratio(x: float) -> Fraction:
    return Fraction(x).limit_denominator(1_000_000)


class PoseFeed:
    """Which samples a frame is taken at and when each is delivered.

    :meth:`push` is called once per sample sensed, in order, with that sample's frame
    (any object); it returns the frame delivered at that sample, or None when none is.
    Samples nobody sensed (a simulation advanced without sampling) take no frame.
    """

    def __init__(self, sample_rate_hz: float, pose_rate_hz: float, latency_samples: int):
        if not 0.0 < pose_rate_hz <= sample_rate_hz:
            raise ValueError(f"pose rate {pose_rate_hz} Hz must be in (0, {sample_rate_hz}] Hz")
        if latency_samples < 0:
            raise ValueError(f"latency must be zero or more samples, got {latency_samples}")
        self.latency = int(latency_samples)
        r = _ratio(pose_rate_hz) / _ratio(sample_rate_hz)  # frames per sample, <= 1
        self._num, self._den = r.numerator, r.denominator
        self.every_sample = r == 1 and self.latency == 0
        self._queue: deque = deque()  # (sample index taken, frame)
        self._last = -1  # the last sample index pushed

    def takes(self, j: int) -> bool:
        """Is a frame taken at sample j (the first sample at or after a frame tick)?"""
        return j == 0 or (j * self._num) // self._den > ((j - 1) * self._num) // self._den

    def push(self, j: int, frame):
        """Sample j's frame in; the frame delivered at sample j out (or None)."""
        if j <= self._last:
            raise ValueError(f"sample {j} pushed after sample {self._last} (each sample "
                             "once, in order)")
        first = self._last < 0
        self._last = j
        if self.every_sample or first:
            return frame  # the first is the starting frame, at once (module docstring)
        if self.takes(j):
            self._queue.append((j, frame))
        q = self._queue
        if q and q[0][0] + self.latency <= j:
            return q.popleft()[1]  # at most one is due: one frame a sample at most
        return None
