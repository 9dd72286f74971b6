"""Write the layeredGround USD schema from the parameter model.

    python schemas/generate.py           # regenerate
    python schemas/generate.py --check   # write nothing; exit 1 when a file is stale

:data:`usd_layered_ground.params.SPECS` is the one source of every property's
name, type, fallback, ``doc`` (meaning, units, valid range) and
``displayName``. From it this writes, into the one schema folder,
``usd_layered_ground/schemas/layeredGround/`` (package data: the wheel ships
it and the package registers it on import; ``schemas/layeredGround`` is a
symbolic link to it, the checkout's path for ``PXR_PLUGINPATH_NAME``):

- ``schema.usda``: the two codeless (``skipCodeGeneration``) single-apply API
  schemas, ``LayeredGroundAPI`` and ``LayeredGroundColliderAPI``;
- ``generatedSchema.usda`` and ``plugInfo.json``, made from it by the
  ``usdGenSchema`` that ships inside usd-core (it needs ``jinja2``), with
  plugInfo.json's ``@PLUG_INFO_...@`` placeholders set so the plugin loads
  from its own folder.

It is a development tool: it lives beside the package, not in it, and writes
only into the checkout it lives in.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))  # this checkout's package, even when another is installed

from usd_layered_ground.params import COLLIDER_SPECS, SPECS, Spec, preset_names  # noqa: E402
from usd_layered_ground.usd import tokens  # noqa: E402

#: How to run this tool, for its messages.
COMMAND = "python schemas/generate.py"
#: The one schema folder: package data of this checkout's package.
SOURCE_DIR = ROOT / "usd_layered_ground" / "schemas" / "layeredGround"
#: The checkout's path for PXR_PLUGINPATH_NAME: a symbolic link to SOURCE_DIR.
LINK = ROOT / "schemas" / "layeredGround"
SCHEMA = "schema.usda"
GENERATED = ("generatedSchema.usda", "plugInfo.json")
#: plugInfo.json placeholders and what makes the plugin load from its own folder.
PLACEHOLDERS = {'"@PLUG_INFO_LIBRARY_PATH@"': '""', '"@PLUG_INFO_RESOURCE_PATH@"': '"."',
                '"@PLUG_INFO_ROOT@"': '"."'}

GROUND_DOC = (
    "The parameters of a layered ground (Brooks 2005), applied to the ground mesh of a shot. "
    "usdlayer bake reads the values authored here, above its --params file and below its "
    "flags. A bake's /LayeredGround carries this schema too, with every value it used authored.")
COLLIDER_DOC = (
    "A collider of the layered ground. Applied to a gprim, it includes the gprim in a bake even "
    "when auto-detection would miss it; with layeredGround:enabled = false it keeps it out.")


def _value(spec: Spec, value: Any) -> str:
    """A fallback value in usda syntax."""
    kind = spec.kind
    if kind == "bool":
        return "true" if value else "false"
    if kind == "str":
        return f'"{value}"'
    if kind == "length":
        return repr(float(value or 0.0))  # 0: auto
    if kind == "rect":
        return "(" + ", ".join(repr(float(x)) for x in (value or (0, 0, 0, 0))) + ")"
    if kind == "floats":
        return "[" + ", ".join(repr(float(x)) for x in value) + "]"
    if kind == "ints":
        return "[" + ", ".join(str(int(x)) for x in value) + "]"
    if kind == "asset":
        return f"@{value}@"
    if kind == "float":
        return repr(float(value))
    return str(value)


def _doc(text: str) -> str:
    if '"""' in text or "\\" in text:
        raise ValueError(f"doc string cannot hold triple quotes or backslashes: {text!r}")
    return f'"""{text}"""'


def _property(spec: Spec) -> str:
    meta = [
        "customData = {",
        # usdGenSchema keeps only userDocBrief in generatedSchema.usda (it drops
        # doc): give it the whole doc, so the registry carries units and ranges.
        f"    string userDocBrief = {_doc(spec.doc)}",
        "}",
        f'displayName = "{spec.display}"',
        f"doc = {_doc(spec.doc)}",
    ]
    if spec.choices:
        meta.insert(0, "allowedTokens = [" + ", ".join(f'"{c}"' for c in spec.choices) + "]")
    if spec.kind == "path":
        head = f"rel {spec.usd}"
    else:
        uniform = "" if spec.keyable else "uniform "  # a keyable parameter may have time samples
        head = f"{uniform}{tokens.USD_TYPES[spec.kind]} {spec.usd} = {_value(spec, spec.default)}"
    body = "\n".join(f"        {line}" for line in meta)
    return f"    {head} (\n{body}\n    )"


