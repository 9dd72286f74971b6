"""The ``--report`` JSON of a bake: its schema, written once, streamed frame by frame.

Schema version 4 (version 1 had no ``refilled_*`` and ``settled_*`` keys, version 2 no
``accumulated_*`` ones, version 3 no ``lower_points_samples``)::

    {"schema_version": 4,
     "output": "out.usdc", "colliders": ["/World/Ball"],
     "units": {"meters_per_unit": 0.01, "length": "cm", "volume": "cm³"},
     "grid": {"nu", "nv", "du", "dv", "layers", "spacing"},
     "totals": {"frames", "carved_faces", "carved_volume", "displaced_volume", "refilled_volume",
                "settled_volume", "accumulated_volume", "samples_written",
                "lower_points_samples" (an outline 'contour' bake's alone)},
     "seconds": {"posing", "skinning", "collision", "rules", "writing"},
     "frames": [{"time", "carved_faces_new", "carved_faces_total", "carved_volume_new",
                 "carved_volume_total", "displaced_volume_total", "refilled_volume_new",
                 "settled_volume_new", "accumulated_volume_new", "cases", "substeps",
                 "inside_queries"}, ...]}

``refilled_volume_new`` is carved volume a collider's rise refilled (``refill``),
``settled_volume_new`` the volume settling moved from walls and roofs into holes
(``settleRate``); settling moves matter without making or losing any.
``accumulated_volume_new`` is what fresh matter added (``accumulationRate``):
the cells it filled, plus its change of the volume above rest (negative where
a rim settles; ``displaced_volume_total`` holds that change too). Per frame,
the volume the ground holds (its opaque cells and the top layer's rise)
changes by ``refilled_volume_new - carved_volume_new`` plus the change of
``displaced_volume_total``, plus the cells fresh matter filled.

A region bake (``--region K/N``) writes its report beside its region file as
well (:func:`region_report_path`), with ``"region": {"k", "n", "plan",
"resumed_at", "collider_order"}``; :func:`merge_reports` puts the N of a split
together into the report of the whole bake: every count and per-collider entry
as the serial bake's, volumes summed over regions (equal to the serial bake's
but for float64 rounding), seconds summed over the tasks.

A run that continued a stopped bake (``--resume``) lists its own frames and
seconds, and says so in ``"resumed": {"first_frame", "frames_before",
"frames_this_run", "carved_faces_this_run", "carved_volume_this_run"}``; its
``totals`` and running ``_total`` keys are the whole bake's (the running
totals its checkpoint restored, :attr:`.baker.BakeReport.earlier`).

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

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from ..core.grid import Grid
from ..errors import UsageError, WriteError
from ..files import atomic_write
from ..output.partial import lock_path, partial_path
from ..params.lengths import unit_names
from .spool import FrameLog

SCHEMA_VERSION = 4


@dataclass
class BakeReport:
    output: str
    grid: Grid
    frames: FrameLog = field(default_factory=FrameLog)
    #: posing: reading every collider's pose from USD; skinning: the part of
    #: posing spent skinning UsdSkel meshes (usd-core's skinning and the skinned
    #: points into the mesh's frame); collision: the inside tests and carving;
    #: rules; writing: authoring and saving
    seconds: dict[str, float] = field(default_factory=lambda: {"posing": 0.0, "skinning": 0.0, "collision": 0.0,
                                                                "rules": 0.0, "writing": 0.0})
    samples_written: int = 0
    #: of them, the lower layers' points samples of an outline 'contour' bake; None for others
    lower_points_samples: int | None = None
    colliders: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    #: index of the first frame this run baked (0, or where --resume continued)
    resumed_at: int = 0
    #: a resumed bake's totals over the frames before ``resumed_at`` (the restored running
    #: totals: frames, carved_faces, carved_volume, refilled_volume, settled_volume,
    #: accumulated_volume); None otherwise
    earlier: dict | None = None
    #: the stage's metersPerUnit: lengths are in stage units, volumes in stage units cubed
    meters_per_unit: float = 1.0
    #: a re-bake's edits (:class:`.edits_layer.EditSet`), None for a bake
    edits: object | None = None

    @property
    def carved_volume(self) -> float:
        """Total volume carved: carved faces x face area x layer spacing."""
        return self.frames.carved_volume

    @property
    def carved_faces(self) -> int:
        """Faces carved by this run, all layers."""
        return self.frames.carved_faces

    @property
    def displaced_volume(self) -> float:
        """Volume above the rest surface at the last frame."""
        return self.frames[-1].displaced_volume_total if self.frames else 0.0



def check_report_path(path: str, *, input: str | None, output: str) -> None:
    """Refuse, before any work, a report path that would replace the input,
    OUT, its partial file or lock, or that lies in a folder the bake cannot write."""
    report = Path(path)
    out = Path(output)
    if report.suffix.lower() in (".usd", ".usda", ".usdc", ".usdz"):
        raise UsageError(f"--report @{path}@ names a USD file; the report is JSON: give it a name of "
                         f"its own, such as @{report.with_suffix('.json').name}@")
    others = [("OUT", out), ("OUT's partial file", partial_path(out)), ("OUT's lock", lock_path(out))]
    for what, other in ([("the input", Path(input))] if input is not None else []) + others:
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


def region_report_path(region_file: str | os.PathLike) -> Path:
    """Where a region bake's report goes: beside its region file (``out.region2of4.usdc.report.json``)."""
    p = Path(region_file)
    return p.with_name(p.name + ".report.json")


