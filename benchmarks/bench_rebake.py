"""Benchmark the re-bake with edits: W1 baked in full, then re-baked from an edit at frame 200.

Run on purpose, not in the test suite::

    python benchmarks/bench_rebake.py [--rounds N] [--frame F] [--smoke] [--results DIR]

W1 (a sphere tunnels down, under and up through a 256 x 256-face, 32-layer
ground over 240 frames) is baked with ``usdlayer bake``; an edits layer over
the bake fills the hole the ball is breaking out of at frame F (200: the
ball's last 40 frames carve it again), and ``usdlayer bake ... --edits`` re-bakes.
Both are timed as whole ``usdlayer`` processes, start-up included, in N
interleaved rounds (default 5), with the start-up floor in the same rounds: a
process that imports what a bake imports (Python, numpy, SciPy's ndimage,
usd-core, the package's bake modules) and does nothing. Each round runs the
three in a rotating order; the figures are the medians. The target, beyond
the floor: re-bake - floor <= ((240 - F) / 240 + 10 %) x (full bake - floor),
on the medians, and on each round's own ratio (its median and spread are
printed too). The package is byte-compiled first, as an installed one is. Each
round checks that the edits layer, composed over the re-bake, changes nothing
at its own frame (``usdlayer edits`` finds none). It writes
``benchmarks/results/bench_rebake.json``. ``--smoke``: W1 at its smoke size (8
frames), the edit at frame 4, once.
"""

from __future__ import annotations

import argparse
import compileall
import resource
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


