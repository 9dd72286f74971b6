"""One module per ``usdlayer`` subcommand: its parser (``add_parser``) and its run (``run``).

Each runs on the Python API (:mod:`usd_layered_ground.api` and the modules
under it) and returns an exit code; :mod:`usd_layered_ground.cli` parses,
dispatches, and owns the process state (warning display, SIGPIPE, stop
signals) and the mapping of errors to exit codes.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from types import ModuleType

#: Each subcommand and its line of help in ``usdlayer --help``, in that listing's order. Its
#: module (this package's module of the same name) is imported only when its parser is built
#: in full or it runs: ``usdlayer info`` does not import what the bake's parser needs.
HELP = {
    "bake": "bake a layered ground from an animated collider",
    "init": "write a stage whose ground carries every parameter",
    "diff": "compare two bakes sample by sample",
    "validate": "check a bake against the output contract",
    "info": "summarize a bake",
    "edits": "list what an edits layer over a bake changes",
    "preview": "render a slice or a top view of a bake to an image",
    "maps": "write height, normal, mask and depth maps (EXR) per frame",
    "merge": "put the region files of a split bake together into OUT",
}


class _Commands(Mapping):
    """Each subcommand's name and its module, imported on first use."""

    def __getitem__(self, name: str) -> ModuleType:
        if name not in HELP:
            raise KeyError(name)
        return importlib.import_module(f"{__name__}.{name}")

    def __iter__(self) -> Iterator[str]:
        return iter(HELP)

    def __len__(self) -> int:
        return len(HELP)


#: name -> module (``add_parser``, ``run``), the module imported when it is looked up
COMMANDS: Mapping[str, ModuleType] = _Commands()