def write_region_report(baker, report: BakeReport) -> Path:
    """Write a region bake's report beside its region file (:func:`region_report_path`)."""
    rec = baker.region_record
    path = region_report_path(baker.request.output)
    write_report(str(path), report, region={"k": rec["k"], "n": rec["n"], "plan": rec["plan"],
                                            "collider_order": baker.collider_order})
    return path


def write_report(path: str, report: BakeReport, region: dict | None = None) -> None:
    """Write the JSON report, streaming the frames: a long bake's list is never built in RAM."""
    length, volume = unit_names(report.meters_per_unit)
    g = report.grid
    e = dict(report.earlier or {})  # a resumed bake: the frames before this run's
    if e:  # summed on in the order an uninterrupted bake sums them, so they are its to the bit
        keys = {"carved_volume": "carved_volume_new", "refilled_volume": "refilled_volume_new",
                "settled_volume": "settled_volume_new", "accumulated_volume": "accumulated_volume_new"}
        for f in report.frames:
            for key, new in keys.items():
                e[key] = None if e[key] is None else e[key] + getattr(f, new)
        e.update(frames=e["frames"] + len(report.frames), carved_faces=e["carved_faces"] + report.carved_faces)

    def whole(key: str, this_run):
        return e[key] if e else this_run

    head = {
        "schema_version": SCHEMA_VERSION,
        "output": report.output, "colliders": report.colliders,
        "units": {"meters_per_unit": report.meters_per_unit, "length": length, "volume": volume},
        "grid": {"nu": g.nu, "nv": g.nv, "du": g.du, "dv": g.dv, "layers": g.layers,
                 "spacing": g.spacing},
        "totals": {"frames": whole("frames", len(report.frames)),
                   "carved_faces": whole("carved_faces", report.carved_faces),
                   "carved_volume": whole("carved_volume", report.carved_volume),
                   "displaced_volume": report.displaced_volume if len(report.frames) or not e
                   else e["displaced_volume"],
                   "refilled_volume": whole("refilled_volume", report.frames.refilled_volume),
                   "settled_volume": whole("settled_volume", report.frames.settled_volume),
                   "accumulated_volume": whole("accumulated_volume", report.frames.accumulated_volume),
                   "samples_written": report.samples_written,
                   **({} if report.lower_points_samples is None else
                      {"lower_points_samples": report.lower_points_samples})},
        "seconds": report.seconds,
    }
    if report.earlier is not None:  # totals: the whole bake's; frames and seconds: this run's
        head["resumed"] = {"first_frame": report.frames[0].time if len(report.frames) else None,
                           "frames_before": report.earlier["frames"], "frames_this_run": len(report.frames),
                           "carved_faces_this_run": report.carved_faces,
                           "carved_volume_this_run": report.carved_volume}
    if region is not None:
        head["region"] = dict(region, resumed_at=report.resumed_at)
    try:
        with atomic_write(path, temp=f"{path}.tmp") as tmp:
            _write(tmp, head, report)
    except OSError as exc:
        raise WriteError(f"cannot write the report @{path}@: {exc.strerror or exc}") from None


def _write(tmp: str, head: dict, report) -> None:
    e = report.earlier or {}  # running totals continue a resumed bake's
    faces, volume_total = e.get("carved_faces", 0), e.get("carved_volume", 0.0)
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(json.dumps(head, indent=1, ensure_ascii=False)[:-2] + ',\n "frames": [')
        for n, f in enumerate(report.frames):
            faces += f.carved_faces_new
            volume_total += f.carved_volume_new
            fh.write(("," if n else "") + "\n  " + json.dumps(
                {"time": f.time, "carved_faces_new": f.carved_faces_new, "carved_faces_total": int(faces),
                 "carved_volume_new": f.carved_volume_new, "carved_volume_total": volume_total,
                 "displaced_volume_total": f.displaced_volume_total,
                 "refilled_volume_new": f.refilled_volume_new, "settled_volume_new": f.settled_volume_new,
                 "accumulated_volume_new": f.accumulated_volume_new, "cases": f.cases,
                 "substeps": {k: len(v) for k, v in f.sample_times.items()},
                 "inside_queries": f.inside_queries}))
        fh.write("\n ]\n}\n")


