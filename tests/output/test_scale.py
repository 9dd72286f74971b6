"""Cost follows the collider: sparse samples and memory that does not grow with frames."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

from pxr import Sdf

from samples import authoring as A

from ..conftest import ROOT, run_bake


def test_collider_crossing_one_corner_writes_nothing_for_far_tiles(tmp_path):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=20)
    A.add_ground(st, "/World/Ground", size=(1.6, 1.6))
    # the ball skims across the corner x, y < -0.6: tile (0, 0) of a 4 x 4 tiling
    A.add_sphere(st, "/World/Ball", 0.06, [(1, (-0.85, -0.65, 0.03)), (20, (-0.65, -0.85, 0.03))])
    st.Save()
    out = tmp_path / "out.usdc"
    run_bake(inp, out, cell_size=0.02, layer_count=4, tile_size=20)
    layer = Sdf.Layer.FindOrOpen(str(out))
    counts = {}
    for k in range(4):
        for r in range(4):
            for c in range(4):
                base = f"/LayeredGround/Layer_{k:03d}/Tile_{r:03d}_{c:03d}"
                counts[(k, r, c)] = {a: layer.GetNumTimeSamplesForPath(f"{base}.{a}")
                                     for a in ("primvars:displayOpacity", "holeIndices", "primvars:normals")}
    assert counts[(0, 0, 0)]["holeIndices"] > 1 and counts[(0, 0, 0)]["primvars:normals"] > 1
    for (k, r, c), n in counts.items():
        if r >= 2 or c >= 2:  # far from the corner, past the rings' reach: not even a spec
            assert n == {"primvars:displayOpacity": 0, "holeIndices": 0, "primvars:normals": 0}, (k, r, c, n)
            assert layer.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}/Tile_{r:03d}_{c:03d}") is None
            assert layer.GetNumTimeSamplesForPath(f"/LayeredGround/Layer_000/Tile_{r:03d}_{c:03d}.points") == 0
    # the rest class holds the tiles the ball can reach once (the corner's four: the rings' reach
    # crosses into the next row and column) and one cover block over the 12 others, no samples at all
    rest = layer.GetPrimAtPath("/LayeredGround/Rest")
    assert sorted(rest.nameChildren.keys()) == ["Cover_000_000", "Tile_000_000", "Tile_000_001", "Tile_001_000",
                                                "Tile_001_001"]
    assert all(layer.GetNumTimeSamplesForPath(a.path) == 0 for t in rest.nameChildren for a in t.attributes)


_MEASURE = textwrap.dedent("""
    import json, resource, sys
    sys.path.insert(0, sys.argv[1])
    from usd_layered_ground.baking.baker import BakeRequest, bake
    from usd_layered_ground.params import ParamSources
    from samples import authoring as A
    frames, inp, out = int(sys.argv[2]), sys.argv[3], sys.argv[4]
    st = A.new_stage(inp, start=1, end=frames)
    A.add_ground(st, "/World/Ground", size=(1.28, 1.28))
    # back and forth across the ground, every 40 frames, half sunk
    keys = [(t, ((-0.4 if (t // 40) % 2 == 0 else 0.4) + 0.02 * (t % 40) * (1 if (t // 40) % 2 == 0 else -1),
                 0.0, 0.05)) for t in range(1, frames + 1)]
    A.add_sphere(st, "/World/Ball", 0.1, keys)
    st.Save()
    bake(BakeRequest(inp, out, ParamSources(above=[("t", {"cell_size": 0.01, "layer_count": 8, "save_every": 25})]),
                     stage_params=False, overwrite=True))
    print(json.dumps({"peak": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))
""")


def _peak(tmp_path, frames: int) -> int:
    res = subprocess.run([sys.executable, "-c", _MEASURE, str(ROOT), str(frames),
                          str(tmp_path / f"in{frames}.usdc"), str(tmp_path / f"out{frames}.usdc")],
                         capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])["peak"]


def test_peak_memory_does_not_grow_with_frame_count(tmp_path):
    """A leak guard, not a benchmark: ten times the frames, generous slack."""
    short, long = _peak(tmp_path, 60), _peak(tmp_path, 600)
    assert long < 1.25 * short + 40 * 2 ** 20, (short / 2 ** 20, long / 2 ** 20)


def test_frame_log_spools_reports_and_reads_them_back():
    from usd_layered_ground.baking.spool import FrameLog, FrameReport

    log = FrameLog()
    assert len(log) == 0 and list(log) == [] and log == []
    want = [FrameReport(float(t), t % 3, {"/Ball": [t - 0.5, float(t)]}, 0.1 * t, 0.01 * t, {"/Ball": "lateral"})
            for t in range(1, 501)]
    for fr in want:
        log.append(fr)
    assert len(log) == 500 and log == want
    assert log[0] == want[0] and log[-1] == want[-1] and log[250] == want[250] and log[1::7] == want[1::7]
    assert log.carved_faces == sum(f.carved_faces_new for f in want)
    assert abs(log.carved_volume - sum(f.carved_volume_new for f in want)) < 1e-9
    log.append(FrameReport(501.0, 4))  # appending after reading continues the spool
    assert len(log) == 501 and log[-1].time == 501.0 and list(log)[:500] == want
    # the reports are on disk: appending thousands more holds no more RAM than a few
    import pickle
    import tracemalloc

    tracemalloc.start()
    before, spooled = tracemalloc.get_traced_memory()[0], 0
    for t in range(502, 5502):
        fr = FrameReport(float(t), 1, {f"/Ball_{k}": [t - 0.5, float(t)] for k in range(8)}, 0.1, 0.01,
                         {f"/Ball_{k}": "lateral" for k in range(8)})
        spooled += len(pickle.dumps(fr))
        log.append(fr)
    held = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert spooled > 2_000_000 and held < 100_000, (spooled, held)
    assert len(log) == 5501 and log[-1].time == 5501.0


def test_frame_log_pickles_as_its_reports_and_survives_appends_while_read():
    import copy
    import pickle

    from usd_layered_ground.baking.spool import FrameLog, FrameReport

    log = FrameLog()
    for t in range(5):
        log.append(FrameReport(float(t), t))
    assert pickle.loads(pickle.dumps(log)) == list(log) and copy.deepcopy(log) == list(log)
    it = iter(log)
    assert next(it).time == 0.0
    log.append(FrameReport(99.0, 1))  # an open reader sees what was there when it began
    assert [f.time for f in it] == [1.0, 2.0, 3.0, 4.0]
    assert [f.time for f in log] == [0.0, 1.0, 2.0, 3.0, 4.0, 99.0]
