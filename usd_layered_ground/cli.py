"""``usdlayer``: bake, inspect, compare, validate and preview layered grounds.

This module parses the command line, dispatches to :mod:`.commands`, and owns
what belongs to the process, installed for one command and restored after
it: how warnings are shown, SIGPIPE (``usdlayer info BAKE | head`` ends
quietly), and SIGINT/SIGTERM during a bake. The library underneath
(:mod:`usd_layered_ground.api`) touches none of these.

Exit codes: 0 success, 1 the work failed, 2 usage error. Progress and
messages go to stderr, data to stdout.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import traceback
import warnings

from .commands import COMMANDS, HELP
from .commands.args import Parser
from .commands.console import Console
from .errors import Interrupted, LayeredGroundError
from .version import __version__


def build_parser(full=None) -> argparse.ArgumentParser:
    """The ``usdlayer`` parser. ``full``: the subcommands whose parsers are built in full (None:
    every one); the others are listed by name and help alone, which ``usdlayer --help`` and
    the choice of a command need, and their modules are not imported."""
    p = Parser(prog="usdlayer", description=(
        "Bake footprints, trails and tunnels into a layered ground, as time-sampled USD."),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"usdlayer {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for name, help in HELP.items():
        if full is None or name in full:
            COMMANDS[name].add_parser(sub)
        else:
            sub.add_parser(name, help=help)
    return p


def _named(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names: its first word that is no option (the top-level parser's
    options, --help and --version, take no value)."""
    return next((w for w in argv if not w.startswith("-")), None)


class StopSignals:
    """SIGINT and SIGTERM during a bake: the first asks it to stop after the
    current frame (saving a checkpoint), a second one stops it at once. Before
    and after the frame loop, a signal stops the command at once."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.baker = None
        self._old = {}
        #: a signal that came before the frame loop: its Interrupted may be swallowed where it is
        #: raised (inside USD's plugin loading, which prints it and goes on), so it is kept here too
        self.pending: int | None = None

    def __enter__(self):
        try:
            self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        except ValueError:  # not the main thread: leave signals alone
            self._old = {}
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        self.baker = None
        return False

    @contextlib.contextmanager
    def ignored(self):
        """SIGINT and SIGTERM ignored while child processes start, which keep that: a Ctrl-C
        to the terminal's process group then reaches this process alone (a local Dask
        cluster's workers, which it stops)."""
        if not self._old:  # (not the main thread: signals are left alone)
            yield
            return
        mine = {s: signal.signal(s, signal.SIG_IGN) for s in self.SIGNALS}
        try:
            yield
        finally:
            for s, h in mine.items():
                signal.signal(s, h)

    def _handle(self, signum, frame):
        baker = self.baker
        if baker is not None and baker.running and baker.stop_requested is None:
            baker.request_stop(signum)
            # os.write: a handler may run while the console is writing to stderr
            line = (f"usdlayer: {signal.Signals(signum).name}: stopping after the current frame, with a "
                    f"checkpoint (interrupt again to stop at once, keeping only the checkpoints saved so far)\n")
            try:
                os.write(2, (("\r\x1b[K" if os.isatty(2) else "") + line).encode())
            except OSError:
                pass
            return
        self.pending = signum
        raise Interrupted(f"stopped by {signal.Signals(signum).name}", signum=signum)

    def check(self) -> None:
        """Raise the Interrupted of a signal that came before now, had it been swallowed."""
        if self.pending is not None:
            raise Interrupted(f"stopped by {signal.Signals(self.pending).name}", signum=self.pending)




@contextlib.contextmanager
def _process_state(args: argparse.Namespace):
    """The process-wide settings of one command, restored when it ends: how
    warnings show (each on its own line, above a live progress bar), USD's
    diagnostics (gathered, one line per kind), SIGPIPE and the stop signals."""
    command = args.command
    console = Console(quiet=getattr(args, "quiet", 0) > 0, every=getattr(args, "progress_every", 10.0))
    verbose = getattr(args, "verbose", False)

    def show_warning(message, category, filename, lineno, file=None, line=None):
        console.say(f"usdlayer: warning: {message}")

    from .usd.diagnostics import Diagnostics  # (USD, imported by a command that runs, not by --help)

    old_show = warnings.showwarning
    warnings.showwarning = show_warning
    diagnostics = Diagnostics(threads=getattr(COMMANDS[command], "USD_THREADS", True)).__enter__()

    def flush_usd() -> None:
        for line in diagnostics.lines(verbose=verbose):
            console.say(f"usdlayer: warning: {line}")

    args.console, args.flush_usd = console, flush_usd
    old_pipe = None
    if command != "bake" and hasattr(signal, "SIGPIPE"):
        try:  # as usdcat does: a closed pipe ends the command quietly
            old_pipe = signal.signal(signal.SIGPIPE, signal.SIG_DFL)
        except ValueError:  # not the main thread
            old_pipe = None
    stops = StopSignals()
    args.stops = stops
    try:
        if command == "bake":
            with stops:
                yield
        else:
            yield
    finally:
        console.close()
        flush_usd()
        diagnostics.__exit__(None, None, None)
        warnings.showwarning = old_show
        if old_pipe is not None:
            signal.signal(signal.SIGPIPE, old_pipe)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(full=(_named(argv),))
    args, extra = parser.parse_known_args(argv)
    if args.command is not None and args.command != _named(argv):  # (not the word it was taken for)
        parser = build_parser()
        args, extra = parser.parse_known_args(argv)
    if extra:  # named by the subcommand's parser, whose --help lists what it takes
        chosen = parser._subparsers._group_actions[0].choices.get(args.command) if args.command else None
        (chosen or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    verbose = getattr(args, "verbose", False)
    try:
        with _process_state(args):
            return COMMANDS[args.command].run(args)
    except Interrupted as exc:
        print(f"usdlayer: {exc}", file=sys.stderr)
        return exc.exit_code
    except LayeredGroundError as exc:
        if verbose:
            traceback.print_exc()
        print(f"usdlayer: error: {getattr(exc, 'cli', None) or exc}", file=sys.stderr)  # the CLI's words
        return exc.exit_code
    except KeyboardInterrupt:
        print("usdlayer: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        if verbose:
            traceback.print_exc()
        print(f"usdlayer: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return 1
    except Exception as exc:  # a bug: say so in one line, full detail with -v
        if verbose:
            traceback.print_exc()
            print(f"usdlayer: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        else:
            print(f"usdlayer: internal error: {type(exc).__name__}: {exc} (run with -v for the "
                  f"traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
