"""What OUT may be, checked before any work: a USD file's name, not the input nor a
file the input composes, in a writable folder, replaceable, and not being baked."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import UsageError, check_replaceable
from .lock import OutputLock

OUTPUT_SUFFIXES = (".usda", ".usdc", ".usd")


def check_output(output: str, *, input: str, overwrite: bool, probe_lock: bool = True) -> None:
    """Refuse outputs that would damage the input or an existing file, or that
    another bake is writing (``probe_lock``)."""
    out = Path(output)
    if out.suffix.lower() not in OUTPUT_SUFFIXES:
        raise UsageError(f"output @{out}@ must end in {', '.join(OUTPUT_SUFFIXES)}")
    if os.path.exists(input) and os.path.abspath(out) == os.path.abspath(input) or (
            out.exists() and os.path.exists(input) and os.path.samefile(out, input)):
        raise UsageError(f"output @{out}@ is the input; the input is never overwritten: give "
                         f"another OUT")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"output folder @{parent}@ does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"output folder @{parent}@ is not writable")
    check_replaceable(out, overwrite=overwrite)
    if probe_lock:
        OutputLock(out).probe()


def check_not_composed(output: str, *, input: str, composed: list[str]) -> None:
    """Refuse an OUT that is one of the files the input stage composes (``composed``, real
    paths): its sublayers, references, payloads and clips. (A re-bake's edits layer, not its
    input, sublayers OUT.)"""
    out = Path(output)
    if not out.exists():
        return
    for path in composed:
        if os.path.exists(path) and os.path.samefile(out, path):
            if os.path.exists(input) and os.path.samefile(path, input):
                return  # check_output's message
            raise UsageError(f"output @{out}@ is the layer @{path}@ that the input @{input}@ composes "
                             f"(a sublayer, reference, payload or clip); a bake never overwrites its "
                             f"input's files: give another OUT")
