"""The per-frame reports of a bake, spooled to disk so RAM never grows with the frame count."""

from __future__ import annotations

import io
import os
import pickle
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field


@dataclass
class FrameReport:
    """What one frame did. ``_new``: this frame's increment; ``_total``: the running total after it."""

    time: float
    carved_faces_new: int  #: faces newly carved at this frame, all layers
    sample_times: dict[str, list[float]] = field(default_factory=dict)  #: collider -> its sub-step times
    carved_volume_new: float = 0.0  #: volume carved at this frame, stage units^3
    displaced_volume_total: float = 0.0  #: volume above the rest surface after this frame, stage units^3
    cases: dict[str, str] = field(default_factory=dict)  #: collider -> motion case
    #: collider -> inside tests run at this frame (0: still, its result already in the state)
    inside_queries: dict[str, int] = field(default_factory=dict)
    refilled_volume_new: float = 0.0  #: carved volume refilled at this frame (core.settle), stage units^3
    settled_volume_new: float = 0.0  #: volume settling moved into holes at this frame, stage units^3
    #: volume fresh matter added at this frame (core.accumulate): the cells it filled, and its
    #: change of the volume above rest (negative where rims settle), stage units^3
    accumulated_volume_new: float = 0.0


class _PReader(io.RawIOBase):
    """Reads ``fd`` from offset 0 up to ``end`` with pread: its own position,
    independent of the descriptor's, so an append never disturbs it."""

    def __init__(self, fd: int, end: int):
        self._fd, self._end, self._pos = fd, end, 0

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        n = min(len(b), self._end - self._pos)
        if n <= 0:
            return 0
        data = os.pread(self._fd, n, self._pos)
        b[:len(data)] = data
        self._pos += len(data)
        return len(data)


class FrameLog(Sequence):
    """The per-frame reports of a bake, spooled to an anonymous temporary file.

    A long bake keeps nothing in RAM that grows with its frame count: each
    report is pickled to the spool as it is appended, and read back when the
    log is iterated or indexed. The totals and the last report stay at hand.
    """

    def __init__(self, reports=()) -> None:
        self._spool = None
        self._end = 0  #: bytes spooled
        self._n = 0
        self._last: FrameReport | None = None
        self.carved_faces = 0
        self.carved_volume = 0.0
        self.refilled_volume = 0.0  #: refill's, every frame (core.settle)
        self.settled_volume = 0.0  #: settling's, every frame
        self.accumulated_volume = 0.0  #: fresh matter's, every frame (core.accumulate)
        for fr in reports:
            self.append(fr)

    def append(self, fr: FrameReport) -> None:
        if self._spool is None:
            self._spool = tempfile.TemporaryFile()
        data = memoryview(pickle.dumps(fr, protocol=pickle.HIGHEST_PROTOCOL))
        while data:  # at the end, whatever a reader is doing
            n = os.pwrite(self._spool.fileno(), data, self._end)
            data, self._end = data[n:], self._end + n
        self._n += 1
        self._last = fr
        self.carved_faces += fr.carved_faces_new
        self.carved_volume += fr.carved_volume_new
        self.refilled_volume += fr.refilled_volume_new
        self.settled_volume += fr.settled_volume_new
        self.accumulated_volume += fr.accumulated_volume_new

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[FrameReport]:
        """The reports appended so far (an append during iteration is not seen)."""
        if not self._n:
            return
        n, end, fd = self._n, self._end, self._spool.fileno()
        reader = io.BufferedReader(_PReader(fd, end), buffer_size=1 << 16)
        for _ in range(n):
            yield pickle.load(reader)

    # Pickled (to another process, or by deepcopy) as the reports themselves.
    def __reduce__(self):
        return (FrameLog, (list(self),))

    def __getitem__(self, i):
        """Index or slice; O(n), read back from the spool (the last report is at hand)."""
        if isinstance(i, slice):
            return list(self)[i]
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError("frame report index out of range")
        if i == self._n - 1:
            return self._last
        for n, fr in enumerate(self):
            if n == i:
                return fr

    def __eq__(self, other) -> bool:
        return list(self) == list(other) if isinstance(other, (list, tuple, FrameLog)) else NotImplemented

    def __repr__(self) -> str:
        return f"FrameLog({self._n} frames)"
