"""Which decoded frames ingest keeps: the rule that samples a video at a target rate.

The rule, on presentation times ``t`` (seconds from the recording start):

* sample times are ``s_j = j / fps`` for ``j = 0, 1, ...`` while ``s_j < duration``;
* for each ``s_j`` the first frame (in presentation order) with
  ``t >= s_j - TOLERANCE`` is kept, so frame ``i / F`` is kept for ``s_j = i / F``
  despite rounding;
* a frame is kept at most once: a frame that covers several sample times (a gap
  in variable frame rate video, or ``fps`` above the source rate) is kept once
  and the other sample times are dropped, never filled by repeating the frame.

Equivalently, with the frames' times sorted, frame ``i`` is kept iff some sample
time lies in ``(t[i-1] + TOLERANCE, t[i] + TOLERANCE]`` (``t[-1] = -inf``).
That form needs only a frame's predecessor, which :class:`SkipPlanner` uses to
decide, before decoding, which frames cannot be kept.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable

__all__ = ["TOLERANCE", "FrameSelector", "SkipPlanner", "may_be_kept", "select_indices"]

TOLERANCE = 1e-6  # seconds; far below any frame interval, far above float rounding


def _first_sample_after(x: float, fps: float) -> int:
    """Smallest j >= 0 with j / fps > x (x already includes the tolerance)."""
    if x < 0:
        return 0
    j = math.floor(x * fps) + 1
    # x * fps and j / fps round differently; settle on the test the rule states.
    while j > 0 and (j - 1) / fps > x:
        j -= 1
    while j / fps <= x:
        j += 1
    return j


def may_be_kept(prev: float | None, time: float, fps: float, duration: float) -> bool:
    """Whether a frame at ``time`` whose predecessor is at ``prev`` is kept by the rule.

    ``prev`` is the latest frame time before ``time`` (None: no frame before).
    A ``prev`` that is too early only makes the answer True more often.
    """
    j = 0 if prev is None else _first_sample_after(prev + TOLERANCE, fps)
    s = j / fps
    return s <= time + TOLERANCE and s < duration


class FrameSelector:
    """The rule applied to a stream of frame times in presentation order."""

    def __init__(self, fps: float, duration: float):
        if not (fps > 0 and math.isfinite(fps)):
            raise ValueError(f"fps must be a positive number of frames per second, got {fps}")
        self.fps = float(fps)
        self.duration = float(duration)
        self._next = 0  # j of the first sample time not yet covered by a kept frame

    def offer(self, time: float) -> bool:
        """True if the frame at ``time`` is kept; the sample times it covers are used up."""
        s = self._next / self.fps
        if s >= self.duration or time < s - TOLERANCE:
            return False
        self._next = _first_sample_after(time + TOLERANCE, self.fps)
        return True


def select_indices(times: Iterable[float], fps: float, duration: float) -> list[int]:
    """Indices of the kept frames among ``times`` (in presentation order)."""
    selector = FrameSelector(fps, duration)
    return [i for i, t in enumerate(times) if selector.offer(t)]


class SkipPlanner:
    """Decides in decode order which frames may be needed, before they are decoded.

    ``see`` every packet time as it is read; ``needed(t)`` some packets later
    (a lookahead that covers B-frame reordering). A frame is needed unless the
    rule certainly drops it given the latest time seen before it. Times that
    arrive late or fall out of the bounded history only make more frames
    needed, so skipping the others never changes which frames are kept.
    """

    def __init__(self, fps: float, duration: float, history: int = 64):
        self.fps = float(fps)
        self.duration = float(duration)
        self._history = history
        self._recent: list[float] = []  # sorted, at most ``history`` times
        self._floor: float | None = None  # the largest time dropped from ``_recent``

    def see(self, time: float) -> None:
        bisect.insort(self._recent, time)
        if len(self._recent) > self._history:
            self._floor = self._recent.pop(0)

    def needed(self, time: float) -> bool:
        if self._floor is not None and time <= self._floor:
            return True  # its predecessor may have been forgotten
        i = bisect.bisect_left(self._recent, time)
        prev = self._recent[i - 1] if i else self._floor
        return may_be_kept(prev, time, self.fps, self.duration)
