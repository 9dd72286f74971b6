"""Counted nouns in the lines the tool prints: ``count(1, "collider")`` is ``1 collider``,
``count(8, "vertex", "vertices")`` is ``8 vertices``."""

from __future__ import annotations


def count(n: int, one: str, many: str | None = None) -> str:
    """``n`` and its noun, singular for exactly 1 (``many`` defaults to ``one`` + "s")."""
    return f"{n} {one if n == 1 else (many if many is not None else one + 's')}"
