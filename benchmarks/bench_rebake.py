"""Benchmark the re-bake with edits: W1 baked in full, then re-baked from an edit at frame 200.

Run on purpose, not in the test suite::

    python benchmarks/bench_rebake.py [--rounds N] [--frame F] [--smoke] [--results DIR]

W1 (a sphere tunnels down, under and up through a 256 x 256-face, 32-layer
ground over 240 frames) is baked with ``usdlayer bake``; an edits layer over
the bake fills the hole the ball is breaking out of at frame F (200: the
ball's last 40 frames carve it again), and ``usdlayer bake ... --edits`` re-bakes.
Both are timed as whole ``usdlayer`` processes, start-up included, in N
interleaved rounds (default 3); the figures are the medians. The target: the
re-bake costs at most (240 - F) / 240 of the full bake plus 10 % of it. Each
round checks that the edits layer, composed over the re-bake, changes nothing
at its own frame (``usdlayer edits`` finds none). It writes
``benchmarks/results/bench_rebake.json``. ``--smoke``: W1 at its smoke size (8
frames), the edit at frame 4, once.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import workloads  # noqa: E402

FLAGS = ["--preset", "mud", "--cell-size", str(workloads.CELL), "--layer-spacing", str(workloads.CELL),
         "--layer-count", "32", "-qq"]


def usdlayer(*argv: str) -> tuple[float, str]:
    """Run ``usdlayer`` in a process of its own (this checkout's package): wall seconds, stdout."""
    env_path = str(workloads.ROOT)
    cmd = [sys.executable, "-c", "import sys; sys.path.insert(0, %r); from usd_layered_ground.cli import main; "
           "sys.exit(main(sys.argv[1:]))" % env_path, *argv]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f"usdlayer {argv[0]} failed: {res.stderr.strip()}")
    return wall, res.stdout


def startup() -> float:
    """Wall seconds of a process that only starts and imports what a bake imports: the floor
    of every usdlayer command."""
    cmd = [sys.executable, "-c", "import sys; sys.path.insert(0, %r); import usd_layered_ground.cli, "
           "usd_layered_ground.baking.baker, pxr.Usd" % str(workloads.ROOT)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frame", type=int, default=None, help="the edited frame (default 200; with --smoke 4)")
    a = workloads.parse(ap, argv)
    a.rounds = workloads.rounds(a)
    a.frame = a.frame or (4 if a.smoke else 200)
    from samples import authoring as A

    frames = workloads.workload_kw("W1", a.smoke)["frames"]
    if not 1 < a.frame <= frames:
        ap.error(f"--frame {a.frame} is not within 2:{frames}")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        shot = d / "W1.usdc"
        workloads.build("W1", shot, a.smoke)
        half = 256 * workloads.CELL / 2
        x, y, h = workloads._lerp(workloads.tunnel_path(half, frames), a.frame)
        full, again, fills, floors = [], [], [], []
        for _ in range(a.rounds):
            floors.append(startup())
            out = d / "out.usdc"
            out.unlink(missing_ok=True)
            full.append(usdlayer("bake", str(shot), str(out), *FLAGS)[0])
            edits = d / "edits.usda"
            edits.unlink(missing_ok=True)
            fills.append(A.fill_edits(str(out), str(edits), a.frame, (float(x), float(y)), 0.12))
            target = d / "rebaked.usdc"
            shutil.copy(out, target)
            over = d / "edits_over_rebaked.usda"  # the same edits, over the bake they re-bake
            over.write_text(edits.read_text().replace("@out.usdc@", "@rebaked.usdc@"))
            again.append(usdlayer("bake", str(shot), str(target), *FLAGS, "--edits", str(over))[0])
            listed = usdlayer("edits", str(target), str(over))[1]
            if "0 edits at 0 frames" not in listed:
                raise RuntimeError(f"the re-bake does not hold the edits: {listed.strip()}")
            target.unlink()
    f, r, s0 = statistics.median(full), statistics.median(again), statistics.median(floors)
    share = (frames - a.frame) / frames
    budget = (share + 0.10) * f
    result = {"frames": frames, "edit_frame": a.frame, "rounds": a.rounds, "edited_samples": fills[0],
              "full_bake_walls_s": full, "rebake_walls_s": again, "full_bake_s": f, "rebake_s": r,
              "rebake_over_full": r / f, "target_over_full": share + 0.10, "budget_s": budget,
              "within_target": r <= budget, "startup_walls_s": floors, "startup_s": s0,
              "rebake_over_full_after_startup": (r - s0) / (f - s0)}
    print(f"W1, {frames} frames; edit at frame {a.frame} ({fills[0]} samples); {a.rounds} interleaved rounds, "
          f"medians, usdlayer processes with start-up")
    print(f"  full bake          {f:.2f} s   ({', '.join(f'{x:.2f}' for x in full)})")
    print(f"  re-bake --edits    {r:.2f} s   ({', '.join(f'{x:.2f}' for x in again)})")
    print(f"  re-bake / full     {r / f:.3f}  (target <= {share:.3f} + 0.10 = {share + 0.10:.3f}: "
          f"{'met' if r <= budget else 'NOT met'})")
    print(f"  start-up floor     {s0:.2f} s   (python and the imports alone; "
          f"{', '.join(f'{x:.2f}' for x in floors)})")
    print(f"  beyond start-up    re-bake {r - s0:.2f} s / full {f - s0:.2f} s = {(r - s0) / (f - s0):.3f}")
    workloads.write_result("bench_rebake.json", result, workloads.results_dir(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
