"""One module per ``usdlayer`` subcommand: its parser (``add_parser``) and its run (``run``).

Each runs on the Python API (:mod:`usd_layered_ground.api` and the modules
under it) and returns an exit code; :mod:`usd_layered_ground.cli` parses,
dispatches, and owns the process state (warning display, SIGPIPE, stop
signals) and the mapping of errors to exit codes.
"""

from . import bake, diff, edits, info, init, maps, merge, preview, validate

#: subcommand name -> module, in the order ``usdlayer --help`` lists them
COMMANDS = {"bake": bake, "init": init, "diff": diff, "validate": validate, "info": info,
            "edits": edits, "preview": preview, "maps": maps, "merge": merge}
