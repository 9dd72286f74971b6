"""The typed public API: the names a type checker sees, ``py.typed``, ``Baker``'s
deprecation, and the pure core importable without usd-core (the schema plugin
registered by the first import of a module that touches USD)."""

from __future__ import annotations

import ast
import importlib
import json
import os
import subprocess
import sys
import textwrap
import tomllib
import warnings
from pathlib import Path

import pytest

import usd_layered_ground as lg

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "usd_layered_ground"

#: Prepended to a child's script: ``pxr`` cannot be imported, as on a machine without usd-core.
BLOCK_PXR = textwrap.dedent("""
    import sys

    class _NoPxr:
        def find_spec(self, name, path=None, target=None):
            if name == "pxr" or name.startswith("pxr."):
                raise ImportError(f"No module named {name!r} (blocked by the test)")

    sys.meta_path.insert(0, _NoPxr())
""")


def _child(script: str, *, block_pxr: bool = False) -> dict:
    """Run ``script`` in a fresh Python with this checkout first on its path (and without a
    plugin path that would register the schema on its own); it prints one JSON object."""
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    code = (BLOCK_PXR if block_pxr else "") + textwrap.dedent(script)
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=ROOT)
    assert got.returncode == 0, got.stderr
    return json.loads(got.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------
# Without usd-core

def test_the_pure_core_and_the_package_import_without_pxr():
    got = _child("""
        import json, sys
        import usd_layered_ground.core.rings, usd_layered_ground.core.step, usd_layered_ground.params
        import usd_layered_ground as lg
        from usd_layered_ground.params import ParamSources, merge
        grid, sources = lg.Grid, lg.ParamSources(above=[("t", {"layers": 5})])
        params = merge(*sources.below, *sources.above)
        try:
            lg.bake
            bake = "imported"
        except ImportError as exc:
            bake = str(exc)
        print(json.dumps({"version": lg.__version__, "grid": grid.__name__,
                          "layers": params.layers, "bake": bake,
                          "pxr": sorted(m for m in sys.modules if m.split(".")[0] == "pxr")}))
    """, block_pxr=True)
    assert got["version"] == lg.__version__ and got["grid"] == "Grid"
    assert got["layers"] == 5  # the parameter model works: the keyword over the default
    assert got["pxr"] == []
    assert "pxr" in got["bake"] and "blocked by the test" in got["bake"]  # USD's part needs it


def test_importing_the_package_core_and_params_does_not_import_usd():
    """With usd-core installed too: nothing below a USD module loads ``pxr`` or the plugin."""
    got = _child("""
        import json, sys
        import usd_layered_ground as lg
        import usd_layered_ground.core.step, usd_layered_ground.params, usd_layered_ground.core.refine
        lg.ParamSources, lg.Params, lg.Grid, lg.errors
        print(json.dumps(sorted(m for m in sys.modules
                                if m.split(".")[0] == "pxr" or m.startswith("usd_layered_ground.usd"))))
    """)
    assert got == []


def test_a_module_that_touches_usd_registers_the_schema_before_a_stage_is_opened():
    """``lg.read_input`` looked up (not called): the plugin is registered, so the first stage
    opened after it, even the caller's own, knows LayeredGroundAPI."""
    got = _child("""
        import json
        import usd_layered_ground as lg
        from pxr import Plug
        before = Plug.Registry().GetPluginWithName("layeredGround") is not None
        lg.read_input
        after = Plug.Registry().GetPluginWithName("layeredGround") is not None
        from pxr import Usd
        stage = Usd.Stage.CreateInMemory()
        prim = stage.DefinePrim("/Ground", "Mesh")
        prim.ApplyAPI("LayeredGroundAPI")
        known = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("LayeredGroundAPI") is not None
        print(json.dumps({"before": before, "after": after, "known": known,
                          "fallback": prim.GetAttribute("layeredGround:layerCount").Get()}))
    """)
    assert got["before"] is False and got["after"] is True and got["known"] is True
    assert got["fallback"] == lg.Params().layers  # the schema's fallback: the parameter model's


_OPENS_A_STAGE = {"Open", "OpenMasked", "CreateNew", "CreateInMemory"}


def _imports_usd_package(tree: ast.Module, module: str) -> bool:
    """Whether the module imports ``usd_layered_ground.usd`` (or a module of it) at its top."""
    for node in tree.body:
        if isinstance(node, ast.ImportFrom):
            if node.level == 0 and (node.module or "").startswith("usd_layered_ground.usd"):
                return True
            if node.level:
                base = module.split(".")[:-node.level]
                target = ".".join(base + ([node.module] if node.module else []))
                names = [f"{target}.{a.name}" for a in node.names] + [target]
                if any(n == "usd_layered_ground.usd" or n.startswith("usd_layered_ground.usd.")
                       for n in names):
                    return True
    return False


def test_every_module_that_opens_a_stage_imports_the_usd_package_first():
    """``Usd.Stage.Open`` and its kin are called only in modules that import
    :mod:`usd_layered_ground.usd` at their top, whose import registers the plugin."""
    opening = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        tree = ast.parse(path.read_text())
        calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
                 and isinstance(n.func, ast.Attribute) and n.func.attr in _OPENS_A_STAGE
                 and ast.unparse(n.func.value) == "Usd.Stage"]
        if calls:
            inside = module.startswith("usd_layered_ground.usd.")
            opening[module] = inside or _imports_usd_package(tree, module)
    assert "usd_layered_ground.usd.stage_files" in opening  # the test sees the openers
    assert len(opening) >= 3
    assert all(opening.values()), [m for m, ok in opening.items() if not ok]


