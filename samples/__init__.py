"""The sample shots (``python samples/make_samples.py`` writes them)."""

from __future__ import annotations

import os
import shutil

HERE = os.path.dirname(os.path.abspath(__file__))


def copy_sample(name: str, dst) -> str:
    """Copy samples/NAME.usda to ``dst`` (a file, or a folder: NAME.usda in it) with the
    crate cache it sublayers, if any (caches/NAME.usdc, to caches/ beside the copy);
    returns the copy's path."""
    if os.path.isdir(dst):
        dst = os.path.join(dst, f"{name}.usda")
    shutil.copy(os.path.join(HERE, f"{name}.usda"), dst)
    cache = os.path.join(HERE, "caches", f"{name}.usdc")
    if os.path.exists(cache):
        os.makedirs(os.path.join(os.path.dirname(os.path.abspath(dst)), "caches"), exist_ok=True)
        shutil.copy(cache, os.path.join(os.path.dirname(os.path.abspath(dst)), "caches", f"{name}.usdc"))
    return str(dst)
