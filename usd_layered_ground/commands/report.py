"""The ``--report`` JSON of a bake: its schema, written once, streamed frame by frame.

Schema version 1::

    {"schema_version": 1,
     "output": "out.usdc", "colliders": ["/World/Ball"],
     "units": {"meters_per_unit": 0.01, "length": "cm", "volume": "cm³"},
     "grid": {"nu", "nv", "du", "dv", "layers", "spacing"},
     "totals": {"frames", "carved_faces", "carved_volume", "displaced_volume", "samples_written"},
     "seconds": {"posing", "skinning", "collision", "rules", "writing"},
     "frames": [{"time", "carved_faces_new", "carved_faces_total", "carved_volume_new",
                 "carved_volume_total", "displaced_volume_total", "cases", "substeps",
                 "inside_queries"}, ...]}

A key ending in ``_new`` is what that frame added; one ending in ``_total`` is
the running total after it. ``seconds.skinning`` is the part of ``posing``
spent skinning UsdSkel meshes. Lengths are in the stage's unit and volumes in
its cube (``units``, from ``metersPerUnit``). ``cases`` maps each collider to
its motion case at the frame (``downward``, ``angled``, ``lateral``,
``upward``, ``none``); ``substeps`` to the samples it was taken at (1: no
sub-steps); ``inside_queries`` to the inside tests it cost (0: a still
collider whose result is already in the ground).
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

from ..baker import BakeReport
from ..errors import UsageError, WriteError
from ..params.lengths import unit_names
from ..usdio.partial import lock_path, partial_path

SCHEMA_VERSION = 1

def check_report_path(path: str, *, input: str, output: str) -> None:
    """Refuse, before any work, a report path that would replace the input,
    OUT, its partial file or lock, or that lies in a folder the bake cannot write."""
    report = Path(path)
    out = Path(output)
    for what, other in (("the input", Path(input)), ("OUT", out), ("OUT's partial file", partial_path(out)),
                        ("OUT's lock", lock_path(out))):
        if os.path.abspath(report) == os.path.abspath(other) or (
                report.exists() and other.exists() and os.path.samefile(report, other)):
            raise UsageError(f"--report @{path}@ is {what}; give the report a file of its own")
    parent = report.parent if str(report.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"--report @{path}@: its folder @{parent}@ does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"--report @{path}@: its folder @{parent}@ is not writable")
    if report.is_dir():
        raise UsageError(f"--report @{path}@ is a directory")


def write_report(path: str, report: BakeReport) -> None:
    """Write the JSON report, streaming the frames: a long bake's list is never built in RAM."""
    length, volume = unit_names(report.meters_per_unit)
    g = report.grid
    head = {
        "schema_version": SCHEMA_VERSION,
        "output": report.output, "colliders": report.colliders,
        "units": {"meters_per_unit": report.meters_per_unit, "length": length, "volume": volume},
        "grid": {"nu": g.nu, "nv": g.nv, "du": g.du, "dv": g.dv, "layers": g.layers,
                 "spacing": g.spacing},
        "totals": {"frames": len(report.frames), "carved_faces": report.carved_faces,
                   "carved_volume": report.carved_volume,
                   "displaced_volume": report.displaced_volume,
                   "samples_written": report.samples_written},
        "seconds": report.seconds,
    }
    tmp = f"{path}.tmp"
    try:
        _write(tmp, head, report)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise WriteError(f"cannot write the report @{path}@: {exc.strerror or exc}") from None


def _write(tmp: str, head: dict, report: BakeReport) -> None:
    faces = volume_total = 0.0
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(json.dumps(head, indent=1, ensure_ascii=False)[:-2] + ',\n "frames": [')
        for n, f in enumerate(report.frames):
            faces += f.carved_faces_new
            volume_total += f.carved_volume_new
            fh.write(("," if n else "") + "\n  " + json.dumps(
                {"time": f.time, "carved_faces_new": f.carved_faces_new, "carved_faces_total": int(faces),
                 "carved_volume_new": f.carved_volume_new, "carved_volume_total": volume_total,
                 "displaced_volume_total": f.displaced_volume_total, "cases": f.cases,
                 "substeps": {k: len(v) for k, v in f.sample_times.items()},
                 "inside_queries": f.inside_queries}))
        fh.write("\n ]\n}\n")
