"""A collider's visibility: the frames at which it is ``invisible``.

A collider whose computed visibility (``UsdGeom.Imageable.ComputeVisibility``,
an invisible ancestor included) is ``invisible`` at a frame takes no part at
that frame, as a collider keyed off by ``layeredGround:enabled`` (and so no
sub-step between a visible and an invisible frame counts either). One
invisible at every frame is left out. The frames are a property of the input
and of the frames baked: every task of a bake (a resume, a region) finds the
same ones.

Reading it costs nothing for a collider with no authored visibility on
itself or an ancestor; only one whose authored visibility varies in time is
computed at every frame. The instances of a PointInstancer take the
instancer's visibility (their per-instance ``invisibleIds`` mask is the
instancer's own business, :mod:`.groups`).
"""

from __future__ import annotations

import warnings

from pxr import Usd, UsdGeom

from .gprims import ColliderGprim


class Visibility:
    """The frames at which colliders are invisible, over the bake's ``times``;
    each prim's answer computed once (the instances of one instancer, the
    gprims under one hidden group share it)."""

    def __init__(self, times: list[float]):
        self.times = list(times)
        self._authored: dict = {}  #: prim path -> its and its ancestors' authored visibility
        self._hidden: dict[str, tuple[float, ...]] = {}

    def hidden(self, src: ColliderGprim) -> tuple[float, ...]:
        """The frames of ``times`` at which ``src`` is invisible, in order."""
        instancer = getattr(src, "instancer", None)
        key = src.path if instancer is None else instancer.path  # (a str: no path made per gprim)
        got = self._hidden.get(key)
        if got is None:
            got = self._hidden[key] = self._compute(src.prim if instancer is None else instancer.prim)
        return got

    def _compute(self, prim: Usd.Prim) -> tuple[float, ...]:
        attrs = self._authored_on(prim)
        if not attrs:  # no opinion on it or above it: visible throughout, nothing read per frame
            return ()
        img, invisible = UsdGeom.Imageable(prim), UsdGeom.Tokens.invisible
        if not any(a.ValueMightBeTimeVarying() for a in attrs):
            return tuple(self.times) if img.ComputeVisibility(self.times[0]) == invisible else ()
        return tuple(t for t in self.times if img.ComputeVisibility(t) == invisible)

    def _authored_on(self, prim: Usd.Prim) -> tuple:
        """The authored ``visibility`` attributes of ``prim`` and its imageable ancestors."""
        key = prim.GetPath()
        got = self._authored.get(key)
        if got is None:
            parent = prim.GetParent()
            got = self._authored_on(parent) if not parent.IsPseudoRoot() else ()
            attr = prim.GetAttribute("visibility")  # (the cheapest question; Imageable asked only then)
            if attr.HasAuthoredValue() and prim.IsA(UsdGeom.Imageable):
                got = got + (attr,)
            self._authored[key] = got
        return got

    def first_visible(self, src: ColliderGprim) -> float | None:
        """The first frame at which ``src`` is visible, or None when it never is."""
        hidden = self.hidden(src)
        if not hidden:
            return self.times[0]
        gone = set(hidden)
        return next((t for t in self.times if t not in gone), None)

    def apply(self, gprims: list[ColliderGprim]) -> list[ColliderGprim]:
        """``gprims`` less those invisible at every frame, each of the others
        told the frames it is invisible at; one warning per collider (per
        PointInstancer for its instances) naming them."""
        kept, said, every = [], {}, len(self.times)
        for src in gprims:
            hidden = self.hidden(src)
            if not hidden:
                kept.append(src)
                continue
            if len(hidden) < every:
                src.hidden = frozenset(hidden)
                kept.append(src)
            instancer = getattr(src, "instancer", None)
            owner = src.path if instancer is None else instancer.path
            said.setdefault((owner, instancer is not None), [hidden, 0])[1] += 1
        for (owner, instances), (hidden, count) in said.items():
            one = count == 1
            who = (f"collider <{owner}> is" if not instances else f"{count} instance collider"
                   f"{'' if one else 's'} of the PointInstancer <{owner}> {'is' if one else 'are'}")
            if len(hidden) == len(self.times):
                warnings.warn(f"{who} invisible at every frame baked ({span(self.times)}): "
                              f"{'it is' if one else 'they are'} left out", stacklevel=3)
            else:
                warnings.warn(f"{who} invisible at frame{'s' if len(hidden) > 1 else ''} {self.frames(hidden)}: "
                              f"{'it shapes' if one else 'they shape'} nothing there", stacklevel=3)
        return kept

    def frames(self, hidden: tuple[float, ...]) -> str:
        """``5:8, 12``: runs of consecutive baked frames."""
        index = {t: i for i, t in enumerate(self.times)}
        runs: list[list[float]] = []
        for t in hidden:
            if runs and index[t] == index[runs[-1][-1]] + 1:
                runs[-1].append(t)
            else:
                runs.append([t])
        return ", ".join(f"{r[0]:g}" if len(r) == 1 else f"{r[0]:g}:{r[-1]:g}" for r in runs)


def span(times: list[float]) -> str:
    return f"{times[0]:g}" if len(times) == 1 else f"{times[0]:g}:{times[-1]:g}"
