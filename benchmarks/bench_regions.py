"""Region bakes against the serial bake on W5 (1024 x 1024 faces, 32 layers,
8 colliders), measured side by side in interleaved rounds.

    python benchmarks/bench_regions.py [--rounds N] [--frames F]

Each round bakes W5 serially, as 2 regions in two processes at once followed by
``usdlayer merge``, and with ``--workers 2`` (a local Dask cluster; its merge
included), each as its own process, and checks that every merged bake is
identical to the serial one. Prints the medians and the speed-ups, and writes
``benchmarks/results/regions.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

CLI = [sys.executable, "-m", "usd_layered_ground"]
FLAGS = ["--preset", "mud", "--cell", "0.01", "--spacing", "0.01", "--layers", "32", "-qq", "--overwrite"]


def _run(*args: str) -> None:
    res = subprocess.run([*CLI, *args], capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(f"{' '.join(args[:3])} failed: {res.stderr.strip()[-400:]}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=240)
    args = ap.parse_args()
    import workloads

    from usd_layered_ground.diff import diff_files

    times: dict[str, list[float]] = {"serial": [], "2 regions + merge": [], "merge": [], "--workers 2": []}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        inp = d / "W5.usdc"
        workloads.make_w1(inp, size=1024, frames=args.frames, colliders=8)
        for _ in range(args.rounds):
            t0 = time.perf_counter()
            _run("bake", str(inp), str(d / "serial.usdc"), *FLAGS)
            times["serial"].append(time.perf_counter() - t0)

            t0 = time.perf_counter()
            procs = [subprocess.Popen([*CLI, "bake", str(inp), str(d / "split.usdc"), "--region", f"{k}/2",
                                       *FLAGS], stderr=subprocess.PIPE) for k in (1, 2)]
            for p in procs:
                if p.wait():
                    raise SystemExit(f"a region failed: {p.stderr.read().decode()[-400:]}")
            t1 = time.perf_counter()
            _run("merge", str(d / "split.usdc"), "--overwrite", "-q")
            t2 = time.perf_counter()
            times["2 regions + merge"].append(t2 - t0)
            times["merge"].append(t2 - t1)

            t0 = time.perf_counter()
            _run("bake", str(inp), str(d / "dask.usdc"), "--workers", "2", "--regions", "2", *FLAGS)
            times["--workers 2"].append(time.perf_counter() - t0)
            for other in ("split.usdc", "dask.usdc"):
                diff = diff_files(str(d / "serial.usdc"), str(d / other), rtol=0, atol=0)
                if diff.count:
                    raise SystemExit(f"{other} differs from the serial bake: {diff.lines[0]}")
    med = {k: statistics.median(v) for k, v in times.items()}
    out = {"rounds": args.rounds, "frames": args.frames, "seconds": times, "median_s": med,
           "speedup_2_regions": med["serial"] / med["2 regions + merge"],
           "speedup_workers_2": med["serial"] / med["--workers 2"],
           "merge_over_serial": med["merge"] / med["serial"], "identical": True}
    for k, v in med.items():
        print(f"  {k:20} {v:7.2f} s")
    print(f"  speed-up, 2 regions + merge: {out['speedup_2_regions']:.2f}x; --workers 2: "
          f"{out['speedup_workers_2']:.2f}x; merge / serial: {out['merge_over_serial']:.2f}; "
          f"every merged bake identical to the serial one")
    path = HERE / "results" / "regions.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
