"""README's parameter table is generated from the parameter model and kept current."""

import subprocess
import sys
from pathlib import Path

from docs import params_table as docs
from usd_layered_ground.params import SPECS

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_parameter_table_is_current():
    text = README.read_text()
    assert docs.render(text) == text, f"run: {docs.COMMAND}"
    for s in SPECS:
        assert f"`{s.usd}`" in text


def test_readme_gives_exactly_two_setup_commands():
    text = README.read_text()
    setup = text.split("## Set up", 1)[1].split("\n## ", 1)[0]
    blocks = setup.split("```sh")[1:]
    assert len(blocks) == 2
    assert "usdlayer bake samples/" in blocks[0] and "pytest" in blocks[1]
    assert "pytest" in (Path(__file__).resolve().parents[1] / ".ci" / "run").read_text()


def test_params_table_check_runs_from_the_shell(tmp_path):
    """The documented command, run as a script from another folder."""
    script = Path(docs.__file__).resolve()
    res = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True,
                         cwd=tmp_path)
    assert res.returncode == 0, res.stderr


def _section(text: str, title: str) -> str:
    return text.split(f"## {title}", 1)[1].split("\n## ", 1)[0]


def _usdlayer(line: str, cwd, env) -> subprocess.CompletedProcess:
    import shlex

    words = shlex.split(line)
    assert words[0] == "usdlayer", line
    return subprocess.run([sys.executable, "-m", "usd_layered_ground", *words[1:]], cwd=cwd, env=env,
                          capture_output=True, text=True)


def test_readme_editing_steps_run_as_written_and_print_what_it_shows(tmp_path):
    """The section's commands, run literally (twice) in a copy of the samples: each exits 0,
    `usdlayer edits` prints the lines step 3 shows, and the fill_edits call works twice."""
    import os
    import shutil

    root = README.parent
    text = _section(README.read_text(), "Editing a frame and re-baking")
    steps = text.split("On the sample", 1)[1].split("```sh\n", 1)[1].split("```", 1)[0].strip().splitlines()
    shown = text.split("lists what it\n   changes", 1)[1].split("```\n", 1)[1].split("   ```", 1)[0]
    shown = [line.strip() for line in shown.strip().splitlines()]
    call = text.split("python -c '", 1)[1].split("'\n", 1)[0]
    shutil.copytree(root / "samples", tmp_path / "samples")
    env = dict(os.environ, PYTHONPATH=str(root))
    for run in range(2):
        for line in steps:
            res = _usdlayer(line, tmp_path, env)
            assert res.returncode == 0, (run, line, res.stderr)
            if line.startswith("usdlayer edits"):
                assert res.stdout.splitlines() == shown, res.stdout
    assert _usdlayer(steps[0], tmp_path, env).returncode == 0  # the bake, before its re-bake
    for _ in range(2):  # an edits layer of its own, written anew each time
        res = subprocess.run([sys.executable, "-c", call], cwd=tmp_path, env=env, capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
    res = _usdlayer("usdlayer edits samples/ball_revisit.usdc samples/my_edits.usda", tmp_path, env)
    assert res.returncode == 0 and "edits at 1 frame, the first at frame 18" in res.stdout, res


def test_fill_edits_replaces_an_existing_edits_layer(tmp_path):
    from pxr import Sdf

    from samples import authoring as A
    from usd_layered_ground.cli import main

    shot = tmp_path / "shot.usda"
    shot.write_bytes((README.parent / "samples" / "ball_revisit.usda").read_bytes())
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
