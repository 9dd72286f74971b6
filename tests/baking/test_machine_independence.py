"""What a bake writes and prints does not depend on the machine that makes it (issue 24): the
hash seed that orders Python's sets, the order a file system lists region files in, the order
Dask's region tasks end in, the threads embree, TBB, USD and the BLAS run on, the locale and the
time zone.

The oracle is :func:`listing`: every spec of a layer in its stored order (children, properties,
variants), with every field and time sample. It sees what ``usdlayer diff`` does not (the order
of a prim's properties, which a set once decided), and it leaves out what USD itself does not
keep from run to run: a crate file's bytes, and the order it lists a spec's fields in, which
vary between identical bakes when USD runs on more than one thread (content identical).
"""

from __future__ import annotations

import datetime
import json
import os
import random
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf

from samples import authoring as A
from usd_layered_ground.baking import plan as regions
from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.cli import main
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.params import ParamSources

from ..conftest import ROOT, SAMPLES

GRID = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8"]

#: Runs each command of argv[1] (JSON: a list of argument lists) with usdlayer's main, in this
#: child process, after the machine settings the environment asks for (the test's own).
CHILD = textwrap.dedent("""
    import json, locale, os, sys
    if os.environ.get("TEST_ONE_CPU"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    if os.environ.get("TEST_SETLOCALE"):  # as a host application that sets the user's locale would
        locale.setlocale(locale.LC_ALL, "")
    from usd_layered_ground.cli import main
    for args in json.loads(sys.argv[1]):
        print("$", *args, file=sys.stderr)
        print("exit", main(args), file=sys.stderr)
        sys.stderr.flush()
    if os.environ.get("TEST_LOCK"):
        from usd_layered_ground.baking.lock import OutputLock
        lock = OutputLock(os.environ["TEST_LOCK"])
        lock.acquire()
        print(open(lock.path).read().strip())
        lock.release()
""")


def child(cwd: Path, commands: list[list[str]], **env) -> tuple[str, str]:
    """(stdout, stderr) of :data:`CHILD` run in ``cwd``; the seconds a bake prints are masked."""
    full = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
            "TF_ENV_SETTING_ALERTS_ENABLED": "0", **env}
    res = subprocess.run([sys.executable, "-c", CHILD, json.dumps(commands)], cwd=cwd, env=full,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "exit 0" in res.stderr and not re.search(r"exit [1-9]", res.stderr), res.stderr
    return res.stdout, masked(res.stderr)


def masked(text: str) -> str:
    """``text`` with every figure of time (``3.1 frames/s``, ``0.02 s``, ``12.0 ms/frame``) as ``#``."""
    return re.sub(r"[0-9.]+( ?)(frames/s|ms/frame|ms\b|s\b)", r"#\1\2", text)


def listing(path) -> list:
    """Every spec of the layer at ``path`` in its stored order, with its fields (by name) and time samples."""
    layer = Sdf.Layer.FindOrOpen(str(path))
    assert layer is not None, path
    out = []

    def value(v):
        return str(v) if "ListOp" in type(v).__name__ else repr(v)  # (a list op's repr is its address)

    def fields(spec):  # (subLayerOffsets has no Python value: the subLayers list stands for it)
        return [(k, value(spec.GetInfo(k))) for k in sorted(spec.ListInfoKeys())
                if k not in ("timeSamples", "subLayerOffsets")]

    def prim(p):
        out.append((str(p.path), fields(p), list(p.nameChildren.keys()), list(p.properties.keys()),
                    list(p.variantSets.keys())))
        for a in p.properties:
            out.append((str(a.path), fields(a),
                        [(t, value(layer.QueryTimeSample(a.path, t))) for t in layer.ListTimeSamplesForPath(a.path)]))
        for vs in p.variantSets.values():
            out.append((vs.name, list(vs.variants.keys())))
            for v in vs.variants.values():
                prim(v.primSpec)
        for c in p.nameChildren:
            prim(c)

    out.append(fields(layer.pseudoRoot))
    for c in layer.pseudoRoot.nameChildren:
        prim(c)
    return out


def report(path) -> dict:
    """A report's JSON without its seconds (the time each phase took)."""
    got = json.loads(Path(path).read_text())
    got.pop("seconds")
    return got


def _same(a, b) -> None:
    """``usdlayer diff --rtol 0 --atol 0``: every value and sample the same. (A merge's tiles are not
    in the serial bake's order: each region's tiles that region 1 lacks follow its own, in order.)"""
    d = diff_files(str(a), str(b), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def _copy(files, to: Path) -> Path:
    to.mkdir()
    for f in files:
        shutil.copy(f, to)
    return to


# --- PYTHONHASHSEED -------------------------------------------------------------------------

def test_a_rebake_over_an_earlier_bake_is_the_same_under_any_hash_seed(tmp_path):
    """A bake of holes "both" over an earlier one gives each variant tile the rest defaults of
    the hole attributes, once in the order of a set of their names: a prim's properties were
    stored in an order that changed with PYTHONHASHSEED (fixed). The whole re-bake, its
    report and what it prints are the same under two seeds."""
    inp = tmp_path / "ball_drop.usda"
    shutil.copy(SAMPLES / "ball_drop.usda", inp)
    assert main(["bake", str(inp), str(tmp_path / "first.usdc"), *GRID, "--holes", "both", "-qq"]) == 0
    (tmp_path / "shot.usda").write_text('#usda 1.0\n(\n    subLayers = [@first.usdc@]\n    upAxis = "Z"\n'
                                        '    metersPerUnit = 1\n    startTimeCode = 1\n    endTimeCode = 36\n'
                                        '    framesPerSecond = 24\n    timeCodesPerSecond = 24\n)\n')
    files = [inp, tmp_path / "first.usdc", tmp_path / "shot.usda"]
    got = []
    for seed in ("0", "12345"):
        d = _copy(files, tmp_path / f"seed{seed}")
        _, err = child(d, [["bake", "shot.usda", "again.usdc", "--cell-size", "0.1", "--layer-count", "3", "--tile-size", "8",
                            "--holes", "both", "--report", "r.json"]], PYTHONHASHSEED=seed)
        got.append((listing(d / "again.usdc"), report(d / "r.json"), err.replace(str(d), "D")))
    assert got[0][0] == got[1][0]
    assert got[0][1:] == got[1][1:]
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "seed0" / "again.usdc"))  # (held: its specs live while it does)
    tile = layer.GetPrimAtPath("/LayeredGround{holes=topology}Layer_000/Tile_000_000")
    assert list(tile.properties.keys())[:3] == ["faceVertexCounts", "faceVertexIndices", "primvars:displayOpacity"]


