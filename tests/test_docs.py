"""The docs (README.md and docs/*.md) say what the code does: their code blocks run as written,
their links resolve, and the parameter table is generated from the parameter model.

A shell or Python block runs as written, in order, page by page, in a folder holding a copy of
the samples. A block marked ``<!-- illustration -->`` on the line above it (a farm's scheduler,
``blender --background``, your own ``shot.usda``) does not run: each ``usdlayer`` line of it is
parsed by the command line's own parser, each ``blender ... -- ARGS`` line by the add-on's, and
a Python illustration is compiled. ``<!-- output of: COMMAND -->`` above a block says it is what
COMMAND, run earlier on that page, printed: the test compares the two, times and rates aside.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from docs import params_table as docs
from usd_layered_ground.params import SPECS

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PARAMETERS = ROOT / "docs" / "parameters.md"
EDITING = ROOT / "docs" / "editing.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md")), ROOT / "benchmarks" / "README.md",
         ROOT / "samples" / "README.md"]
ILLUSTRATION = "<!-- illustration -->"
OUTPUT = re.compile(r"<!-- output of: (.+?) -->")


@dataclass
class Block:
    page: Path
    line: int  # 1-based line of the opening fence
    lang: str
    text: str
    mark: str  # the HTML comment on the line above the fence, or ""

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks(page: Path) -> list[Block]:
    """The fenced code blocks of a page, indented ones (inside list items) included."""
    found, lines, i = [], page.read_text().splitlines(), 0
    while i < len(lines):
        m = re.match(r"^(\s*)```(\S*)\s*$", lines[i])
        if not m:
            i += 1
            continue
        indent, lang, start = m.group(1), m.group(2), i
        body = []
        i += 1
        while i < len(lines) and lines[i].strip() != "```":
            body.append(lines[i][len(indent):] if lines[i].startswith(indent) else lines[i])
            i += 1
        above = next((lines[j].strip() for j in range(start - 1, -1, -1) if lines[j].strip()), "")
        mark = above if above.startswith("<!--") else ""
        found.append(Block(page, start + 1, lang, "\n".join(body) + "\n", mark))
        i += 1
    return found


def commands(block: Block) -> list[str]:
    """A shell block's commands: continuation lines joined, comments dropped, ``&&`` split."""
    text = block.text.replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        words = shlex.split(line, comments=True)
        if not words:
            continue
        cmd: list[str] = []
        for w in words + ["&&"]:
            if w == "&&":
                out.append(shlex.join(cmd))
                cmd = []
            else:
                cmd.append(w)
    return out


def _mask(text: str) -> str:
    """Times and rates, which the machine decides, and a crate file's exact size (USD's
    writer orders some tables by thread), as ``#``."""
    text = re.sub(r"\d+(\.\d+)? (frames/s|ms/frame|s\b|bytes)", r"# \2", text)
    return text.strip()


def _usdlayer(words: list[str]) -> tuple[int, str]:
    """``usdlayer ARGS`` run in this process (as ``python -m usd_layered_ground`` would),
    returning its exit code and what it printed, stdout then stderr."""
    from usd_layered_ground.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(words)
        except SystemExit as e:  # argparse's --help or a usage error
            code = e.code
    return code, out.getvalue() + err.getvalue()


def run_page(page: Path, where: Path) -> dict[str, str]:
    """Run every block of ``page`` that is not an illustration, in order, in ``where``;
    returns what each command printed."""
    printed: dict[str, str] = {}
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    for b in blocks(page):
        if b.mark == ILLUSTRATION or b.lang not in ("sh", "python"):
            continue
        if b.lang == "python":
            res = subprocess.run([sys.executable, "-c", b.text], cwd=where, env=env,
                                 capture_output=True, text=True)
            assert res.returncode == 0, (b.where, res.stderr[-2000:])
            continue
        for cmd in commands(b):
            words = shlex.split(cmd)
            if words[:2] == ["pip", "install"] or words[:3] == ["python", "-m", "pytest"]:
                continue  # what made this environment; the suite itself
            if words[0] == "usdlayer":
                code, text = _usdlayer(words[1:])
            elif words[0] in ("python", "python3"):
                res = subprocess.run([sys.executable, *words[1:]], cwd=where, env=env,
                                     capture_output=True, text=True)
                code, text = res.returncode, res.stdout + res.stderr
            else:
                pytest.fail(f"{b.where}: {cmd!r} cannot run here; mark the block {ILLUSTRATION}")
            assert code == 0, (b.where, cmd, text)
            printed[cmd] = text
    return printed