class ReportResumedError(UsageError):
    """A region's report lacks the frames before its resume: a merged report would miss them."""


def merge_reports(paths: list[Path], output: str) -> dict:
    """The report of a whole bake from its regions' reports (``paths``, region 1 to N).

    UsageError, naming the file, for a report that is missing, of another
    split, or of a resumed region (its frames before the resume are not in it).
    """
    heads = []
    for p in paths:
        try:
            heads.append(json.loads(Path(p).read_text(encoding="utf-8")))
        except FileNotFoundError:
            raise UsageError(f"cannot merge the report: @{p}@ is missing (a region baked before "
                             f"region reports were written: bake it again)") from None
        except (OSError, ValueError) as exc:
            raise UsageError(f"cannot merge the report: @{p}@ is not a report ({exc})") from None
    first = heads[0]
    for p, h in zip(paths, heads):
        reg = h.get("region") or {}
        if reg.get("resumed_at"):
            at = h["frames"][0]["time"] if h.get("frames") else None
            raise ReportResumedError(
                f"@{p}@ covers region {reg['k']}'s frames from {'its resume' if at is None else f'frame {at:g}'} "
                f"on only (the region was stopped and resumed, and the frames before are not in its report); "
                f"bake the region again with --restart for a report of every frame")
        if reg.get("plan") != first.get("region", {}).get("plan") or len(h["frames"]) != len(first["frames"]):
            raise UsageError(f"cannot merge the report: @{p}@ is of another split or another bake")
    order = first["region"]["collider_order"]
    rank = {c: i for i, c in enumerate(order)}
    g = first["grid"]
    per_face = (g["du"] * g["dv"]) * g["spacing"]  # as the frame step computes it
    colliders = sorted({c for h in heads for c in h["colliders"]}, key=lambda c: rank.get(c, len(rank)))
    frames = []
    faces = volume_total = 0.0
    for rows in zip(*(h["frames"] for h in heads)):
        new = sum(r["carved_faces_new"] for r in rows)
        faces += new
        vol = new * per_face
        volume_total += vol
        row = {"time": rows[0]["time"], "carved_faces_new": new, "carved_faces_total": int(faces),
               "carved_volume_new": vol, "carved_volume_total": volume_total,
               "displaced_volume_total": sum(r["displaced_volume_total"] for r in rows),
               # whole cells, counted as the serial bake counts them
               "refilled_volume_new": sum(round(r.get("refilled_volume_new", 0.0) / per_face) for r in rows) * per_face,
               "settled_volume_new": sum(round(r.get("settled_volume_new", 0.0) / per_face) for r in rows) * per_face,
               # cells and heights: summed as displaced volumes are
               "accumulated_volume_new": sum(r.get("accumulated_volume_new", 0.0) for r in rows)}
        for key in ("cases", "substeps", "inside_queries"):
            got = {c: v for r in rows for c, v in r[key].items()}
            row[key] = {c: got[c] for c in sorted(got, key=lambda c: rank.get(c, len(rank)))}
        frames.append(row)
    seconds = {k: sum(h["seconds"][k] for h in heads) for k in first["seconds"]}
    return {"schema_version": SCHEMA_VERSION, "output": output, "colliders": colliders,
            "units": first["units"], "grid": g,
            "totals": {"frames": len(frames), "carved_faces": int(faces), "carved_volume": volume_total,
                       "displaced_volume": frames[-1]["displaced_volume_total"] if frames else 0.0,
                       "refilled_volume": sum(f["refilled_volume_new"] for f in frames),
                       "settled_volume": sum(f["settled_volume_new"] for f in frames),
                       "accumulated_volume": sum(f["accumulated_volume_new"] for f in frames),
                       "samples_written": sum(h["totals"]["samples_written"] for h in heads),
                       **({"lower_points_samples": sum(h["totals"]["lower_points_samples"] for h in heads)}
                          if all("lower_points_samples" in h["totals"] for h in heads) else {})},
            "seconds": seconds, "frames": frames}


def write_json(path: str, data: dict) -> None:
    """Write a report built in memory (a merged one), through a temporary file."""
    try:
        with atomic_write(path, temp=f"{path}.tmp") as tmp, open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=1, ensure_ascii=False)
            fh.write("\n")
    except OSError as exc:
        raise WriteError(f"cannot write the report @{path}@: {exc.strerror or exc}") from None
