"""Writing an RGB image with OpenImageIO, atomically, with an optional caption.

Colour. Pixels come in linear, as ``primvars:displayColor`` is in any USD
viewer. Display formats (.png, .jpg, .tif, ...) are written sRGB-encoded in 8
bits, so they look like the colours usdview shows; float formats (.exr, .hdr)
stay linear.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from ..errors import UsageError
from ..files import atomic_write
from ..version import __version__

#: Extensions written as linear float (everything else: sRGB, 8 bits per channel).
FLOAT_FORMATS = (".exr", ".hdr", ".pfm")
#: Band at the bottom of an image that holds its caption, pixels; the font size, and
#: the narrowest image that gets a caption.
CAPTION_PX, CAPTION_FONT_PX, CAPTION_MIN_WIDTH = 22, 13, 240
#: Linear RGB of a caption.
CAPTION_COLOR = (0.03, 0.03, 0.035)


def check_image_path(output: str, source: str) -> None:
    """UsageError unless an image can be written to ``output`` (and it is not ``source``)."""
    out = Path(output)
    if out.is_dir():
        raise UsageError(f"-o {output}: @{out}@ is a directory; name an image file")
    if out.suffix == "":
        raise UsageError(f"-o {output}: give the image an extension (.png, .exr, .jpg, .tif)")
    if not out.parent.resolve().is_dir():
        raise UsageError(f"-o {output}: folder @{out.parent}@ does not exist")
    if out.exists() and Path(source).exists() and out.resolve() == Path(source).resolve():
        raise UsageError(f"-o {output}: that is the bake itself; name an image file")
    probe = oiio.ImageOutput.create(str(out))
    if probe is None:
        oiio.geterror()  # clear OpenImageIO's pending message
        raise UsageError(f"-o {output}: OpenImageIO cannot write '{out.suffix}' files "
                         f"(use .png, .exr, .jpg or .tif)")


def srgb_encode(linear) -> np.ndarray:
    """The sRGB transfer function: linear [0, 1] -> display [0, 1], same shape."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_decode(display) -> np.ndarray:
    """Inverse of :func:`srgb_encode`: display [0, 1] -> linear [0, 1], same shape."""
    x = np.clip(np.asarray(display, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def write_image(rgb: np.ndarray, output: str, *, caption: str | None = None,
                description: str = "") -> None:
    """Write rgb : (height, width, 3) linear float to ``output``, atomically.

    Display formats get sRGB-encoded 8-bit pixels, float formats linear half floats.
    ``caption`` is drawn in the bottom CAPTION_PX rows when it fits.
    """
    out = Path(output)
    is_float = out.suffix.lower() in FLOAT_FORMATS
    pixels = rgb if is_float else srgb_encode(rgb)
    h, w = rgb.shape[:2]
    spec = oiio.ImageSpec(w, h, 3, oiio.FLOAT)
    buf = oiio.ImageBuf(spec)
    buf.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, 3), np.ascontiguousarray(pixels, dtype=np.float32))
    if caption and w >= CAPTION_MIN_WIDTH and h > CAPTION_PX:
        color = list(CAPTION_COLOR) if is_float else srgb_encode(CAPTION_COLOR).tolist()
        # A missing font only loses the caption; the image is still right.
        oiio.ImageBufAlgo.render_text(buf, 6, h - (CAPTION_PX - CAPTION_FONT_PX) // 2 - 2,
                                      caption, CAPTION_FONT_PX, "", color)
        buf.geterror()
    buf.specmod().attribute("ImageDescription", description)
    buf.specmod().attribute("Software", f"usdlayer {__version__}")
    buf.specmod().attribute("oiio:ColorSpace", "lin_rec709" if is_float else "sRGB")
    with atomic_write(out) as tmp:
        if not buf.write(tmp, oiio.HALF if is_float else oiio.UINT8):
            raise OSError(f"cannot write image @{output}@: {buf.geterror() or oiio.geterror()}")
