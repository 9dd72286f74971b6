"""What a bake writes to stderr: every message on its own line, in a terminal and in a log;
USD's own diagnostics once per kind, with a count."""

from __future__ import annotations

import io
import re
import subprocess
import sys

from usd_layered_ground.commands.console import Console, progress_line

SMALL = ["--cell-size", "0.1", "--layer-count", "3", "--tile-size", "8"]


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_message_during_a_live_bar_starts_on_its_own_line():
    out = _Terminal()
    console = Console(stream=out)
    console.start(10)
    console(3, 10, 3.0)
    console.say("usdlayer: warning: something odd")
    console(4, 10, 4.0)
    console.close()
    text = out.getvalue()
    assert re.search(r"(^|[\r\n])usdlayer: warning: something odd\n", text), repr(text)
    assert "baking" in text  # the bar itself


def test_progress_in_a_log_is_one_parseable_line_and_no_carriage_return():
    out = io.StringIO()
    console = Console(stream=out, every=0.0)
    console.start(4)
    for n in range(1, 5):
        console(n, 4, float(n))
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 4
    pattern = re.compile(r"^usdlayer: progress: frame (\d+)/4 \((\d+)%\), [\d.]+ frames/s, ETA [\d.na]+ s$")
    assert [pattern.match(line).group(1) for line in lines] == ["1", "2", "3", "4"]
    assert progress_line(120, 240, 10.0) == "usdlayer: progress: frame 120/240 (50%), 12.0 frames/s, ETA 10.0 s"


def test_a_frame_longer_than_the_progress_interval_says_it_is_running():
    """A large ground's first frame can take minutes: the log is not silent meanwhile."""
    import time

    out = io.StringIO()
    console = Console(stream=out, every=0.05)
    console.start(24)
    time.sleep(0.3)  # the first frame, still running
    console(1, 24, 1.0)
    console.close()
    lines = out.getvalue().splitlines()
    running = [ln for ln in lines if " running for " in ln]
    assert running and re.match(r"^usdlayer: progress: frame 1/24 running for \d+ s, 0/24 done$", running[0])
    assert "\r" not in out.getvalue()
    n = len(out.getvalue())
    time.sleep(0.15)
    assert len(out.getvalue()) == n  # closed: the ticker is gone


def _run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "usd_layered_ground", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd)


def test_warnings_of_a_bake_start_their_own_lines_in_a_log(sample, tmp_path):
    """--frames 48:48 past the stage's range warns while the bake runs."""
    res = _run("bake", sample("ball_drop"), tmp_path / "o.usdc", *SMALL, "--frames", "30:40",
               "--progress-every", "0.001", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "\r" not in res.stderr
    assert all(line.startswith("usdlayer: ") for line in res.stderr.splitlines()), res.stderr


def test_usd_diagnostics_are_said_once_per_kind_with_a_count(sample, tmp_path):
    """A look layer referencing a MaterialX file usd-core cannot open, four times."""
    sample("ball_drop")  # copied into tmp_path
    (tmp_path / "look.usda").write_text('#usda 1.0\n' + "".join(
        f'def Xform "Look{n}" ( references = @Knight_mat.mtlx@ ) {{}}\n' for n in range(4)))
    (tmp_path / "shot.usda").write_text('#usda 1.0\n(\n    subLayers = [@look.usda@, @ball_drop.usda@]\n'
                                        '    startTimeCode = 1\n    endTimeCode = 36\n    upAxis = "Z"\n    metersPerUnit = 1\n)\n')
    res = _run("bake", "shot.usda", "o.usdc", *SMALL, "-q", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    lines = res.stderr.splitlines()
    usd = [line for line in lines if "Knight_mat.mtlx" in line]
    assert usd == ["usdlayer: warning: USD could not open @Knight_mat.mtlx@ (materials are not needed "
                   "for collision; 3 more like it)"], res.stderr
    assert not any("_ReportErrors" in line or line.startswith("Warning") for line in lines)
    verbose = _run("bake", "shot.usda", "o.usdc", *SMALL, "--overwrite", "-v", cwd=tmp_path)
    assert sum("Could not open asset @Knight_mat.mtlx@" in line for line in verbose.stderr.splitlines()) >= 4


def test_a_command_in_one_thread_gathers_usd_diagnostics_alike_without_usdutils():
    """``Diagnostics(threads=False)`` (``usdlayer info``): USD's warnings and status messages
    in this thread are said as the coalescing delegate has them said, once per kind with a
    count, none left to USD's own printing; pxr.UsdUtils is not imported for it."""
    from pxr import Tf

    if not hasattr(Tf, "DiagnosticTrap"):  # (before usd-core 25.05: the delegate, as every command)
        import pytest

        pytest.skip("this usd-core has no Tf.DiagnosticTrap")
    code = """
import sys
from pxr import Tf
from usd_layered_ground.usd.diagnostics import Diagnostics
got = {}
for threads in (True, False):
    with Diagnostics(threads=threads) as d:
        for n in range(3):
            Tf.Warn(f"layer <{'/A' if n else '/B'}> has {n} odd fields")
        Tf.Status("status said")
        got[threads] = d.lines()
    if not threads:
        print("UsdUtils" if "pxr.UsdUtils" in sys.modules else "no UsdUtils")
print(got[True] == got[False], got[False])
"""
    # the trap's own run first, in a fresh process: nothing imported pxr.UsdUtils before it
    first = subprocess.run([sys.executable, "-c", code.replace("(True, False)", "(False, True)")],
                           capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    assert first.stdout.splitlines()[0] == "no UsdUtils"
    assert first.stdout.splitlines()[1] == ("True ['USD: layer </B> has 0 odd fields (2 more like it)', "
                                            "'USD: status said']"), first.stdout
    assert "Warning" not in first.stderr and "status said" not in first.stderr, first.stderr
