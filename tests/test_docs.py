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
