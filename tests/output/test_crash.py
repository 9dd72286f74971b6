"""A kill at any moment, a save included, loses at most the frames since the last
checkpoint (issue 24): a crate save's old tail is journaled beside the partial file
(:mod:`usd_layered_ground.output.journal`) until the save is durable, and the next run
rolls a save cut short back. Each kill is injected at a chosen point inside a save by
the journal's test-only hook (``USDLAYER_TEST_KILL_AT``), in the bake's process, in
its writer process and in region tasks; each resumed bake is the uninterrupted one
bit for bit (``diff --rtol 0 --atol 0``). The random kills are ``.ci/crash_kills.py``'s.
"""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.errors import ResumeError
from usd_layered_ground.params import ParamSources
from usd_layered_ground.output import journal
from usd_layered_ground.output.partial import read_record

from ..conftest import ROOT
from ..helpers import cli, leftovers, one_error_line, shot
from ..baking.test_resume import same

FLAGS = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8"]  # 12 frames, saved at 3, 6, 9 and 12


def _params(folder: Path) -> Path:
    p = folder / "p.toml"
    p.write_text("save_every = 3\n")
    return p


def _bake(args, kill: str | None = None, once: Path | None = None) -> subprocess.CompletedProcess:
    """``usdlayer`` in a subprocess, killed where ``kill`` says (the journal's test hook)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("USDLAYER_TEST_")}
    if kill:
        env["USDLAYER_TEST_KILL_AT"] = kill
    if once:
        env["USDLAYER_TEST_KILL_ONCE"] = str(once)
    return subprocess.run([sys.executable, "-m", "usd_layered_ground.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT, env=env, timeout=120)


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """The uninterrupted bake of the shot, in a folder of its own (the same relative paths)."""
    d = tmp_path_factory.mktemp("ref")
    inp = shot(d / "in.usda")
    code, err = cli("bake", inp, d / "o.usdc", *FLAGS, "-qq", "--params", _params(d))
    assert code == 0, err
    return d / "o.usdc"


def _setup(tmp_path):
    inp = shot(tmp_path / "in.usda")
    return inp, tmp_path / "o.usdc", ["bake", inp, tmp_path / "o.usdc", *FLAGS, "--params", _params(tmp_path), "-qq"]


def _damaged_without_journal(partial: Path) -> bool:
    """Whether the partial file, as the kill left it and read without its journal, is refused."""
    copy = partial.with_name("copy.usdc")
    shutil.copy(partial, copy)
    try:
        read_record(copy)
        return False
    except ResumeError:
        return True
    finally:
        copy.unlink()


# (kill point, the frame the resumed bake starts at, whether the killed save tore the file)
POINTS = [
    ("journal@2", 4, False),      # half the journal written: the save never began
    ("journaled@2", 4, False),    # the journal durable, the save not begun
    ("torn:0.03@2", 4, True),     # a kill a little way into the save
    ("torn:0.5@2", 4, True),      # halfway
    ("torn:0.97@3", 7, True),     # nearly done, the header still the old one
    ("saved@3", 7, False),        # the save done, not yet fsynced
    ("synced@3", 7, False),       # durable, the journal not yet removed: the checkpoint not yet made
    ("torn:0.5@4", 10, True),     # the final save (its resume record dropped)
]


@pytest.mark.parametrize("kill, resumed, torn", POINTS, ids=[p[0] for p in POINTS])
def test_a_kill_inside_a_save_resumes_to_the_uninterrupted_bake(tmp_path, ref, kill, resumed, torn):
    inp, out, args = _setup(tmp_path)
    res = _bake(args, kill)
    assert res.returncode == -signal.SIGKILL, res.stderr
    partial, jpath = tmp_path / "o.partial.usdc", tmp_path / "o.partial.usdc.journal"
    assert not out.exists() and partial.exists() and jpath.exists()
    assert _damaged_without_journal(partial) == torn  # what the journal is there for
    code, err = cli(*args[:-1], "-q", "--resume")
    assert code == 0, err
    assert f"resumed at frame {resumed}, " in err, err
    assert same(out, ref)
    assert leftovers(tmp_path, inp, out, tmp_path / "p.toml") == set()


def test_a_kill_after_the_finished_bake_is_moved_leaves_it_finished(tmp_path, ref):
    inp, out, args = _setup(tmp_path)
    res = _bake(args, "moved")
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert same(out, ref)
    assert {p.name for p in tmp_path.iterdir()} >= {"o.partial.usdc.journal"}
    assert not (tmp_path / "o.partial.usdc").exists()
    # the journal beside no partial file is dropped by the next bake, which writes OUT anew
    code, err = cli(*args, "--overwrite")
    assert code == 0, err
    assert same(out, ref)
    assert leftovers(tmp_path, inp, out, tmp_path / "p.toml") == set()


def test_a_rollback_cut_short_is_done_again(tmp_path, ref):
    inp, out, args = _setup(tmp_path)
    assert _bake(args, "torn:0.5@2").returncode == -signal.SIGKILL
    res = _bake([*args, "--resume"], "restoring")  # killed halfway through putting the tail back
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert (tmp_path / "o.partial.usdc.journal").exists()
    code, err = cli(*args[:-1], "-q", "--resume")
    assert code == 0 and "resumed at frame 4, " in err, err
    assert same(out, ref)


@pytest.mark.parametrize("kill, kept", [("journal@2", 3), ("torn:0.5@2", 3), ("synced@3", 6)])
def test_a_writer_process_killed_inside_a_save_keeps_the_last_checkpoint(tmp_path, ref, kill, kept):
    inp, out, args = _setup(tmp_path)
    res = _bake([*args, "--writer", "process"], kill)
    assert res.returncode == 1, res.stderr
    line = one_error_line(res.stderr)
    assert "the writer process (pid " in line and "exited with signal SIGKILL; the partial bake " in line
    assert line.endswith(f"is kept with frames 1 to {kept}: run the same command again to continue"), line
    assert not (tmp_path / "o.partial.usdc.journal").exists()  # rolled back by the bake, at once
    code, err = cli(*args[:-1], "-q", "--resume", "--writer", "process")
    assert code == 0 and f"resumed at frame {kept + 1}, " in err, err
    assert same(out, ref)


def test_a_journal_that_cannot_be_written_fails_the_save_and_keeps_the_checkpoint(tmp_path, ref, monkeypatch):
    inp, out, args = _setup(tmp_path)
    begin, calls = journal.begin, []

    def full(partial):
        calls.append(partial)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return begin(partial)

    monkeypatch.setattr(journal, "begin", full)
    code, err = cli(*args)
    assert code == 1
    line = one_error_line(err)
    assert f"cannot save @{tmp_path / 'o.partial.usdc'}@: cannot write its journal " in line, line
    assert "No space left on device" in line and "is kept with frames 1 to 3" in line, line
    monkeypatch.undo()
    code, err = cli(*args[:-1], "-q", "--resume")
    assert code == 0 and "resumed at frame 4, " in err, err
    assert same(out, ref)


def test_the_journal_puts_a_torn_file_back_in_chunks_and_ignores_others(tmp_path, ref, monkeypatch):
    f = tmp_path / "x.usdc"
    shutil.copy(ref, f)
    before = f.read_bytes()
    monkeypatch.setattr(journal, "CHUNK", 1000)  # many chunks: memory stays bounded whatever the tail
    head, start, size = journal.crate_tail(f)
    assert size - start > 5000
    assert journal.begin(f)
    with open(f, "r+b") as h:  # a save cut short: new bytes over the tail and past it
        h.seek(start + 100)
        h.write(os.urandom(size - start + 4000))
    assert journal.rollback(f) and f.read_bytes() == before
    assert not journal.journal_path(f).exists()
    # a journal cut short (its save never began) is dropped, the file untouched
    assert journal.begin(f)
    jp = journal.journal_path(f)
    jp.write_bytes(jp.read_bytes()[:-1])
    assert not journal.rollback(f) and not jp.exists() and f.read_bytes() == before
    # one beside another file (the partial replaced since) is dropped unread
    assert journal.begin(f)
    os.replace(shutil.copy(ref, tmp_path / "y.usdc"), f)
    with open(f, "r+b") as h:
        h.seek(start)
        h.write(b"\0" * 64)
    damaged = f.read_bytes()
    assert not journal.rollback(f) and not jp.exists() and f.read_bytes() == damaged


# ----------------------------------------------------------------------
# Region tasks


def _crowd(folder: Path) -> Path:
    from ..regions.test_regions import crowd

    return crowd(folder / "crowd.usda")


def _serial(tmp_path, every: Path) -> Path:
    d = tmp_path / "ref"
    d.mkdir()
    inp = _crowd(d)
    code, err = cli("bake", inp, d / "out.usdc", *FLAGS, "-qq", "--params", every)
    assert code == 0, err
    return d / "out.usdc"


def test_a_region_task_killed_inside_a_save_resumes_and_merges_to_the_serial_bake(tmp_path):
    inp, out, every = _crowd(tmp_path), tmp_path / "out.usdc", _params(tmp_path)
    args = ["bake", inp, out, *FLAGS, "--params", every, "-qq"]
    res = _bake([*args, "--region", "2/2"], "torn:0.5@2")
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert (tmp_path / "out.region2of2.partial.usdc.journal").exists()
    assert _damaged_without_journal(tmp_path / "out.region2of2.partial.usdc")
    for k in (2, 1):
        code, err = cli(*args[:-1], "-q", "--region", f"{k}/2")
        assert code == 0, err
        assert k == 1 or "resumed at frame 4, " in err, err
    code, err = cli("merge", out)
    assert code == 0, err
    assert same(out, _serial(tmp_path, every))
    assert leftovers(tmp_path, inp, out, every, tmp_path / "ref") == set()


def test_a_dask_worker_killed_inside_a_save_is_retried_from_its_checkpoint(tmp_path, monkeypatch):
    pytest.importorskip("dask.distributed")
    inp, out, every = _crowd(tmp_path), tmp_path / "out.usdc", _params(tmp_path)
    once = tmp_path.parent / f"{tmp_path.name}.killed"
    monkeypatch.setenv("USDLAYER_TEST_KILL_AT", "torn:0.5@2")
    monkeypatch.setenv("USDLAYER_TEST_KILL_ONCE", str(once))  # the retried task is not killed again
    code, err = cli("bake", inp, out, *FLAGS, "--params", every, "--workers", "2", "--regions", "3")
    monkeypatch.delenv("USDLAYER_TEST_KILL_AT")
    assert code == 0, err
    assert once.exists()  # a region task was killed
    assert "partial.usdc@ after frame 3, which an earlier run of this bake left" in err, err
    assert same(out, _serial(tmp_path, every))
    assert leftovers(tmp_path, inp, out, every, tmp_path / "ref") == set()
