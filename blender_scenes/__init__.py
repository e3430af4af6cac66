"""Scripts that build the test and demo scenes with bpy; see each module's docstring.

Installed as ``lightspeed.scenes`` (package data of ``lightspeed demo`` and ``lightspeed
bench``: ``python -m lightspeed.scenes.NAME OUT.blend`` builds and saves one); in a
checkout the same folder also imports as ``blender_scenes`` from the repository root.
The modules import each other relatively, so either name works.  Importing the package
does not import bpy.
"""

from __future__ import annotations

import importlib
import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # bpy is imported only by the scene modules, on demand
    import bpy

#: Every scene, by module name. ``build(name, ...)`` accepts exactly these.
SCENES: tuple[str, ...] = (
    "basic",
    "textured",
    "transparency",
    "motion_dof",
    "many_lights",
    "fine_geometry",
    "demo",
    "detail_textures",
    "small_lights",
    "subsurface",
)


def build(name: str, assets_dir: str) -> "bpy.types.Scene":
    """Build scene ``name`` from scratch into bpy.data (resetting Blender first).

    On-disk assets (textures) are written into ``assets_dir``. Returns the scene, which is
    also the window's (context) scene.
    """
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}; expected one of {', '.join(SCENES)}")
    module = importlib.import_module(f"{__name__}.{name}")
    os.makedirs(assets_dir, exist_ok=True)
    return module.build(os.path.abspath(assets_dir))


def save(name: str, blend_path: str) -> str:
    """Build scene ``name`` with its assets next to ``blend_path`` and save the .blend.

    External image paths are made relative ("//file.png") so the .blend and its assets
    can move together. Returns the absolute path of the saved file.
    """
    import bpy

    blend_path = os.path.abspath(blend_path)
    blend_dir = os.path.dirname(blend_path)
    build(name, blend_dir)
    for image in bpy.data.images:
        if image.packed_file is None and image.source == "FILE" and image.filepath_raw:
            path = bpy.path.abspath(image.filepath_raw)
            if os.path.isabs(path):
                image.filepath_raw = "//" + os.path.relpath(path, blend_dir).replace(
                    os.sep, "/")
    bpy.ops.wm.save_as_mainfile(filepath=blend_path, compress=False,
                                relative_remap=False)
    return blend_path
