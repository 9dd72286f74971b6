"""The writer process (``--writer``, :mod:`usd_layered_ground.output.writer_proc`): a
second process authors and saves while the bake computes. It gives the same file as
the bake writing in-process, keeps every fault guarantee (disk full, SIGKILL of either
process, SIGINT, the lock, nothing outside OUT), and where no child can be spawned the
bake writes in-process, with the same output.
"""

from __future__ import annotations

import multiprocessing
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import warnings

import pytest

from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.errors import UsageError
from usd_layered_ground.params import ParamSources
from usd_layered_ground.output import writer_proc
from usd_layered_ground.output.partial import read_record

from ..conftest import ROOT, SAMPLES
from ..helpers import DRIVER, FAST, cli, leftovers, one_error_line, run, shot
from ..baking.test_resume import same

FLAGS = ["--cell-size", "0.05", "--layer-count", "5", "--tile-size", "8", "-qq"]


def _params(tmp_path, every=4):
    p = tmp_path / "p.toml"
    p.write_text(f"save_every = {every}\n")
    return p


def _sample(tmp_path, name="ball_tunnel"):
    inp = tmp_path / "in.usda"
    shutil.copy(SAMPLES / f"{name}.usda", inp)
    return inp


def _request(inp, out, writer, **params):
    p = {"cell_size": 0.05, "layer_count": 5, "tile_size": 8, "save_every": 5, **params}
    return BakeRequest(str(inp), str(out), ParamSources(above=[("test", p)]), stage_params=False,
                       overwrite=True, writer=writer)


@pytest.fixture
def spawned(monkeypatch):
    """The pids of the writer processes the bakes of this test spawn."""
    pids = []
    init = writer_proc.WriterProcess.__init__

    def spy(self):
        init(self)
        pids.append(self.pid)

    monkeypatch.setattr(writer_proc.WriterProcess, "__init__", spy)
    return pids


def _reference(tmp_path, inp, *flags):
    folder = tmp_path / "ref"
    folder.mkdir(exist_ok=True)
    shutil.copy(inp, folder / inp.name)
    code, err = cli("bake", folder / inp.name, folder / "o.usdc", *flags, "--writer", "inline")
    assert code == 0, err
    return folder / "o.usdc"


def _gone(pid: int, within: float = 10.0) -> bool:
    """Whether process ``pid`` has exited within ``within`` seconds (a zombie not yet reaped has)."""
    end = time.monotonic() + within
    while time.monotonic() < end:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except (FileNotFoundError, ProcessLookupError):
            return True
        time.sleep(0.02)
    return False


def _start(args, env, **kw) -> tuple[subprocess.Popen, int]:
    """The fault driver with ``--writer process``, once ready: (its process, its writer's pid)."""
    proc = subprocess.Popen([sys.executable, str(DRIVER), *map(str, args), "--writer", "process"], cwd=ROOT,
                            text=True, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            env={**os.environ, **env}, **kw)
    line = proc.stderr.readline()
    m = re.fullmatch(r"driver: ready \(writer pid (\d+)\)\n", line)
    assert m, line + proc.stderr.read()
    return proc, int(m.group(1))


# ----------------------------------------------------------------------
# The same file


@pytest.mark.parametrize("name, params", [("ball_tunnel", {}), ("ball_revisit", {"holes": "both"}),
                                          ("ball_drop", {"refine": 2})])
def test_the_process_and_the_inline_writer_give_the_same_bake(tmp_path, spawned, name, params):
    # holes, normals and points; held keys after gaps (ball_revisit); checkpoints every 5 frames
    inp = _sample(tmp_path, name)
    Baker(_request(inp, tmp_path / "inline.usdc", "inline", **params)).run()
    assert spawned == []
    report = Baker(_request(inp, tmp_path / "process.usdc", "process", **params)).run()
    assert len(spawned) == 1 and _gone(spawned[0])
    assert same(tmp_path / "inline.usdc", tmp_path / "process.usdc")
    assert report.samples_written > 0
    assert leftovers(tmp_path, inp, tmp_path / "inline.usdc", tmp_path / "process.usdc") == set()