def _copy_samples(where: Path) -> None:
    shutil.copytree(ROOT / "samples", where / "samples", ignore=shutil.ignore_patterns("__pycache__"))


@pytest.mark.parametrize("page", [p for p in PAGES if any(
    b.mark != ILLUSTRATION and b.lang in ("sh", "python") for b in blocks(p))],
    ids=lambda p: str(p.relative_to(ROOT)))
def test_every_block_runs_as_written_and_prints_what_the_page_shows(page, tmp_path, monkeypatch):
    _copy_samples(tmp_path)
    monkeypatch.chdir(tmp_path)
    printed = run_page(page, tmp_path)
    shown = [b for b in blocks(page) if OUTPUT.fullmatch(b.mark)]
    for b in shown:
        cmd = OUTPUT.fullmatch(b.mark).group(1)
        assert cmd in printed, f"{b.where}: {cmd!r} is not a command this page runs before it"
        assert _mask(printed[cmd]) == _mask(b.text), (b.where, printed[cmd])


def _refused_by_usdlayer(words: list[str]) -> str:
    """What the command line's own parser says of ``usdlayer WORDS``: "" when it takes them."""
    from usd_layered_ground.cli import build_parser

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            _, extra = build_parser().parse_known_args(words)
        except SystemExit:
            return err.getvalue().strip()
    return f"unrecognized arguments: {extra}" if extra else ""


def _refused_by_the_addon(words: list[str]) -> str:
    """What the add-on's own parser says of ``blender ... -- ARGS``, outside Blender: ""
    when it takes them (it then gets as far as asking for Blender)."""
    from usd_layered_ground.dcc import blender

    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as ended:
        blender._main(words[words.index("--") + 1:])
    said = err.getvalue().strip()
    return "" if ended.value.code == 2 and "give the bake, inside Blender" in said else said


def test_illustrations_use_only_flags_the_real_parsers_accept():
    seen = {"usdlayer": 0, "blender": 0, "python": 0}
    for page in PAGES:
        for b in blocks(page):
            if b.mark != ILLUSTRATION:
                continue
            if b.lang == "python":
                compile(b.text, b.where, "exec")
                seen["python"] += 1
                continue
            for cmd in commands(b):
                words = shlex.split(cmd)
                if words[0] == "usdlayer":
                    assert not _refused_by_usdlayer(words[1:]), (b.where, cmd, _refused_by_usdlayer(words[1:]))
                    seen["usdlayer"] += 1
                elif words[0] == "blender":
                    assert not _refused_by_the_addon(words), (b.where, cmd, _refused_by_the_addon(words))
                    seen["blender"] += 1
    assert all(seen.values()), seen


def test_a_refused_flag_in_an_illustration_would_be_caught():
    """The two parsers this test leans on do refuse what they do not know."""
    assert "--layer" in _refused_by_usdlayer(["bake", "shot.usda", "out.usdc", "--layer", "24"])
    assert "invalid choice" in _refused_by_usdlayer(["bake", "shot.usda", "out.usdc", "--holes", "some"])
    assert "invalid choice" in _refused_by_the_addon(["blender", "--", "out.usdc", "--holes", "some"])
    assert _refused_by_usdlayer(["bake", "shot.usda", "out.usdc", "--layers", "24"]) == ""
    assert _mask("12.8 ms/frame (posing 0.19 s), 79.9 frames/s, 7 bytes") == "# ms/frame (posing # s), # frames/s, # bytes"


def _slug(title: str) -> str:
    """GitHub's anchor for a heading."""
    title = title.strip().lower().replace("`", "")
    return re.sub(r"[^\w\- ]", "", title).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    return {_slug(m.group(1)) for m in re.finditer(r"^#+ (.+)$", text, flags=re.M)}


def test_every_link_and_anchor_resolves():
    checked = 0
    for page in PAGES:
        text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
        for m in re.finditer(r"\]\(([^)\s]+)\)", text):
            target = m.group(1)
            if re.match(r"[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            assert dest.exists(), f"{page.relative_to(ROOT)}: {target}"
            if anchor:
                assert anchor in _anchors(dest), f"{page.relative_to(ROOT)}: {target}"
            checked += 1
    assert checked > 50


def test_the_parameter_table_is_current():
    text = PARAMETERS.read_text()
    assert docs.render(text) == text, f"run: {docs.COMMAND}"
    for s in SPECS:
        assert f"`{s.usd}`" in text


def test_params_table_check_runs_from_the_shell(tmp_path):
    """The documented command, run as a script from another folder."""
    script = Path(docs.__file__).resolve()
    res = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True,
                         cwd=tmp_path)
    assert res.returncode == 0, res.stderr