# --- the file system's listing order: region files at merge ---------------------------------

def _shot(path, hover=()):
    """Four balls far apart at the corners; those named in ``hover`` stay just above the ground."""
    st = A.new_stage(str(path), up="Z", start=1, end=12)
    A.add_ground(st, "/World/Ground", size=(8.0, 8.0))
    for i, (x, y) in enumerate([(-3.2, -3.2), (3.0, -3.2), (-3.2, 3.0), (3.0, 3.0)]):
        low = 0.3 if f"Ball{i}" in hover else -0.1
        A.add_sphere(st, f"/World/Ball{i}", 0.25, [(1, (x, y, 0.6)), (6, (x + 0.2, y, low)), (12, (x + 0.6, y + 0.1, low))])
    st.Save()
    return path


def _shuffled_listings(monkeypatch, seed: int) -> None:
    """os.listdir and os.scandir (under Path.iterdir and glob) list every folder in a shuffled order."""
    rng = random.Random(seed)
    real_listdir, real_scandir = os.listdir, os.scandir

    class Entries(list):
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def close(self):
            pass

    def shuffle(items):
        rng.shuffle(items)
        return items

    monkeypatch.setattr(os, "listdir", lambda path=".": shuffle(list(real_listdir(path))))
    monkeypatch.setattr(os, "scandir", lambda path=".": Entries(shuffle(list(real_scandir(path)))))


def test_a_merge_is_the_serial_bake_whatever_order_the_region_files_are_listed_in(tmp_path, monkeypatch):
    """Region files baked last to first (so made in the reverse order) and listed in two
    shuffled orders merge, with their reports, to the same layer: the serial bake's."""
    inp = _shot(tmp_path / "shot.usda")
    assert main(["bake", str(inp), str(tmp_path / "serial.usdc"), *GRID, "--report", str(tmp_path / "s.json"),
                 "-qq"]) == 0
    out = tmp_path / "out.usdc"
    for k in (3, 2, 1):
        assert main(["bake", str(inp), str(out), *GRID, "--region", f"{k}/3", "--report", str(tmp_path / "r.json"),
                     "-qq"]) == 0
    merged = []
    for seed in (1, 2):
        with monkeypatch.context() as m:
            _shuffled_listings(m, seed)
            names = [p.name for p in tmp_path.iterdir() if ".region" in p.name]
            assert main(["merge", str(out), "--keep", "--overwrite", "--report", str(tmp_path / "m.json"), "-q"]) == 0
        merged.append((names, listing(out), report(tmp_path / "m.json")))
        _same(tmp_path / "serial.usdc", out)
    assert merged[0][0] != merged[1][0] and sorted(merged[0][0]) == sorted(merged[1][0])  # listed apart
    assert merged[0][1:] == merged[1][1:]
    s = report(tmp_path / "s.json")
    assert merged[0][2]["colliders"] == s["colliders"]
    assert [f["carved_faces_new"] for f in merged[0][2]["frames"]] == [f["carved_faces_new"] for f in s["frames"]]


