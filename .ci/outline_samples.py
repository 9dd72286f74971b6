#!/usr/bin/env python3
"""Every sample baked with ``--outline contour`` and validated: no folded face, no seam gap
(issue 29). Not in the fast suite (it takes minutes); run it on purpose::

    python3 .ci/outline_samples.py [--cell-size 0.02] [--keep DIR] [NAME ...]

Each stage of ``samples/`` (or the NAMEs given) is baked twice into a temporary folder, with
``--outline cells`` and ``--outline contour`` (at ``--cell-size``, or the sample's own grid
with ``--cell-size 0``), and the contour bake checked with ``usdlayer validate`` (which
checks that no face of any layer folds and every seam is whole: tools/tile_checks.py,
tools/seam_checks.py). It prints one row per sample: the two bakes' seconds and bytes, the
lower layers' points samples the contour bake added, and the validation's verdict (a sample
whose own parameters contour refuses, ``refine`` > 1, is shown refused). Exits 1 unless every
contour bake validates.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


class Refused(Exception):
    """A bake refused in one line (a sample whose own parameters contour refuses: refine > 1)."""


def _bake(inp: Path, out: Path, outline: str, cell: float, report: Path) -> tuple[float, int]:
    args = [sys.executable, "-m", "usd_layered_ground", "bake", str(inp), str(out), "--outline", outline,
            "--overwrite", "-q", "--report", str(report)]
    if cell:
        args += ["--cell-size", f"{cell:g}"]
    t0 = time.perf_counter()
    r = subprocess.run(args, capture_output=True, text=True, cwd=ROOT)
    if r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "refinement needs" in r.stderr:
        raise Refused(r.stderr.strip())
    if r.returncode != 0:
        raise SystemExit(f"{inp.name} ({outline}): bake failed: {r.stderr.strip().splitlines()[-1]}")
    return time.perf_counter() - t0, out.stat().st_size


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="samples to bake (default: every samples/*.usda)")
    ap.add_argument("--cell-size", type=float, default=0.02, help="face size, stage units (0: the sample's own)")
    ap.add_argument("--keep", metavar="DIR", help="keep the bakes in DIR")
    a = ap.parse_args(argv)
    # (an ``*_edits.usda`` is a layer of edits over a sample's bake, not a shot)
    names = a.names or sorted(p.stem for p in (ROOT / "samples").glob("*.usda") if not p.stem.endswith("_edits"))
    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="usdlayer-outline-"))
    work.mkdir(parents=True, exist_ok=True)
    failed = 0
    print(f"{'sample':22s} {'cells s':>8s} {'contour s':>9s} {'cells MB':>9s} {'contour MB':>10s} "
          f"{'lower pts':>9s}  validate")
    try:
        for name in names:
            inp = ROOT / "samples" / f"{name}.usda"
            tc, bc = _bake(inp, work / f"{name}_cells.usdc", "cells", a.cell_size, work / f"{name}_cells.json")
            try:
                to, bo = _bake(inp, work / f"{name}_contour.usdc", "contour", a.cell_size, work / f"{name}_contour.json")
            except Refused:
                print(f"{name:22s} {tc:8.2f} {'-':>9s} {bc / 1e6:9.2f} {'-':>10s} {'-':>9s}  refused in one line: "
                      f"the sample's own refine > 1", flush=True)
                continue
            lower = json.loads((work / f"{name}_contour.json").read_text())["totals"].get("lower_points_samples", 0)
            v = subprocess.run([sys.executable, "-m", "usd_layered_ground", "validate",
                                str(work / f"{name}_contour.usdc")], capture_output=True, text=True, cwd=ROOT)
            verdict = "valid" if v.returncode == 0 else (v.stdout + v.stderr).strip().splitlines()[-1]
            failed += v.returncode != 0
            print(f"{name:22s} {tc:8.2f} {to:9.2f} {bc / 1e6:9.2f} {bo / 1e6:10.2f} {lower:9d}  {verdict}", flush=True)
    finally:
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)
    print(f"{len(names) - failed} of {len(names)} contour bakes valid")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