# ---------------------------------------------------------------------------
# What a type checker sees

def _type_checking_names() -> set[str]:
    """The names ``usd_layered_ground/__init__.py`` imports under ``if TYPE_CHECKING:``."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text())
    block = next(n for n in tree.body if isinstance(n, ast.If)
                 and ast.unparse(n.test) == "TYPE_CHECKING")
    names = set()
    for node in block.body:
        if isinstance(node, ast.ImportFrom):
            names |= {a.asname or a.name for a in node.names}
        elif isinstance(node, ast.ClassDef):
            names.add(node.name)
    return names - {"deprecated", "_Baker"}


def test_the_type_checking_names_are_all_and_what_run_time_gives():
    public = set(lg.__all__) - {"__version__"}
    assert len(lg.__all__) == len(set(lg.__all__))
    assert _type_checking_names() == public | {"Baker"}  # Baker: seen, marked deprecated
    assert set(lg._API) == public
    for name in public:
        value = getattr(lg, name)
        module = lg._API[name]
        expected = importlib.import_module(f"usd_layered_ground.{module or name}")
        assert value is (expected if module is None else getattr(expected, name)), name
    assert set(dir(lg)) >= public
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        lg.nothing_here  # noqa: B018


def test_the_request_and_result_types_come_with_the_types_they_need():
    """A ``BakeRequest`` is built from the package's names alone, and the types its fields
    and the report's name are the package's own."""
    import typing

    from usd_layered_ground.baking.spool import FrameLog

    req = lg.BakeRequest("in.usda", "out.usdc", lg.ParamSources(above=[("mine", {"layers": 4})]),
                         overwrite=True)
    assert isinstance(req.params, lg.ParamSources) and req.overwrite
    assert typing.get_type_hints(lg.BakeRequest)["params"] is lg.ParamSources
    report = typing.get_type_hints(lg.BakeReport)
    assert report["grid"] is lg.Grid and report["frames"] is FrameLog
    assert isinstance(FrameLog([lg.FrameReport(1.0, 0, {}, 0.0)])[0], lg.FrameReport)
    assert typing.get_type_hints(lg.BakeInput)["params"] is lg.Params


def test_py_typed_ships_in_the_wheel():
    assert (PACKAGE / "py.typed").is_file()
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "py.typed" in data["usd_layered_ground"]


USER_SNIPPET = '''
import threading
import usd_layered_ground as lg

report = lg.bake("shot.usda", "out.usdc", layers=24, overwrite=True, stop=threading.Event())
request = lg.BakeRequest("shot.usda", "out.usdc", lg.ParamSources(above=[("t", {"layers": 3})]))
again = lg.run(request, progress=lambda done, total, t: None)


def carved(frame: lg.FrameReport) -> None:
    reveal_type(frame.carved_volume_new)


shot = lg.read_input("shot.usda", cell="2cm")
reveal_type(lg.bake)
reveal_type(report)
reveal_type(again.frames)
reveal_type(report.carved_volume)
reveal_type(request.params)
reveal_type(shot.grid)
reveal_type(lg.open_bake("out.usdc").layers)
reveal_type(lg.CONTRACT_VERSION)
reveal_type(lg.errors.ParameterError)
lg.Baker(request)
lg.BakeRequest("a", "b", overwrite="yes")
'''


def test_mypy_sees_the_public_api(tmp_path):
    """mypy, as a user runs it on their own code: the names resolve with their types, ``Baker``
    is marked deprecated, and a wrong type on ``BakeRequest`` is caught (about 10 s)."""
    pytest.importorskip("mypy")
    snippet = tmp_path / "user.py"
    snippet.write_text(USER_SNIPPET)
    env = {**os.environ, "MYPYPATH": str(ROOT)}
    got = subprocess.run([sys.executable, "-m", "mypy", "--no-error-summary", "--follow-imports=silent",
                          "--enable-error-code", "deprecated", "--cache-dir", str(tmp_path / "cache"),
                          "--python-version", "3.11", str(snippet)],
                         capture_output=True, text=True, env=env, cwd=ROOT)
    lines = got.stdout.splitlines()
    revealed = [line.split('Revealed type is "', 1)[1][:-1].replace("builtins.", "")
                for line in lines if "Revealed type" in line]
    assert len(revealed) == 10, got.stdout + got.stderr
    frame, bake, report, frames, volume, params, grid, layers, version, error = revealed
    assert bake.startswith("def (input: str | os.PathLike[str], output: str | os.PathLike[str], *, "
                           "progress:") and "stop: threading.Event | None" in bake
    assert bake.endswith("-> usd_layered_ground.baking.report.BakeReport")
    assert report == "usd_layered_ground.baking.report.BakeReport"
    assert frames == "usd_layered_ground.baking.spool.FrameLog" and frame == "float"
    assert volume == "float" and layers == "int" and version == "int"
    assert params == "usd_layered_ground.params.sources.ParamSources"
    assert grid == "usd_layered_ground.core.grid.Grid"
    assert error.endswith("-> usd_layered_ground.errors.ParameterError")
    # the only errors: Baker's deprecation, and overwrite="yes" against the field's bool
    at = {line.strip(): n for n, line in enumerate(USER_SNIPPET.splitlines(), 1)}
    errors = sorted(line.split(": error: ", 1)[1] for line in lines if ": error:" in line)
    assert len(errors) == 2, got.stdout
    baker, wrong = at["lg.Baker(request)"], at['lg.BakeRequest("a", "b", overwrite="yes")']
    assert f"user.py:{baker}: error: " in got.stdout and f"user.py:{wrong}: error: " in got.stdout
    assert errors[1].endswith("[deprecated]") and "usd_layered_ground.run" in errors[1]
    assert '"overwrite"' in errors[0] and errors[0].endswith("[arg-type]")


# ---------------------------------------------------------------------------
# Baker, deprecated

def test_baker_is_deprecated_at_the_top_level_only():
    from usd_layered_ground.baking import baker

    with pytest.warns(DeprecationWarning) as seen:
        got = lg.Baker
    assert got is baker.Baker
    message = str(seen[0].message)
    assert "usd_layered_ground.bake(" in message and "stop=threading.Event()" in message
    assert "usd_layered_ground.run(request)" in message
    assert seen[0].filename == __file__  # it points at the caller's line
    with pytest.warns(DeprecationWarning):
        lg.Baker  # noqa: B018  (every access warns, not only the first)
    assert "Baker" not in lg.__all__
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        from usd_layered_ground.baking.baker import Baker  # the internal name: no warning

        namespace: dict = {}
        exec("from usd_layered_ground import *", namespace)
    assert Baker is baker.Baker and "Baker" not in namespace and "bake" in namespace
    docs = (ROOT / "docs" / "api.md").read_text()
    assert "## Deprecated: `Baker`" in docs and "DeprecationWarning" in docs
