"""Run ``usdlayer`` in a subprocess with a fault injected at a chosen point.

    python -m tests.driver bake IN OUT ...      (from the repository root)

The environment says where and what:

- ``DRIVER_AT``: ``frame:N`` (after the N-th frame is written) or
  ``checkpoint:N`` (after the N-th checkpoint is saved);
- ``DRIVER_DO``: ``hang`` (sleep until killed), ``sleep:S`` (sleep S seconds
  after that frame and every later one: a slow bake to signal), or ``fsize``
  (cap the size of any file written to the partial file's current size, so
  the next save fails as on a full disk; a writer process's too).

At that point a writer process (``--writer process``) has done everything
handed to it, and the driver prints ``driver: ready`` to stderr (with
`` (writer pid N)`` when there is one), so a test knows when to send its
signal. Nothing here changes what the bake computes.
"""

from __future__ import annotations

import os
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from usd_layered_ground import cli  # noqa: E402
from usd_layered_ground.output import writer as W  # noqa: E402

where, _, count = os.environ.get("DRIVER_AT", "frame:0").partition(":")
what = os.environ.get("DRIVER_DO", "hang")
N = int(count)
seen = {"frame": 0, "checkpoint": 0}


def _act(self: W.Writer, kind: str) -> None:
    seen[kind] += 1
    if kind != where or seen[kind] < N:
        return
    if seen[kind] == N:
        self.sync()  # a writer process has written and saved what it was handed
        pid = self.proc.pid if self.proc is not None else None
        if what == "fsize":
            limit = os.path.getsize(self.partial) + 4096
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
            if pid is not None:
                resource.prlimit(pid, resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
        print("driver: ready" + (f" (writer pid {pid})" if pid else ""), file=sys.stderr, flush=True)
    if what == "hang":
        while True:
            time.sleep(0.05)
    if what.startswith("sleep:"):
        time.sleep(float(what[6:]))


_write_frame, _checkpoint = W.Writer.write_frame, W.Writer.checkpoint


def write_frame(self, t, dirty):
    _write_frame(self, t, dirty)
    _act(self, "frame")


def checkpoint(self, record, **kw):
    _checkpoint(self, record, **kw)
    _act(self, "checkpoint")


W.Writer.write_frame, W.Writer.checkpoint = write_frame, checkpoint

if __name__ == "__main__":
    sys.exit(cli.main(sys.argv[1:]))
