"""What ``usdlayer`` writes to stderr during a command: messages and progress.

Every message starts on its own line. In a terminal the progress is a bar
(tqdm), and a message printed while it is live is written above it. In a log
(stderr not a terminal) there is no bar and no carriage return: one line
every ``every`` seconds, in a format a farm's log parser can read::

    usdlayer: progress: frame 120/240 (50%), 35.2 frames/s, ETA 3.4 s

A frame that takes longer than ``every`` seconds (a large ground's first frame,
a crowd) is not silence: a line says which frame is running and for how long
(in a terminal, the bar's clock keeps counting)::

    usdlayer: progress: frame 1/24 running for 20 s, 0/24 done
"""

from __future__ import annotations

import sys
import threading
import time

#: Seconds between two progress lines in a log.
LOG_EVERY = 10.0


class Console:
    """stderr for one command: :meth:`say` for messages, and a progress display."""

    def __init__(self, *, quiet: bool = False, every: float = LOG_EVERY, stream=None):
        self.quiet = quiet
        self.every = every
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.bar = None
        self.desc = "baking"  #: what the bar says is going on
        self._total = 0
        self._start = self._last = 0.0
        self._done, self._frame_start = 0, 0.0
        self._lock = threading.Lock()  #: the ticker and the bake write one line at a time
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None

    def say(self, line: str) -> None:
        """A message on its own line, above a live bar."""
        with self._lock:
            if self.bar is not None:
                self.bar.write(line, file=self.stream)
            else:
                print(line, file=self.stream, flush=True)

    def start(self, total: int) -> None:
        """Show the progress at once: a large ground spends seconds defining its
        rest tiles before the first frame is done."""
        if self.quiet or self._total:
            return
        self._total = total
        self._start = self._last = self._frame_start = time.monotonic()
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="frame", file=self.stream, desc=self.desc,
                            dynamic_ncols=True, leave=True)
        if self.every > 0:
            self._ticker = threading.Thread(target=self._tick, name="usdlayer-progress", daemon=True)
            self._ticker.start()

    def _tick(self) -> None:
        """While a frame runs longer than ``every`` seconds: the bar's clock, or a line."""
        while not self._stop.wait(self.every):
            with self._lock:
                now = time.monotonic()
                if self.bar is not None:
                    self.bar.refresh()
                elif now - self._last >= self.every and now - self._frame_start >= self.every \
                        and self._done < self._total:
                    self._last = now
                    print(f"usdlayer: progress: frame {self._done + 1}/{self._total} running for "
                          f"{now - self._frame_start:.0f} s, {self._done}/{self._total} done",
                          file=self.stream, flush=True)

    def __call__(self, done: int, total: int, t: float) -> None:
        """The bake's progress callback."""
        if self.quiet:
            return
        self.start(total)
        with self._lock:
            now = time.monotonic()
            self._done, self._frame_start = done, now
            if self.bar is not None:
                self.bar.set_postfix_str(f"t={t:g}", refresh=False)
                self.bar.update(done - self.bar.n)
                return
            if now - self._last >= self.every or done == total:
                self._last = now
                print(progress_line(done, total, now - self._start), file=self.stream, flush=True)

    def close(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
            self._ticker = None
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def progress_line(done: int, total: int, seconds: float) -> str:
    """``usdlayer: progress: frame 120/240 (50%), 35.2 frames/s, ETA 3.4 s``."""
    rate = done / seconds if seconds > 0 else 0.0
    eta = (total - done) / rate if rate > 0 else float("nan")
    return (f"usdlayer: progress: frame {done}/{total} ({100 * done / max(total, 1):.0f}%), "
            f"{rate:.1f} frames/s, ETA {eta:.1f} s")
