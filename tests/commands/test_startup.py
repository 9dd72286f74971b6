"""What a ``usdlayer`` command imports: each pays for the libraries it uses and no others.

Checked in a fresh process at the end of the command (``sys.modules``), not timed:
``--version`` and ``--help`` import neither USD nor numpy, ``info`` none of SciPy, a
sphere's bake none of the mesh, farm and image libraries (Dask, libigl, embreex,
trimesh, OpenImageIO), each of which only some bakes use.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from usd_layered_ground.cli import build_parser
from usd_layered_ground.commands import COMMANDS, HELP

from ..conftest import ROOT
from ..helpers import FAST, shot

#: Imported by a bake that needs them only: a mesh collider (libigl, embreex, trimesh),
#: --workers or --scheduler (Dask), maps and previews (OpenImageIO).
OPTIONAL = ["dask", "distributed", "igl", "embreex", "trimesh", "OpenImageIO"]
#: What a command that reads no USD has no need of.
USD_AND_ARRAYS = ["pxr", "numpy", "scipy"]

#: Runs the command as ``usdlayer`` does, then prints which of the modules named in
#: argv[1] (JSON) are loaded: at exit, so that --help's and --version's SystemExit count too.
_CODE = """
import atexit, json, sys
watch = json.loads(sys.argv[1])
atexit.register(lambda: print("LOADED " + json.dumps(sorted(m for m in watch if m in sys.modules))))
from usd_layered_ground.launch import main
sys.exit(main(sys.argv[2:]))
"""


def loaded(*argv, watch) -> list[str]:
    """The modules of ``watch`` loaded at the end of ``usdlayer ARGV`` in a process of its own."""
    res = subprocess.run([sys.executable, "-c", _CODE, json.dumps(watch), *map(str, argv)],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    line = [x for x in res.stdout.splitlines() if x.startswith("LOADED ")]
    assert line, res.stdout
    return json.loads(line[-1][len("LOADED "):])


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["info", "--help"], ["validate", "--help"],
                                  ["bake", "--help"], ["merge", "--help"]])
def test_the_version_and_help_import_no_usd_nor_numpy(argv):
    assert loaded(*argv, watch=USD_AND_ARRAYS + OPTIONAL) == []


@pytest.fixture(scope="module")
def sphere_bake(tmp_path_factory):
    """A small bake of a sphere (an analytic collider), made in this process."""
    from ..helpers import cli

    d = tmp_path_factory.mktemp("startup")
    out = d / "out.usdc"
    code, err = cli("bake", shot(d / "shot.usda"), out, *FAST)
    assert code == 0, err
    return d / "shot.usda", out


def test_info_imports_no_scipy_nor_the_optional_libraries(sphere_bake):
    _, out = sphere_bake
    assert loaded("info", out, watch=["scipy", *OPTIONAL]) == []
    assert loaded("validate", out, watch=["scipy", *OPTIONAL]) == []


def test_a_sphere_bake_imports_none_of_the_optional_libraries(sphere_bake, tmp_path):
    inp, _ = sphere_bake
    out = tmp_path / "again.usdc"
    # the control: the bake ran, and did import the libraries it uses
    assert loaded("bake", inp, out, *FAST, watch=["scipy.ndimage", "pxr.Usd", *OPTIONAL]) == \
        ["pxr.Usd", "scipy.ndimage"]
    assert out.is_file()


def test_the_listing_of_commands_is_each_command_parser_own():
    """``usdlayer --help`` lists the commands from HELP without importing their modules: the
    same listing as with every parser built, and each command's own help line."""
    assert build_parser(full=()).format_help() == build_parser().format_help()
    choices = build_parser()._subparsers._group_actions[0]._choices_actions
    assert {a.dest: a.help for a in choices} == HELP
    assert list(COMMANDS) == list(HELP)


def test_a_command_parses_alike_whichever_parser_is_built():
    """The parser built for the command argv names parses argv as the whole parser does."""
    argv = ["info", "x.usdc", "-v"]
    assert vars(build_parser(full=("info",)).parse_args(argv)) == vars(build_parser().parse_args(argv))