def _api(name: str, doc: str, specs: tuple[Spec, ...]) -> str:
    props = "\n\n".join(_property(s) for s in specs)
    return (f'class "{name}" (\n'
            f"    inherits = </APISchemaBase>\n"
            f"    customData = {{\n"
            f'        token apiSchemaType = "singleApply"\n'
            f"    }}\n"
            f"    doc = {_doc(doc)}\n"
            f")\n{{\n{props}\n}}\n")


def schema_text() -> str:
    """``schema.usda``, rendered from the parameter model."""
    preset = next(s for s in SPECS if s.name == "preset")
    if tuple(sorted(preset.choices)) != tuple(preset_names()):
        raise ValueError(f"preset choices {preset.choices} differ from the preset files "
                         f"{preset_names()}")
    return f'''#usda 1.0
(
    """The layeredGround schemas: a layered ground's parameters and its colliders.
    Generated from usd_layered_ground/params/specs.py by {COMMAND}:
    edit specs.py, not this file."""
    subLayers = [
        @usd/schema.usda@
    ]
)

over "GLOBAL" (
    customData = {{
        string libraryName = "{tokens.PLUGIN_NAME}"
        string libraryPath = "."
        bool skipCodeGeneration = true
    }}
)
{{
}}

{_api(tokens.GROUND_API, GROUND_DOC, SPECS)}
{_api(tokens.COLLIDER_API, COLLIDER_DOC, COLLIDER_SPECS)}'''


def usd_gen_schema() -> Path:
    """The ``usdGenSchema.py`` inside the installed usd-core."""
    spec = importlib.util.find_spec("pxr")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("usd-core is not installed (no pxr package)")
    return Path(next(iter(spec.submodule_search_locations))) / "Usd" / "usdGenSchema.py"


def generate(outdir: str | os.PathLike) -> list[Path]:
    """Write schema.usda, generatedSchema.usda and plugInfo.json into ``outdir``."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    schema = outdir / SCHEMA
    schema.write_text(schema_text())
    # A plain environment: a layeredGround plugin already on PXR_PLUGINPATH_NAME
    # would be read as a second definition of the same schemas.
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    res = subprocess.run([sys.executable, str(usd_gen_schema()), "-q", str(schema), str(outdir)],
                         capture_output=True, text=True, env=env)
    if res.returncode != 0:
        reason = (res.stderr or res.stdout).strip().splitlines()
        raise RuntimeError(f"usdGenSchema failed on @{schema}@: {reason[-1] if reason else res.returncode}")
    info = outdir / "plugInfo.json"
    text = info.read_text()
    for old, new in PLACEHOLDERS.items():
        text = text.replace(old, new)
    info.write_text(text)
    return [schema, *(outdir / n for n in GENERATED)]


def _same(a: Path, b: Path) -> bool:
    """Whether two generated files agree: byte for byte, or else in content (a
    usd-core release may format its output differently)."""
    if not a.is_file() or not b.is_file():
        return False
    ta, tb = a.read_text(), b.read_text()
    if ta == tb:
        return True
    if a.suffix == ".json":
        def load(t: str):
            return json.loads("\n".join(ln for ln in t.splitlines() if not ln.lstrip().startswith("#")))
        return load(ta) == load(tb)
    if a.name == "generatedSchema.usda":
        from pxr import Sdf

        la, lb = Sdf.Layer.CreateAnonymous(".usda"), Sdf.Layer.CreateAnonymous(".usda")
        return la.ImportFromString(ta) and lb.ImportFromString(tb) and \
            la.ExportToString() == lb.ExportToString()
    return False


def stale_files() -> list[str]:
    """Committed schema files that differ from a fresh generation (empty: all current)."""
    stale = []
    with tempfile.TemporaryDirectory(prefix="layeredGround-schema-") as tmp:
        fresh = generate(tmp)
        for f in fresh:
            if not _same(f, SOURCE_DIR / f.name):
                stale.append(str((SOURCE_DIR / f.name).relative_to(ROOT)))
    if LINK.resolve() != SOURCE_DIR.resolve():
        stale.append(f"{LINK.relative_to(ROOT)} (not a link to {SOURCE_DIR.relative_to(ROOT)})")
    return stale


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=COMMAND,
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 when a committed file is stale")
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_files()
        for f in stale:
            print(f"stale: {f}")
        if stale:
            print(f"run: {COMMAND}", file=sys.stderr)
        return 1 if stale else 0
    for f in generate(SOURCE_DIR):
        print(f"wrote {f.relative_to(ROOT)}")
    if not LINK.is_symlink() and not LINK.exists():
        LINK.symlink_to(os.path.relpath(SOURCE_DIR, LINK.parent), target_is_directory=True)
        print(f"linked {LINK.relative_to(ROOT)} -> {SOURCE_DIR.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