def timed(cmd: list[str]) -> tuple[float, float, subprocess.CompletedProcess]:
    """Run ``cmd`` in a process of its own: (wall seconds, CPU seconds (user + system, its
    children's too), the finished process)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return wall, cpu, res


def usdlayer(*argv: str) -> tuple[tuple[float, float], str]:
    """Run ``usdlayer`` in a process of its own (this checkout's package): (wall, CPU) seconds,
    stdout."""
    env_path = str(workloads.ROOT)
    cmd = [sys.executable, "-c", "import sys; sys.path.insert(0, %r); from usd_layered_ground.launch import main; "
           "sys.exit(main(sys.argv[1:]))" % env_path, *argv]  # (the command's entry point)
    wall, cpu, res = timed(cmd)
    if res.returncode != 0:
        raise RuntimeError(f"usdlayer {argv[0]} failed: {res.stderr.strip()}")
    return (wall, cpu), res.stdout


#: What a bake imports, imported by the start-up floor: the command line, the bake's command
#: and modules, USD's diagnostics (the command's), the kernels' SciPy and usd-core.
FLOOR_IMPORTS = ("usd_layered_ground.cli", "usd_layered_ground.commands.bake", "usd_layered_ground.baking.baker",
                 "usd_layered_ground.usd.diagnostics", "scipy.ndimage", "pxr.Usd")


def startup() -> tuple[float, float]:
    """(wall, CPU) seconds of a process that only starts and imports what a bake imports: the
    floor of every usdlayer command."""
    wall, cpu, res = timed([sys.executable, "-c", "import sys; sys.path.insert(0, %r); import %s"
                            % (str(workloads.ROOT), ", ".join(FLOOR_IMPORTS))])
    if res.returncode != 0:
        raise RuntimeError(f"the start-up floor failed: {res.stderr.strip()}")
    return wall, cpu


def figures(full: list[float], again: list[float], floors: list[float], target: float) -> dict:
    """The medians, and the re-bake's share of the full bake beyond the floor: of the medians,
    and each round's own."""
    f, r, s0 = statistics.median(full), statistics.median(again), statistics.median(floors)
    rounds = [(ri - si) / (fi - si) for fi, ri, si in zip(full, again, floors)]
    return {"full_bake_s": f, "rebake_s": r, "startup_s": s0, "full_bake_runs_s": full, "rebake_runs_s": again,
            "startup_runs_s": floors, "rebake_over_full": r / f, "beyond_startup": (r - s0) / (f - s0),
            "beyond_startup_rounds": rounds, "budget_beyond_startup_s": target * (f - s0),
            "met": (r - s0) / (f - s0) <= target}


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--frame", type=int, default=None, help="the edited frame (default 200; with --smoke 4)")
    a = workloads.parse(ap, argv)
    a.rounds = workloads.rounds(a)
    a.frame = a.frame or (4 if a.smoke else 200)
    from samples import authoring as A

    frames = workloads.workload_kw("W1", a.smoke)["frames"]
    if not 1 < a.frame <= frames:
        ap.error(f"--frame {a.frame} is not within 2:{frames}")
    if not a.smoke:  # as an installed package is: its modules read from bytecode, on every side alike
        compileall.compile_dir(str(workloads.ROOT / "usd_layered_ground"), quiet=1)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        shot = d / "W1.usdc"
        workloads.build("W1", shot, a.smoke)
        half = 256 * workloads.CELL / 2
        x, y, h = workloads._lerp(workloads.tunnel_path(half, frames), a.frame)
        out = d / "out.usdc"
        edits = d / "edits.usda"
        target = d / "rebaked.usdc"
        over = d / "edits_over_rebaked.usda"  # the same edits, over the bake they re-bake
        full, again, fills, floors = [], [], [], []  # (wall, CPU) seconds of each run

        def bake_full() -> None:
            out.unlink(missing_ok=True)
            full.append(usdlayer("bake", str(shot), str(out), *FLAGS)[0])

        def rebake() -> None:
            if not out.exists():
                bake_full_untimed()
            edits.unlink(missing_ok=True)
            fills.append(A.fill_edits(str(out), str(edits), a.frame, (float(x), float(y)), 0.12))
            shutil.copy(out, target)
            over.write_text(edits.read_text().replace("@out.usdc@", "@rebaked.usdc@"))
            again.append(usdlayer("bake", str(shot), str(target), *FLAGS, "--edits", str(over))[0])
            listed = usdlayer("edits", str(target), str(over))[1]
            if "0 edits at 0 frames" not in listed:
                raise RuntimeError(f"the re-bake does not hold the edits: {listed.strip()}")
            target.unlink()

        def bake_full_untimed() -> None:
            usdlayer("bake", str(shot), str(out), *FLAGS)

        sides = [lambda: floors.append(startup()), bake_full, rebake]
        for i in range(a.rounds):  # a rotating order: no side always first after another's load
            for k in range(3):
                sides[(i + k) % 3]()
    share = (frames - a.frame) / frames
    target = share + 0.10
    wall = figures(*([x[0] for x in xs] for xs in (full, again, floors)), target)
    cpu = figures(*([x[1] for x in xs] for xs in (full, again, floors)), target)
    result = {"frames": frames, "edit_frame": a.frame, "rounds": a.rounds, "edited_samples": fills[0],
              "target_beyond_startup": target, "floor_imports": list(FLOOR_IMPORTS), "wall": wall, "cpu": cpu}
    runs = lambda xs: ", ".join(f"{x:.2f}" for x in xs)  # noqa: E731
    print(f"W1, {frames} frames; edit at frame {a.frame} ({fills[0]} samples); {a.rounds} interleaved rounds "
          f"(floor, full, re-bake in a rotating order), medians, whole usdlayer processes")
    print(f"  target: re-bake - floor <= ({frames - a.frame}/{frames} + 0.10 = {target:.3f}) x (full - floor)")
    for name, fig in (("wall", wall), ("CPU", cpu)):
        f, r, s0 = fig["full_bake_s"], fig["rebake_s"], fig["startup_s"]
        rounds = fig["beyond_startup_rounds"]
        print(f"  {name}:")
        print(f"    full bake          {f:.2f} s   ({runs(fig['full_bake_runs_s'])})")
        print(f"    re-bake --edits    {r:.2f} s   ({runs(fig['rebake_runs_s'])})")
        print(f"    start-up floor     {s0:.2f} s   (the imports alone; {runs(fig['startup_runs_s'])})")
        print(f"    beyond the floor   re-bake {r - s0:.3f} s / full {f - s0:.3f} s = {fig['beyond_startup']:.3f} "
              f"(budget {fig['budget_beyond_startup_s']:.3f} s: {'met' if fig['met'] else 'NOT met'}); "
              f"each round's own {statistics.median(rounds):.3f} ({min(rounds):.3f} to {max(rounds):.3f})")
        print(f"    with start-up      re-bake / full {r / f:.3f}")
    workloads.write_result("bench_rebake.json", result, workloads.results_dir(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
