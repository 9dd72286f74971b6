"""USD's own diagnostics, gathered and said as one line per kind.

:class:`Diagnostics` is a context manager for the command line: while it is
entered, USD's warnings and status messages go to a coalescing delegate
(usd-core's ``UsdUtils.CoalescingDiagnosticDelegate``) instead of the
terminal, and :meth:`Diagnostics.lines` turns them into one line per kind,
with a count. Nothing in the library enters it: the delegate is process-wide,
so only ``usdlayer`` installs it, for one command, and removes it after.

A command whose USD calls all run in the thread that enters it (``usdlayer
info``: one layer read, nothing composed) may ask for ``threads=False``: USD's
thread-local ``Tf.DiagnosticTrap`` then gathers them instead (usd-core 25.05 and
later), and ``pxr.UsdUtils`` is not imported, nor UsdGeom, UsdShade, Sdr and
UsdUI, which it loads (about 40 ms of the command's start-up). A diagnostic USD
issues in a worker thread of its own then goes to the terminal as USD says it.
Errors are left to USD either way (a failed call raises ``Tf.ErrorException``).
"""

from __future__ import annotations

import re
from collections import OrderedDict

from pxr import Tf

#: "Could not open asset @a.mtlx@ for reference ..." -> the asset
_ASSET = re.compile(r"Could not open asset @([^@]+)@")


class Diagnostics:
    """USD's diagnostics while entered, as :meth:`lines` says them."""

    def __init__(self, *, threads: bool = True) -> None:
        #: USD is called from the entering thread alone, and a trap of that thread's
        #: diagnostics will do (see the module's docstring), where this usd-core has one
        self._use_trap = not threads and hasattr(Tf, "DiagnosticTrap")
        self._trap = None  #: the entered trap, while entered with one
        self._delegate = None
        self._seen: OrderedDict[str, list[str]] = OrderedDict()  # kind -> full texts
        self._said: set[str] = set()  # kinds already said: each is said once per command

    def __enter__(self) -> "Diagnostics":
        if self._use_trap:
            self._trap = Tf.DiagnosticTrap()
            self._delegate = self._trap.__enter__()
        else:
            from pxr import UsdUtils

            self._delegate = UsdUtils.CoalescingDiagnosticDelegate()
        return self

    def __exit__(self, *exc) -> bool:
        self.collect()
        if self._trap is not None:  # (errors it holds are USD's to report, as it does)
            self._trap.__exit__(None, None, None)
            self._trap = None
        self._delegate = None  # deleting the delegate removes it from Tf
        return False

    def collect(self) -> None:
        """Take what USD said since the last call."""
        if self._delegate is None:
            return
        if self._trap is not None:
            texts = [d.commentary for d in (*self._delegate.GetWarnings(), *self._delegate.GetStatuses())]
            self._delegate.ClearWarnings()
            self._delegate.ClearStatuses()
        else:
            texts = [u.commentary for item in self._delegate.TakeCoalescedDiagnostics()
                     for u in item.unsharedItems]
        for commentary in texts:
            text = " ".join(str(commentary).split())
            self._seen.setdefault(_kind(text), []).append(text)

    def lines(self, *, verbose: bool = False) -> list[str]:
        """One line per kind of diagnostic not said before: the first of them,
        how many more, and with ``verbose`` every full text after it. Empties
        what was collected."""
        self.collect()
        out = []
        for kind, texts in self._seen.items():
            if kind in self._said:
                continue
            self._said.add(kind)
            more = f"; {len(texts) - 1} more like it" if len(texts) > 1 else ""
            m = _ASSET.search(texts[0])
            if m and m.group(1).lower().endswith((".mtlx", ".osl", ".oso", ".glslfx")):
                out.append(f"USD could not open @{m.group(1)}@ (materials are not needed for "
                           f"collision{more})")
            elif m:
                out.append(f"USD could not open @{m.group(1)}@ ({_where(texts[0])}{more})")
            else:
                out.append(f"USD: {texts[0][:300]}" + (f" ({more[2:]})" if more else ""))
            if verbose:
                out.extend(f"  {t}" for t in texts)
        self._seen.clear()
        return out


def _kind(text: str) -> str:
    """What makes two diagnostics the same kind: the asset that could not be
    opened, or else the text without prim paths and numbers."""
    m = _ASSET.search(text)
    if m:
        return "asset:" + m.group(1)
    return re.sub(r"<[^>]*>|\d+", "#", text)


def _where(text: str) -> str:
    m = re.match(r"In <([^>]+)>", text)
    return f"referenced by <{m.group(1)}>" if m else "a layer the stage uses"
