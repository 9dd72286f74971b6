"""What each crossed layer costs: W1's ball (256 x 256 faces, tunnelling down,
under and up over 240 frames) baked with 1 layer and with 32, by the code
before (``--before``, default ``main``) and by this code, side by side in
interleaved rounds.

    python benchmarks/bench_layers.py [--rounds N] [--before COMMIT] [--smoke] [--results DIR]

Each bake is its own process, timed around ``bake()`` alone (start-up and
reading the input left out), wall clock and the process's CPU time (the
steadier of the two on a machine shared with other work). A layer is
*crossed* at a frame when the ball's vertical extent at that frame reaches
the face centres of the layer (the layers :func:`core.collision.collide`
finds faces in), counted with this code's own collision test. The per-layer
cost is

    (ms/frame with 32 layers - ms/frame with 1) / (crossed layers a frame with 32 - with 1)

in ms/frame per crossed layer, for each code, and their ratio (after /
before). ``--before`` is checked out into a temporary worktree. Prints the
medians and writes ``benchmarks/results/layers.json``. ``--smoke``: W1 at its
smoke size, once, this tree on both sides.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

LAYERS = (1, 32)


def _timed(code: Path, inp: Path, out: Path, layers: int) -> tuple[float, float]:
    """(wall, CPU) ms per frame of one bake by the code at ``code``."""
    import workloads

    got = workloads.timed_bake(code, inp, out, {"preset": "mud", "cell_size": 0.01, "layer_spacing": 0.01, "layer_count": layers},
                               stage_params=False)
    return got["wall_ms"], got["cpu_ms"]


def crossed_layers(inp: Path, layers: int) -> float:
    """Layers the ball reaches a frame, averaged over the frames (this code's collision test)."""
    import numpy as np

    from usd_layered_ground import api
    from usd_layered_ground.core import collision

    shot = api.read_input(inp, preset="mud", cell_size=0.01, layer_spacing=0.01, layer_count=layers)
    g = shot.grid
    heights = np.zeros((g.nv, g.nu))  # W1's ground is flat at height 0
    counts = [len({h.layer for c in shot.colliders for h in collision.collide(g, heights, c.pose(t))})
              for t in shot.frames]
    return float(np.mean(counts))


def main(argv: list[str] | None = None) -> int:
    import workloads

    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--before", default="main")
    args = workloads.parse(ap, argv)
    n_rounds = workloads.rounds(args)

    runs: dict[str, dict[int, list[tuple[float, float]]]] = {w: {n: [] for n in LAYERS} for w in ("before", "after")}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        with workloads.code_before(args.before, d / "before", args.smoke) as old:
            inp = d / "W1.usdc"
            workloads.build("W1", inp, args.smoke)
            crossed = {n: crossed_layers(inp, n) for n in LAYERS}
            order = [(w, n) for w in ("before", "after") for n in LAYERS]
            for r in range(n_rounds):
                # interleaved, and the order turned every other round: the machine drifts
                for which, n in (order if r % 2 == 0 else order[::-1]):
                    runs[which][n].append(_timed(old if which == "before" else ROOT, inp, d / "out.usdc", n))
    out: dict = {"rounds": n_rounds, "before_commit": "this tree (--smoke)" if args.smoke else args.before,
                 "crossed_layers_per_frame": crossed, "runs": runs}
    lo, hi = LAYERS
    frames = workloads.workload_kw("W1", args.smoke)["frames"]
    print(f"W1's ball, {frames} frames: {crossed[lo]:.2f} crossed layers a frame with {lo} layer, "
          f"{crossed[hi]:.2f} with {hi}; bake() alone, medians of {n_rounds} interleaved rounds")
    print(f"  {'':8} {'clock':5} {f'{lo} layer':>10} {f'{hi} layers':>10} {'per crossed layer':>18}")
    for which in ("before", "after"):
        for k, clock in enumerate(("wall", "cpu")):
            med = {n: statistics.median(v[k] for v in runs[which][n]) for n in LAYERS}
            per = (med[hi] - med[lo]) / (crossed[hi] - crossed[lo])
            out.setdefault(which, {})[clock] = {"ms_per_frame": med, "ms_per_frame_per_crossed_layer": per}
            print(f"  {which:8} {clock:5} {med[lo]:10.2f} {med[hi]:10.2f} {per:18.3f}   ms/frame")
    for clock in ("wall", "cpu"):
        b, a = out["before"][clock], out["after"][clock]
        out.setdefault("after_over_before", {})[clock] = {
            "per_crossed_layer": a["ms_per_frame_per_crossed_layer"] / b["ms_per_frame_per_crossed_layer"],
            f"{hi}_layers": a["ms_per_frame"][hi] / b["ms_per_frame"][hi],
            f"{lo}_layer": a["ms_per_frame"][lo] / b["ms_per_frame"][lo]}
        r = out["after_over_before"][clock]
        print(f"  after / before ({clock}): per crossed layer {r['per_crossed_layer']:.3f}, "
              f"{hi} layers {r[f'{hi}_layers']:.3f}, {lo} layer {r[f'{lo}_layer']:.3f}")
    workloads.write_result("layers.json", out, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
