"""What many test files share: a small shot, ``usdlayer`` run in this process or in a
subprocess (through ``tests/driver.py`` where a fault is injected), and checks of
what a run leaves (one error line, files left beside OUT, digests, finite values)."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf

from samples import authoring as A
from usd_layered_ground.cli import main

from .conftest import ROOT

FAST = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "-qq"]
DRIVER = ROOT / "tests" / "driver.py"


def shot(path: Path, *, start=1, end=12, collider="ball", up="Z", keys=None) -> Path:
    """A 1 x 1 ground at height 0 and a ball that sinks in and moves along."""
    st = A.new_stage(str(path), start=start, end=end, up=up)
    A.add_ground(st, "/World/Ground", size=(1, 1))
    if collider == "ball":
        keys = keys or [(start, (-0.25, 0.0, 0.25)), (end, (0.25, 0.05, -0.08))]
        A.add_sphere(st, "/World/Ball", 0.15, keys)
    st.Save()
    return path


def cli(*args) -> tuple[int, str]:
    """Run ``usdlayer`` in this process: (exit code, stderr)."""
    import io
    from contextlib import redirect_stderr

    buf = io.StringIO()
    with redirect_stderr(buf):
        code = main([str(a) for a in args])
    return code, buf.getvalue()


def run(*args, env=None, prefix=(), **kw) -> subprocess.CompletedProcess:
    """Run ``usdlayer`` (or the fault driver, when DRIVER_* is in env) in a subprocess."""
    exe = [sys.executable, str(DRIVER)] if env and any(k.startswith("DRIVER_") for k in env) \
        else [sys.executable, "-m", "usd_layered_ground.cli"]
    return subprocess.run([*prefix, *exe, *map(str, args)], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, **(env or {})}, **kw)


def start(*args, env) -> subprocess.Popen:
    """Start the fault driver; returns once it printed ``driver: ready``."""
    proc = subprocess.Popen([sys.executable, str(DRIVER), *map(str, args)], cwd=ROOT, text=True,
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, env={**os.environ, **env})
    line = proc.stderr.readline()
    assert "driver: ready" in line, line + proc.stderr.read()
    return proc


def one_error_line(err: str) -> str:
    """The message, checked to be one line with no traceback and no USD noise."""
    lines = [ln for ln in err.splitlines() if "warning:" not in ln]
    assert len(lines) == 1, err
    assert "Traceback" not in err and "Error in '" not in err, err
    return lines[0]


def leftovers(folder: Path, *keep: Path) -> set[str]:
    """Files in ``folder`` other than ``keep``."""
    return {p.name for p in folder.iterdir()} - {Path(k).name for k in keep}


def digest(path: Path) -> str:
    return hashlib.blake2b(Path(path).read_bytes(), digest_size=16).hexdigest()


def all_values(path: Path):
    """Every authored value of every tile attribute: (attribute path, time, ndarray)."""
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    out = []

    def visit(p):
        spec = layer.GetObjectAtPath(p)
        if isinstance(spec, Sdf.AttributeSpec):
            if spec.default is not None:
                out.append((p, None, spec.default))
            for t in layer.ListTimeSamplesForPath(p):
                out.append((p, t, layer.QueryTimeSample(p, t)))

    layer.Traverse("/LayeredGround", visit)
    return out


def assert_finite(path: Path) -> None:
    for p, t, v in all_values(path):
        try:
            arr = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            continue
        assert np.all(np.isfinite(arr)), f"<{p}> at {t} is not finite"


def unprivileged():
    """A command prefix that runs a subprocess without the power to ignore
    file permissions: root keeps its uid but drops CAP_DAC_OVERRIDE."""
    if os.geteuid() != 0:
        return ()
    if not shutil.which("setpriv"):
        pytest.skip("running as root, and setpriv is missing to drop CAP_DAC_OVERRIDE")
    caps = "-dac_override,-dac_read_search"
    return ("setpriv", f"--bounding-set={caps}", f"--inh-caps={caps}", "--")


def as_v1_layout(layer, layers: int) -> None:
    """Rewrite the bake ``layer`` (an Sdf layer, edited in place) as contract v1 held it:
    every tile in every layer, with its static rest values, and no rest class."""
    rest = layer.GetPrimAtPath("/LayeredGround/Rest")
    for k in range(layers):
        lp = f"/LayeredGround/Layer_{k:03d}"
        for tile in rest.nameChildren:
            own = layer.GetPrimAtPath(f"{lp}/{tile.name}")
            if not own:
                Sdf.CopySpec(layer, tile.path, layer, f"{lp}/{tile.name}")
                continue
            for attr in tile.attributes:  # the static ones, into the tile's own spec
                if attr.name not in own.attributes:
                    Sdf.CopySpec(layer, attr.path, layer, own.path.AppendProperty(attr.name))
    del layer.GetPrimAtPath("/LayeredGround").nameChildren["Rest"]


def same_where_reached(dense: Path, sparse: Path) -> list[str]:
    """What differs between a bake of the dense layout (every tile: v5/v6, as main made
    the reference set) and a bake of the same shot now, the layouts' own difference and
    the parameters' documentation text aside: with the dense bake's rest tiles of the
    covered tiles and the sparse bake's cover blocks and cover record left out, every
    other spec, default and time sample must be the same, bit for bit (every sample of
    every tile the colliders reach included); and each covered tile reads, through the
    cover, as the dense bake's rest tile: normals the very floats, st too (between a
    coarse block's corners, to 1e-6), points to the float32 rounding of their two frames.
    Two dense bakes are compared as ``diff --rtol 0 --atol 0`` compares them."""
    from usd_layered_ground.tools.diff import describe_difference
    from usd_layered_ground.tools.layer_diff import compare_layers
    from usd_layered_ground.usd import contract as C
    from usd_layered_ground.usd import tokens

    a, b = C.open_bake(dense), C.open_bake(sparse)
    lines: list[str] = []
    la, lb = Sdf.Layer.CreateAnonymous(".usda"), Sdf.Layer.CreateAnonymous(".usda")
    la.TransferContent(a.layer)
    lb.TransferContent(b.layer)
    covered = [rc for rc in b.tiles() if b.covered(*rc)]
    with Sdf.ChangeBlock():
        rest = la.GetPrimAtPath(C.REST_PATH)
        for rc in covered:
            del rest.nameChildren[C.tile_name(*rc)]
        rest = lb.GetPrimAtPath(C.REST_PATH)
        for child in list(rest.nameChildren) if rest is not None else []:
            if C.parse_cover_name(child.name):
                del rest.nameChildren[child.name]
        for layer in (la, lb):
            prim = layer.GetPrimAtPath(C.GROUND_PATH)
            for attr in prim.attributes:
                if attr.name.startswith(tokens.NAMESPACE + ":"):
                    attr.ClearInfo("documentation")  # the schema's text, not the bake's data
            if b.cover is not None:
                data = dict(prim.customData)
                inner = {k: v for k, v in dict(data[C.CUSTOM_DATA_KEY]).items()
                         if k not in (C.COVER, C.CONTRACT_VERSION_KEY)}
                prim.customData = {**data, C.CUSTOM_DATA_KEY: inner}
    compare_layers(la, lb, lambda x, y: describe_difference(x, y, rtol=0, atol=0), lines.append)
    t = a.frame_range[0]
    cell = a.grid.cell
    for r, c in covered:
        for name in (tokens.NORMALS, tokens.ST):
            va = np.asarray(a.tile_value(0, r, c, name, t), dtype=np.float64).reshape(-1)
            vb = np.asarray(b.tile_value(0, r, c, name, t), dtype=np.float64).reshape(-1)
            # a coarse block holds a tile's corners: its UVs between them are affine, in float64
            tol = 1e-6 if name == tokens.ST and b.cover.form == "coarse" else 0.0
            if va.shape != vb.shape or not np.allclose(va, vb, rtol=0, atol=tol):
                lines.append(f"covered tile {r}, {c}: its {name} through the cover differ from the rest tile's")
        pa, pb = a.tile_points(0, r, c, t), b.tile_points(0, r, c, t)
        if np.abs(pa - pb).max() > 1e-3 * cell:
            lines.append(f"covered tile {r}, {c}: its points through the cover lie "
                         f"{np.abs(pa - pb).max() / cell:.3g} faces from the rest tile's")
    return lines