def test_a_bake_writes_in_process_unless_asked_for_a_writer_process(tmp_path, spawned):
    assert writer_proc.choose("process") and not writer_proc.choose("inline")
    inp = _sample(tmp_path)
    req = _request(inp, tmp_path / "o.usdc", "inline")
    assert BakeRequest(req.input, req.output).writer == "inline"  # the default
    Baker(req).run()
    assert spawned == []
    with pytest.raises(UsageError, match="writer 'thread' is none of inline, process"):
        Baker(_request(inp, tmp_path / "o.usdc", "thread"))
    import usd_layered_ground as lg  # the API's keyword

    lg.bake(inp, tmp_path / "api.usdc", writer="process", cell_size=0.05, layer_count=5, tile_size=8, save_every=5)
    assert len(spawned) == 1
    assert same(tmp_path / "o.usdc", tmp_path / "api.usdc")


# ----------------------------------------------------------------------
# Faults


def test_disk_full_in_the_writer_process_keeps_the_partial_at_its_checkpoint(tmp_path):
    inp = shot(tmp_path / "in.usda")  # as test_faults' in-process case
    out = tmp_path / "o.usdc"
    out.write_text("the previous bake")
    flags = [*FAST, "--params", _params(tmp_path, 3)]
    res = run("bake", inp, out, *flags, "--overwrite", "--writer", "process",
              env={"DRIVER_AT": "checkpoint:1", "DRIVER_DO": "fsize"})
    assert res.returncode == 1, res.stderr
    line = one_error_line(re.sub(r"driver: ready \(writer pid \d+\)\n", "", res.stderr))
    assert f"cannot save @{tmp_path / 'o.partial.usdc'}@: " in line and "File too large" in line
    assert "is kept with frames 1 to 3: run the same command again" in line
    assert out.read_text() == "the previous bake"
    assert read_record(tmp_path / "o.partial.usdc")["next"] == 3
    assert leftovers(tmp_path, inp, out, tmp_path / "p.toml") == {"o.partial.usdc"}
    code, err = cli("bake", inp, out, *flags, "--overwrite", "--writer", "process")
    assert code == 0, err
    assert same(out, _reference(tmp_path, inp, *flags))
    assert leftovers(tmp_path, inp, out, tmp_path / "p.toml", tmp_path / "ref") == set()


def test_sigkill_of_the_bake_leaves_a_resumable_partial_and_the_writer_exits(tmp_path):
    inp = _sample(tmp_path)
    out = tmp_path / "o.usdc"
    flags = [*FLAGS, "--params", _params(tmp_path, 5)]
    proc, writer = _start(["bake", inp, out, *flags], {"DRIVER_AT": "frame:23", "DRIVER_DO": "hang"})
    proc.kill()
    assert proc.wait(30) == -signal.SIGKILL
    assert _gone(writer)  # it saw the socket close, and saved nothing more
    partial = tmp_path / "o.partial.usdc"
    assert not out.exists() and read_record(partial)["next"] == 20
    code, err = cli("bake", inp, out, *flags, "--resume", "--writer", "process")
    assert code == 0, err
    assert same(out, _reference(tmp_path, inp, *flags))
    assert leftovers(tmp_path, inp, out, tmp_path / "p.toml", tmp_path / "ref") == set()


def test_a_writer_process_that_dies_takes_the_bake_down_with_one_line(tmp_path):
    inp = _sample(tmp_path)
    out = tmp_path / "o.usdc"
    flags = [*FLAGS, "--params", _params(tmp_path, 3)]
    proc, writer = _start(["bake", inp, out, *flags], {"DRIVER_AT": "frame:7", "DRIVER_DO": "sleep:0.2"})
    os.kill(writer, signal.SIGKILL)
    err = proc.stderr.read()
    assert proc.wait(30) == 1, err
    line = one_error_line(err)
    assert line.startswith(f"usdlayer: error: the writer process (pid {writer}) exited with signal SIGKILL; "
                           f"the partial bake @{tmp_path / 'o.partial.usdc'}@ is kept with frames 1 to 6: "
                           f"run the same command again"), line
    assert not out.exists() and not (tmp_path / "o.usdc.lock").exists()
    code, err = cli("bake", inp, out, *flags, "--writer", "process")
    assert code == 0, err
    assert same(out, _reference(tmp_path, inp, *flags))


