"""The ``usdlayer`` command's entry point: its stop signals held from its first instant.

The command's modules take a second to import (USD, SciPy); a SIGINT or SIGTERM in
that second would raise Python's KeyboardInterrupt wherever it lands, and inside
USD's plugin loading that is printed and swallowed, and the bake would go on.
:func:`main` sets a handler before it imports anything of the command that ends
the process there and then (exit 128 + the signal's number): nothing has been
read or written yet, so there is nothing to save. The command then installs its
own handlers (:class:`.cli.StopSignals`). Only the command runs this: the
library sets no handler.
"""

from __future__ import annotations

import os
import signal
import sys


def _starting(signum, frame) -> None:
    os.write(2, f"usdlayer: stopped by {signal.Signals(signum).name} while starting; nothing was read or "
                f"written\n".encode())
    os._exit(128 + signum)  # (no interpreter teardown: USD's modules may be half loaded)


def main(argv: list[str] | None = None) -> int:
    old = {s: signal.signal(s, _starting) for s in (signal.SIGINT, signal.SIGTERM)}
    from .cli import main as command

    for s, h in old.items():
        signal.signal(s, h)
    return command(argv)


if __name__ == "__main__":
    sys.exit(main())
