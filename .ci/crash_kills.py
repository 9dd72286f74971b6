#!/usr/bin/env python3
"""Random kills of a bake, each resumed and compared bit for bit (issue 24). Not in the
fast suite (it takes minutes); run it on purpose::

    python3 .ci/crash_kills.py [--kills 50] [--seed 24] [--writer inline|process] [--code DIR] [--keep DIR]

A modest shot (``samples/ball_tunnel.usda``: 100 x 100 faces, 8 layers, 72 frames, a
checkpoint after every frame, so that saves are a good part of the bake's time) is
baked uninterrupted twice: the shorter time from its partial file's creation to its
end is its *span*. Then, ``--kills`` times, the same bake is started in a process
group of its own and, once its partial file exists, sent SIGKILL (the whole group,
and the writer process, which runs in a session of its own, at the same moment)
after a random delay, uniform over the span; the same command is run again (a
farm's retry, ``--overwrite`` included), and its OUT compared with the
uninterrupted one by ``usdlayer diff --rtol 0 --atol 0``. A trial passes when that run exits 0, refuses
no partial file, and its OUT is identical.

Each kill is classed by what it left: ``in a save`` (a journal beside the partial
file: killed between the journal's start and its removal; ``torn`` when the partial
file alone, without the journal, would have been refused as damaged), ``between
saves``, ``before the first checkpoint`` (no resume record yet) or ``after the
bake finished``. The code before the journal leaves no journal: there a torn
partial file is classed ``between saves (torn)``.
``--code DIR`` runs another checkout's code (e.g. the one before the journal) the
same way. Exits 1 unless every trial passes.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLAGS = ["--cell-size", "0.02", "--layer-count", "8", "--tile-size", "16", "-qq", "--overwrite"]


def children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return out


def run(code: Path, args: list, cwd: Path, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(code))
    return subprocess.run([sys.executable, "-m", "usd_layered_ground", *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=str(cwd), **kw)


def start(code: Path, cmd: list, cwd: Path) -> tuple[subprocess.Popen, float]:
    """Start the bake in a process group of its own; returns once its partial file exists
    (or it has ended): the process and that moment."""
    env = dict(os.environ, PYTHONPATH=str(code))
    proc = subprocess.Popen([sys.executable, "-m", "usd_layered_ground", *map(str, cmd)], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    partial = cwd / "o.partial.usdc"
    while not partial.exists() and proc.poll() is None:
        time.sleep(0.002)
    return proc, time.perf_counter()


def alone(code: Path, partial: Path) -> str:
    """What the partial file holds read alone, without its journal: "missing", "none" (no
    resume record yet), "record", or "damaged" (refused)."""
    if not partial.exists():
        return "missing"
    copy = partial.with_name("alone.usdc")
    shutil.copy(partial, copy)
    probe = ("import sys; from usd_layered_ground.output.partial import read_record\n"
             "try:\n sys.exit(4 if read_record(sys.argv[1]) is None else 0)\nexcept Exception:\n sys.exit(3)")
    env = dict(os.environ, PYTHONPATH=str(code))
    res = subprocess.run([sys.executable, "-c", probe, str(copy)], env=env, capture_output=True)
    copy.unlink()
    return {0: "record", 3: "damaged", 4: "none"}.get(res.returncode, f"probe exit {res.returncode}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=50)
    ap.add_argument("--seed", type=int, default=24)
    ap.add_argument("--writer", choices=("inline", "process"), default="inline")
    ap.add_argument("--code", type=Path, default=ROOT, help="the checkout whose code bakes (default: this one)")
    ap.add_argument("--keep", type=Path, help="keep the work folder here")
    a = ap.parse_args()
    code = a.code.resolve()
    rng = random.Random(a.seed)
    work = Path(tempfile.mkdtemp(prefix="crash_kills-")) if a.keep is None else a.keep
    work.mkdir(parents=True, exist_ok=True)
    params = work / "p.toml"
    params.write_text("save_every = 1\n")
    shutil.copy(ROOT / "samples" / "ball_tunnel.usda", work / "in.usda")
    ref_dir = work / "ref"
    ref_dir.mkdir(exist_ok=True)
    shutil.copy(work / "in.usda", ref_dir / "in.usda")
    shutil.copy(params, ref_dir / "p.toml")
    cmd = ["bake", "in.usda", "o.usdc", *FLAGS, "--params", "p.toml", "--writer", a.writer]
    span = None
    for _ in range(2):  # (the shorter of two: the first may read cold files)
        proc, began = start(code, cmd, ref_dir)
        if proc.wait():
            print(f"the uninterrupted bake failed (exit {proc.returncode})", file=sys.stderr)
            return 2
        span = min(span or 1e9, time.perf_counter() - began)
    ref = ref_dir / "o.usdc"
    print(f"uninterrupted bake: {span:.2f} s from its partial file's start to its end ({ref.stat().st_size / 2**20:.1f} MiB); code {code}; "
          f"--writer {a.writer}; {a.kills} kills, seed {a.seed}", flush=True)
    trials = []
    for i in range(a.kills):
        d = work / f"t{i:02d}"
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir()
        shutil.copy(work / "in.usda", d / "in.usda")
        shutil.copy(params, d / "p.toml")
        delay = rng.uniform(0.0, span)
        proc, _ = start(code, cmd, d)
        time.sleep(delay)
        writers = children(proc.pid)  # the writer process: a session of its own
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        for w in writers:
            try:
                os.kill(w, signal.SIGKILL)
            except ProcessLookupError:
                pass
        code_ = proc.wait()
        partial, jpath = d / "o.partial.usdc", d / "o.partial.usdc.journal"
        held = alone(code, partial)
        if code_ == 0 or (d / "o.usdc").exists():
            phase = "after the bake finished"
        elif jpath.exists():
            phase = "in a save"
        elif held in ("missing", "none"):
            phase = "before the first checkpoint"
        else:
            phase = "between saves"
        torn = held == "damaged"
        again = run(code, cmd, d, timeout=600)
        diff = run(code, ["diff", d / "o.usdc", ref, "--rtol", "0", "--atol", "0"], d, timeout=600) \
            if again.returncode == 0 else None
        refused = "damaged" in again.stderr
        ok = again.returncode == 0 and not refused and diff is not None and diff.returncode == 0
        trials.append({"trial": i, "delay_s": round(delay, 3), "exit": code_, "phase": phase, "torn": torn,
                       "rerun_exit": again.returncode, "refused_damaged": refused,
                       "identical": diff is not None and diff.returncode == 0, "ok": ok,
                       "stderr": again.stderr.strip()[-300:]})
        print(f"{i:2d}: kill at {delay:5.2f} s, {phase}{' (torn)' if torn else ''}: "
              f"{'pass' if ok else 'FAIL ' + again.stderr.strip()[-200:]}", flush=True)
        if ok and a.keep is None:
            shutil.rmtree(d, ignore_errors=True)
    passed = sum(t["ok"] for t in trials)
    phases = {}
    for t in trials:
        phases[t["phase"]] = phases.get(t["phase"], 0) + 1
    summary = {"passed": passed, "kills": len(trials), "refused_damaged": sum(t["refused_damaged"] for t in trials),
               "torn": sum(t["torn"] for t in trials), "phases": phases, "writer": a.writer,
               "uninterrupted_s": span, "code": str(code)}
    print(json.dumps(summary))
    (work / "crash_kills.json").write_text(json.dumps({"summary": summary, "trials": trials}, indent=1))
    if a.keep is None and passed == len(trials):
        shutil.rmtree(work, ignore_errors=True)
    return 0 if passed == len(trials) else 1


if __name__ == "__main__":
    sys.exit(main())
