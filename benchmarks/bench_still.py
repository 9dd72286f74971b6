"""A still mesh collider's cost per frame after the first (issue target: <= 0.2 ms).

    python benchmarks/bench_still.py [--rounds N] [--smoke] [--results DIR]

Bakes the same shot, an open rock of about 5,000 triangles pressed into a 40 x 40 x 4 ground
and nothing else moving, over 2 and over 202 frames, in interleaved rounds;
the cost of a still frame is the difference of the medians over 200 frames.
Writes ``benchmarks/results/still.json``. ``--smoke``: over 2 and 12 frames, once.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
import workloads  # noqa: E402


def make(path: Path, frames: int) -> None:
    import trimesh
    from pxr import Gf

    from samples import authoring as A

    st = A.new_stage(str(path), up="Z", start=1, end=frames)
    A.add_ground(st, "/World/Ground", size=(2.0, 2.0))
    rock = trimesh.creation.icosphere(subdivisions=4, radius=0.3)  # 5,120 triangles
    keep = rock.triangles_center[:, 2] > -0.25  # an open mesh: its bottom cap cut away
    m = A.add_mesh(st, "/World/Rock", rock.vertices, rock.faces[keep])
    m.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 0.1))
    st.Save()


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=5)
    args = workloads.parse(ap, argv)
    args.rounds = workloads.rounds(args)
    import warnings

    import usd_layered_ground as lg

    short, long = 2, 12 if args.smoke else 202
    times: dict[int, list[float]] = {short: [], long: []}
    with tempfile.TemporaryDirectory() as d:
        warnings.simplefilter("ignore")  # the open rock's warning, once per bake
        for n in times:
            make(Path(d) / f"in{n}.usda", n)
        for _ in range(args.rounds):
            for n in times:
                t0 = time.perf_counter()
                r = lg.bake(Path(d) / f"in{n}.usda", Path(d) / f"o{n}.usdc", cell_size=0.05, layer_count=4,
                            tile_size=8, overwrite=True)
                times[n].append(time.perf_counter() - t0)
                assert all(f.inside_queries["/World/Rock"] == 0 for f in r.frames[1:])
    med = {n: statistics.median(t) for n, t in times.items()}
    per = (med[long] - med[short]) / (long - short) * 1000
    print(f"still mesh collider: {per:.3f} ms per frame after the first "
          f"(medians of {args.rounds} rounds: {short} frames {med[short]:.3f} s, "
          f"{long} frames {med[long]:.3f} s)")
    workloads.write_result("still.json", {"rounds": args.rounds, "frames": [short, long], "seconds": times,
                                          "ms_per_still_frame": per}, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
