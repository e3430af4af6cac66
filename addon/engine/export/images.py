"""Images used by node trees: file path, colour space, packed bytes, generated pixels.

A file that neither exists nor is packed is kept (the texture reads as missing, as in
Cycles) and reported once in the diagnostics, naming the image and where it is used.
"""

from __future__ import annotations

import os
from typing import Any

import bpy
import numpy as np

from lightspeed.compiler.scene import Image

from .context import ExportContext


def read_image(ctx: ExportContext, img: Any, where: str) -> str:
    """Add ``img`` to ``snapshot.images`` (once) and return its key.

    ``where`` names the user in diagnostics ("material 'Gold', node 'Image Texture'").
    """
    key = img.name
    if key in ctx.snap.images:
        _check_image_file(ctx, ctx.snap.images[key], where)
        return key
    original = getattr(img, "original", img) or img
    packed = original.packed_file
    filepath = ""
    if img.filepath:
        filepath = bpy.path.abspath(img.filepath, library=img.library)
        if os.path.isabs(filepath):
            filepath = os.path.normpath(filepath)
        elif packed is None:  # Blender reads such a path relative to the cwd
            filepath = os.path.abspath(filepath)
        else:
            filepath = ""  # packed under a bare name: there is no file to point to
    entry = Image(
        name=key,
        filepath=filepath if img.source != "GENERATED" else "",
        source=img.source,
        colorspace=img.colorspace_settings.name,
        alpha_mode=img.alpha_mode,
        file_format=img.file_format,
        packed_data=bytes(packed.data) if packed is not None else None,
    )
    entry.size = (int(img.size[0]), int(img.size[1]))
    if img.source == "GENERATED":
        w, h = entry.size
        channels = int(original.channels) or 4
        px = np.empty(w * h * channels, dtype=np.float32)
        if px.size:
            original.pixels.foreach_get(px)
        px = px.reshape(h, w, channels)
        if channels != 4:  # generated images are RGBA; be safe anyway
            full = np.ones((h, w, 4), dtype=np.float32)
            full[..., :min(channels, 4)] = px[..., :4]
            px = full
        entry.pixels = px  # Blender's row order: row 0 is the bottom row
    ctx.snap.images[key] = entry
    _check_image_file(ctx, entry, where)
    return key


def _check_image_file(ctx: ExportContext, entry: Image, where: str) -> None:
    if entry.source != "FILE" or entry.packed_data is not None:
        return
    if entry.filepath and os.path.isfile(entry.filepath):
        return
    path = entry.filepath or "(no file path)"
    line = (f"image '{entry.name}' ({where}): file {path} does not exist and is not "
            "packed; the texture reads as missing (pink in Cycles)")
    if line not in ctx.diag:
        ctx.diag.append(line)