# --- Dask: the order the region tasks end in ------------------------------------------------

def test_a_dask_bake_gives_the_same_result_and_warnings_whatever_order_its_regions_end_in(tmp_path, monkeypatch,
                                                                                          capsys):
    """The region tasks are seen to end last to first: OUT is the serial bake, and the regions'
    warnings (two balls that never touch the ground, in regions 1 and 3) come in region order,
    as they did not before (in the order the tasks ended)."""
    distributed = pytest.importorskip("dask.distributed")
    inp = _shot(tmp_path / "shot.usda", hover=("Ball0", "Ball3"))
    assert main(["bake", str(inp), str(tmp_path / "serial.usdc"), *GRID, "-qq"]) == 0
    region_of = {c.path: k for k in (1, 2, 3) for c in Baker(BakeRequest(
        str(inp), str(tmp_path / "x.usdc"), ParamSources(above=[("test", {"cell_size": 0.05, "layer_count": 4, "tile_size": 8})]),
        region=(k, 3))).colliders}
    assert region_of["/World/Ball0"] != region_of["/World/Ball3"]
    seen = []

    def last_to_first(futures):  # (given in submission order: region order)
        futures = list(futures)
        distributed.wait(futures)
        seen.extend(reversed(futures))
        return iter(seen)
    monkeypatch.setattr(distributed, "as_completed", last_to_first)
    capsys.readouterr()
    assert main(["bake", str(inp), str(tmp_path / "out.usdc"), *GRID, "--workers", "1", "--regions", "3"]) == 0
    err = capsys.readouterr().err
    assert len(seen) == 3
    done = re.findall(r"progress: region (\d) done", err)
    assert done == ["3", "2", "1"], err  # as seen: last to first
    hovering = re.findall(r"collider <(/World/Ball\d)> never touched the ground", err)
    assert sorted(hovering) == ["/World/Ball0", "/World/Ball3"], err
    assert [region_of[c] for c in hovering] == sorted(region_of[c] for c in hovering), err
    _same(tmp_path / "serial.usdc", tmp_path / "out.usdc")


# --- threads: embree's and TBB's, USD's, the BLAS's and libigl's -----------------------------

def _mesh_shot(path):
    """A bumpy ground mesh (3,200 triangles) crossed by a closed rock (4,992 triangles) and an open
    shell: meshes large enough for the threaded paths of the kernels that sample and test them
    (embree builds its BVH on TBB's threads past 1,024 triangles; libigl's winding numbers)."""
    st = A.new_stage(str(path), up="Z", start=1, end=10)
    A.add_ground(st, "/World/Ground", size=(2.0, 2.0), divisions=40,
                 heights=lambda x, y: 0.03 * np.sin(3 * x) * np.cos(2 * y))
    pts, faces = A.ellipsoid((0, 0, 0), (0.3, 0.22, 0.18), 64, 40)
    rock = A.add_mesh(st, "/World/Rock", pts, faces)
    A.animate_translate(rock.GetPrim(), [(1, (-0.5, -0.3, 0.3)), (5, (-0.2, -0.25, -0.05)), (10, (0.4, -0.2, -0.05))])
    pts, faces = A.ellipsoid((0, 0, 0), (0.2, 0.2, 0.15), 32, 20)
    shell = A.add_mesh(st, "/World/Shell", pts, faces[: len(faces) - 32])  # its top cap left off: open
    A.animate_translate(shell.GetPrim(), [(1, (0.4, 0.5, 0.3)), (10, (-0.3, 0.45, -0.02))])
    st.Save()
    return path