def test_ctrl_c_to_the_process_group_stops_after_the_frame_resumably(tmp_path):
    inp = _sample(tmp_path)
    out = tmp_path / "o.usdc"
    flags = [*FLAGS, "--params", _params(tmp_path, 4)]
    # in a session of its own: the signal goes to its whole process group, as a terminal's
    proc, writer = _start(["bake", inp, out, *flags], {"DRIVER_AT": "frame:5", "DRIVER_DO": "sleep:0.2"},
                          start_new_session=True)
    os.killpg(proc.pid, signal.SIGINT)
    err = proc.stderr.read()
    assert proc.wait(30) == 130, err
    assert "usdlayer: stopped by SIGINT; the partial bake" in err and "is kept with frames 1 to " in err
    assert _gone(writer)
    assert read_record(tmp_path / "o.partial.usdc")["next"] >= 5
    code, err = cli("bake", inp, out, *flags, "--resume", "--writer", "process")
    assert code == 0, err
    assert same(out, _reference(tmp_path, inp, *flags))
    assert leftovers(tmp_path, inp, out, tmp_path / "p.toml", tmp_path / "ref") == set()


# ----------------------------------------------------------------------
# Where no child can be spawned: in-process, the same output


def _bake_in_a_daemon(inp: str, out: str) -> None:
    from usd_layered_ground.output import writer_proc as wp

    assert multiprocessing.current_process().daemon and wp.inline_reason() is not None
    Baker(_request(inp, out, "process")).run()


def test_a_daemonic_process_writes_in_process(tmp_path):
    inp = _sample(tmp_path)
    Baker(_request(inp, tmp_path / "inline.usdc", "inline")).run()
    p = multiprocessing.get_context("spawn").Process(target=_bake_in_a_daemon, daemon=True,
                                                     args=(str(inp), str(tmp_path / "daemon.usdc")))
    p.start()
    p.join(120)
    assert p.exitcode == 0
    assert same(tmp_path / "inline.usdc", tmp_path / "daemon.usdc")


@pytest.mark.parametrize("how", ["dcc", "daemonic", "spawn fails", "writer cannot start"])
def test_where_no_writer_process_can_start_the_bake_writes_in_process(tmp_path, monkeypatch, spawned, how):
    inp = _sample(tmp_path)
    Baker(_request(inp, tmp_path / "inline.usdc", "inline")).run()
    if how == "dcc":
        monkeypatch.setattr(writer_proc.sys, "executable", "/opt/autodesk/maya/bin/maya.bin")
        assert "is not a Python" in writer_proc.inline_reason()
    elif how == "daemonic":
        monkeypatch.setattr(writer_proc.multiprocessing, "current_process", lambda: type("P", (), {"daemon": True}))
        assert "daemonic" in writer_proc.inline_reason()
    elif how == "spawn fails":
        def refuse(*a, **kw):
            raise OSError(12, "Cannot allocate memory")

        monkeypatch.setattr(writer_proc.subprocess, "Popen", refuse)
    else:  # a Python that cannot import the writer's module: it exits at once
        monkeypatch.setattr(writer_proc, "__name__", "no_such_package.writer_proc")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        baker = Baker(_request(inp, tmp_path / "fallback.usdc", "process"))
        if how == "writer cannot start":
            assert len(spawned) == 1 and _gone(spawned[0])  # it has exited before the lock is taken
        baker.run()
    assert [str(w.message) for w in seen if w.category is not ResourceWarning] == []  # no error, no warning
    assert spawned == [] or how == "writer cannot start"
    assert same(tmp_path / "inline.usdc", tmp_path / "fallback.usdc")


def test_a_baker_never_run_lets_its_writer_process_go(tmp_path, spawned):
    import gc

    baker = Baker(_request(_sample(tmp_path), tmp_path / "o.usdc", "process"))
    assert len(spawned) == 1  # spawned with the Baker: its start overlaps the input's reading
    del baker
    gc.collect()
    assert _gone(spawned[0])
    assert leftovers(tmp_path, tmp_path / "in.usda") == set()
