"""Image files through OpenImageIO: EXR for scene-linear data, PNG for 8-bit views.

Images are numpy ``float32`` arrays ``(H, W, C)`` with row 0 at the top.  Writes are
atomic (a temporary file in the same directory, then a rename), so a reader never sees a
half-written image.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np


class ImageIOError(OSError):
    """An image could not be read or written; the message names the file."""


def read_image(path: str, unassociated_alpha: bool = False) -> np.ndarray:
    """Read an image as float32 ``(H, W, C)``.

    OpenImageIO associates (premultiplies) alpha on read by default;
    ``unassociated_alpha`` returns the file's own values instead (Cycles reads textures
    that way and associates them itself).
    """
    import OpenImageIO as oiio

    if not os.path.exists(path):
        raise ImageIOError(f"{path}: no such image file")
    config = oiio.ImageSpec()
    if unassociated_alpha:
        config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(path, config)
    if inp is None:
        raise ImageIOError(f"{path}: cannot read image ({oiio.geterror()})")
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise ImageIOError(f"{path}: cannot read pixels ({oiio.geterror()})")
    arr = np.asarray(pixels, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    return arr.reshape(spec.height, spec.width, spec.nchannels)


def write_image(path: str, image: np.ndarray, channel_names: list[str] | None = None) -> None:
    """Write float data (EXR: half or float as given; PNG/JPEG: 8-bit, clamped) atomically."""
    import OpenImageIO as oiio

    img = np.asarray(image)
    if img.ndim == 2:
        img = img[:, :, None]
    h, w, c = img.shape
    ext = os.path.splitext(path)[1].lower()
    if ext == ".exr":
        fmt = oiio.HALF if img.dtype == np.float16 else oiio.FLOAT
        data = img.astype(np.float16 if fmt == oiio.HALF else np.float32)
    else:
        fmt = oiio.UINT8
        data = (np.clip(np.nan_to_num(img.astype(np.float32)), 0.0, 1.0) * 255.0
                + 0.5).astype(np.uint8)
    spec = oiio.ImageSpec(w, h, c, fmt)
    if channel_names:
        spec.channelnames = tuple(channel_names)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".img-", suffix=ext, dir=d)
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, spec):
            raise ImageIOError(f"{path}: cannot write image ({oiio.geterror()})")
        ok = out.write_image(np.ascontiguousarray(data))
        out.close()
        if not ok:
            raise ImageIOError(f"{path}: writing pixels failed ({oiio.geterror()})")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