def test_a_bake_is_the_same_on_one_thread_as_on_every_core(tmp_path):
    """The same bake in a process held to one CPU with USD, the BLAS and libigl told one
    thread (so embree's TBB runs one), and in one free to use every core."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one CPU here: nothing to compare")
    inp = _mesh_shot(tmp_path / "shot.usda")
    one = {"TEST_ONE_CPU": "1", "PXR_WORK_THREAD_LIMIT": "1", "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "IGL_NUM_THREADS": "1"}
    got = []
    for name, env in (("one", one), ("all", {})):
        d = _copy([inp], tmp_path / name)
        _, err = child(d, [["bake", "shot.usda", "o.usdc", *GRID, "--report", "r.json", "--overwrite"]], **env)
        got.append((listing(d / "o.usdc"), report(d / "r.json"), err))
    assert got[0][1]["totals"]["carved_faces"] > 0 and set(got[0][1]["colliders"]) == {"/World/Rock", "/World/Shell"}
    assert got[0][0] == got[1][0]
    assert got[0][1:] == got[1][1:]


# --- locale and time zone -------------------------------------------------------------------

@pytest.fixture(scope="module")
def german(tmp_path_factory):
    """An environment of the de_DE.UTF-8 locale (decimal comma, day-first dates): the system's, or
    one compiled into a folder of the test's own with localedef."""
    probe = [sys.executable, "-c", "import locale; locale.setlocale(locale.LC_ALL, '')"]
    env = {"LC_ALL": "de_DE.UTF-8", "LANG": "de_DE.UTF-8"}
    if subprocess.run(probe, env={**os.environ, **env}, capture_output=True).returncode == 0:
        return env
    folder = tmp_path_factory.mktemp("locales")
    try:
        subprocess.run(["localedef", "-i", "de_DE", "-f", "UTF-8", str(folder / "de_DE.UTF-8")],
                       capture_output=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        pass
    env["LOCPATH"] = str(folder)
    if subprocess.run(probe, env={**os.environ, **env}, capture_output=True).returncode != 0:
        pytest.skip("no de_DE.UTF-8 locale here, and localedef cannot make one")
    return env


def test_what_usdlayer_prints_and_writes_is_the_same_in_any_locale_and_time_zone(tmp_path, german):
    """A bake (text output: its bytes), its report, info, validate and diff, in the C locale at
    UTC and in de_DE.UTF-8 (set for every category, as a host application may) at
    Asia/Kolkata: the same bytes, the same lines. The lock's date, the one date usdlayer
    writes, names its zone, so it reads as the same moment anywhere."""
    from zoneinfo import ZoneInfo

    inp = tmp_path / "ball_drop.usda"
    shutil.copy(SAMPLES / "ball_drop.usda", inp)
    commands = [["bake", "ball_drop.usda", "o.usda", *GRID, "--report", "r.json", "-v"], ["info", "o.usda"],
                ["validate", "o.usda"], ["diff", "o.usda", "o.usda"]]
    got = []
    for name, env in (("c", {"LC_ALL": "C.UTF-8", "TZ": "UTC"}), ("de", {**german, "TZ": "Asia/Kolkata"})):
        d = _copy([inp], tmp_path / name)
        out, err = child(d, commands, TEST_SETLOCALE="1", TEST_LOCK="locked.usdc", **env)
        *printed, lock = out.splitlines()
        since = datetime.datetime.fromisoformat(lock.split(" since ")[1])
        assert since.utcoffset() == ZoneInfo(env["TZ"]).utcoffset(since.replace(tzinfo=None)), lock
        got.append(((d / "o.usda").read_bytes(), report(d / "r.json"), err, printed))
    assert "faces carved" in got[0][2] and "m³" in got[0][2], got[0][2]
    assert got[0][0] == got[1][0]
    assert got[0][1] == got[1][1]
    assert got[0][2:] == got[1][2:]


# --- the Blender add-on's pick of Blender's Python ----------------------------------------------

def test_the_blender_add_on_picks_the_same_site_packages_whatever_order_they_are_listed_in(tmp_path, monkeypatch):
    """A Blender folder holding two Pythons' site-packages, each with a pxr: the add-on puts
    this Python's first (not the one the file system happens to list first)."""
    from usd_layered_ground.dcc import blender as addon

    here = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    for name in ("python3.9", here, "python3.99"):
        (tmp_path / "python" / "lib" / name / "site-packages" / "pxr").mkdir(parents=True)

    class Utils:
        @staticmethod
        def system_resource(kind):
            return str(tmp_path / "python")

        @staticmethod
        def resource_path(kind):
            return str(tmp_path / "nowhere")

    class Bpy:
        utils = Utils
        __file__ = str(tmp_path / "a" / "b" / "c" / "d" / "bpy" / "__init__.py")

    monkeypatch.setattr(addon, "bpy", Bpy)
    real = addon.glob.glob
    picks = []
    for order in (lambda x: x, lambda x: x[::-1]):
        monkeypatch.setattr(addon.glob, "glob", lambda pattern, order=order: order(sorted(real(pattern))))
        picks.append(addon._pxr_dirs())
    assert picks[0] == picks[1]
    assert Path(picks[0][0]).parent.name == here
