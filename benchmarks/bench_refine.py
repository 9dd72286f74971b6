"""What refinement of the stretched top layer costs: W1 (256 x 256 faces, 32
layers, one ball tunnelling over 240 frames) baked by the code before it and by
this one with it off, side by side in interleaved rounds, and by this one with
refine 2 and 4 on (bench_settle.py's method).

    python benchmarks/bench_refine.py [--rounds N] [--before COMMIT] [--off-only]

Each bake is its own process and is timed around ``bake()`` alone (start-up
and reading the input left out), so the figures are per-frame bake costs.
``--before`` names the commit of the code before refinement (default: the
parent of the commit that added ``core/refine.py``); it is checked out into a
temporary worktree. Prints medians in ms/frame, the ratio off / before and the
bytes of each, and writes ``benchmarks/results/refine.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

#: Bakes IN into OUT with the given parameters (JSON) and prints the seconds ``bake()`` took.
TIMED = """
import json, sys, time, warnings
warnings.simplefilter("ignore")
from usd_layered_ground.baker import BakeRequest, bake
from usd_layered_ground.params import ParamSources
inp, out, params = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
req = BakeRequest(inp, out, ParamSources(above=[("bench", params)]), overwrite=True)
t0 = time.perf_counter()
report = bake(req)
print(time.perf_counter() - t0, len(report.frames), __import__("os").path.getsize(out))
"""

BASE = {"preset": "mud", "cell": 0.01, "spacing": 0.01, "layers": 32}
CASES = {
    "before": ("before", {}),
    "off": ("now", {}),
    "refine 2": ("now", {"refine": 2}),
    "refine 4": ("now", {"refine": 4}),
}
ON = ("refine 2", "refine 4")


def _timed(code: Path, inp: Path, out: Path, params: dict) -> tuple[float, int]:
    env = dict(os.environ, PYTHONPATH=str(code))
    res = subprocess.run([sys.executable, "-c", TIMED, str(inp), str(out), json.dumps(params)],
                         capture_output=True, text=True, env=env, cwd=str(code))
    if res.returncode:
        raise SystemExit(f"bake failed: {res.stderr.strip()[-400:]}")
    seconds, frames, size = res.stdout.split()
    return 1000 * float(seconds) / int(frames), int(size)


def _before_commit() -> str:
    added = subprocess.run(["git", "log", "--diff-filter=A", "--format=%H", "--", "usd_layered_ground/core/refine.py"],
                           capture_output=True, text=True, cwd=ROOT, check=True).stdout.split()
    return f"{added[-1]}~1"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--before", default=None)
    ap.add_argument("--off-only", action="store_true", help="only the code before and this one with it off")
    args = ap.parse_args()
    cases = {k: v for k, v in CASES.items() if not (args.off_only and k in ON)}
    import workloads

    before = args.before or _before_commit()
    ms: dict[str, list[float]] = {k: [] for k in cases}
    size: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        old = d / "before"
        subprocess.run(["git", "worktree", "add", "-q", "--detach", str(old), before], cwd=ROOT, check=True)
        try:
            inp = d / "W1.usdc"
            workloads.make_w1(inp, size=256, frames=240)
            for _ in range(args.rounds):
                for name, (which, extra) in cases.items():
                    code = old if which == "before" else ROOT
                    t, size[name] = _timed(code, inp, d / "out.usdc", {**BASE, **extra})
                    ms[name].append(t)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT, check=False)
    med = {k: statistics.median(v) for k, v in ms.items()}
    out = {"rounds": args.rounds, "before": before, "ms_per_frame": ms, "median_ms_per_frame": med,
           "off_over_before": med["off"] / med["before"], "bytes": size,
           "added_ms_per_frame": {k: med[k] - med["off"] for k in ON if k in med}}
    for k, v in med.items():
        print(f"  {k:22} {v:7.2f} ms/frame  {size[k] / 1e6:8.2f} MB")
    print(f"  off / before: {out['off_over_before']:.3f}; added: "
          + ", ".join(f"{k} {v:+.2f} ms/frame" for k, v in out["added_ms_per_frame"].items()))
    path = HERE / "results" / ("refine_off.json" if args.off_only else "refine.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2, ensure_ascii=False))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