def test_parameter_precedence_is_stated_on_one_page():
    """The order sources rank in is written once; every other page links to it."""
    stating = [p.relative_to(ROOT) for p in PAGES
               if re.search(r"weakest first", p.read_text())]
    assert stating == [PARAMETERS.relative_to(ROOT)], stating


def test_readme_sets_up_in_two_commands_and_runs_the_suite_as_ci_does():
    text = README.read_text()
    lines = text.splitlines()
    first = lines.index("## Set up") + 1
    last = next(i for i in range(first, len(lines)) if lines[i].startswith("## ")) + 1
    setup = "\n".join(lines[first:last])
    inside = [b for b in blocks(README) if first < b.line < last]
    runnable = [b for b in inside if b.mark != ILLUSTRATION]
    assert [b.lang for b in inside] == ["sh"] * 3 and "venv" in inside[0].text
    assert [commands(b) for b in runnable] == [
        ["pip install .", "usdlayer bake samples/xing.usda xing.usdc --overwrite"],
        ["pip install '.[test]'", "python -m pytest -q"]]
    ci = (ROOT / ".ci" / "run").read_text()
    assert "python3 -m pytest -q\n" in ci and "'.[test]'" in ci
    assert "venv" in setup and "bpy" in setup and "GB" in setup
    assert len(text.splitlines()) < 330


def test_editing_steps_run_twice_and_list_what_the_page_shows(tmp_path, monkeypatch):
    """The re-bake steps are idempotent (the bake again, then its re-bake), and
    ``usdlayer edits`` prints the lines step 3 shows."""
    _copy_samples(tmp_path)
    monkeypatch.chdir(tmp_path)
    text = EDITING.read_text()
    shown = text.split("lists what it\n   changes", 1)[1].split("```text\n", 1)[1].split("   ```", 1)[0]
    shown = [line.strip() for line in shown.strip().splitlines()]
    steps = next(b for b in blocks(EDITING) if "--edits samples/" in b.text)
    for run in range(2):
        for cmd in commands(steps):
            code, out = _usdlayer(shlex.split(cmd)[1:])
            assert code == 0, (run, cmd, out)
            if cmd.startswith("usdlayer edits"):
                assert out.splitlines() == shown, out
    script = next(b for b in blocks(EDITING) if "fill_edits" in b.text and b.lang == "sh")
    bake, fill, listing = commands(script)
    assert _usdlayer(shlex.split(bake)[1:])[0] == 0
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for _ in range(2):  # an edits layer of its own, written anew each time
        res = subprocess.run([sys.executable, *shlex.split(fill)[1:]], cwd=tmp_path, env=env,
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
    code, out = _usdlayer(shlex.split(listing)[1:])
    assert code == 0 and "edits at 1 frame, the first at frame 18" in out, out


def test_fill_edits_replaces_an_existing_edits_layer(tmp_path):
    from pxr import Sdf

    from samples import authoring as A
    from usd_layered_ground.cli import main

    shot = tmp_path / "shot.usda"
    shot.write_bytes((ROOT / "samples" / "ball_revisit.usda").read_bytes())
    out = tmp_path / "out.usdc"
    assert main(["bake", str(shot), str(out), "--cell-size", "0.05", "--layer-count", "3", "--tile-size", "8", "-qq"]) == 0
    edits = tmp_path / "e.usda"
    stale = Sdf.Layer.CreateNew(str(edits))  # held open in this process, with a stray prim
    Sdf.CreatePrimInLayer(stale, "/Stray")
    stale.Save()
    first = A.fill_edits(str(out), str(edits), 18, (-0.25, 0.0), 0.3)
    assert first > 0 and A.fill_edits(str(out), str(edits), 18, (-0.25, 0.0), 0.3) == first
    layer = Sdf.Layer.OpenAsAnonymous(str(edits))
    assert not layer.GetPrimAtPath("/Stray") and list(layer.subLayerPaths) == ["out.usdc"]
