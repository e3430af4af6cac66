"""The add-on's settings: one PropertyGroup per ID type, all under ``.lightspeed``.

* ``scene.lightspeed`` (:class:`LightspeedSceneSettings`): bake and relighting knobs
  and the cache folder.
* ``material.lightspeed`` (:class:`LightspeedMaterialSettings`): the node inputs the
  artist marked editable (relit live instead of baked).
* ``light.lightspeed`` (:class:`LightspeedLightSettings`): Freeze.

Only settings live here; nothing about a running session is stored in the file (the
cache is found again from the scene's hash).
"""

from __future__ import annotations

from typing import Any

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       IntProperty, PointerProperty, StringProperty)


class LightspeedEditableInput(bpy.types.PropertyGroup):
    """One editable node input of a material (``name`` is "Material.Node.Input")."""

    node: StringProperty(name="Node", description="Name of the node")
    socket: StringProperty(name="Input", description="Identifier of the node input")


class LightspeedMaterialSettings(bpy.types.PropertyGroup):
    """Per material: the inputs that stay editable after the bake."""

    editable: CollectionProperty(type=LightspeedEditableInput, name="Editable Inputs",
                                 description="Node inputs relit live instead of baked "
                                             "(a change to any other input needs a bake)")

    def find(self, node: str, socket: str) -> int:
        """Index of an editable entry, or -1."""
        for i, item in enumerate(self.editable):
            if item.node == node and item.socket == socket:
                return i
        return -1


def _tag_owner(self: Any, _context: Any) -> None:
    """Tag the owning ID so the depsgraph reports it (custom properties do not)."""
    self.id_data.update_tag()


class LightspeedLightSettings(bpy.types.PropertyGroup):
    """Per light."""

    freeze: BoolProperty(
        name="Freeze", update=_tag_owner,
        description="Keep this light as it is in the interactive preview: its edits "
                    "are not relit (it stays in the light cache) until it is unfrozen; "
                    "final renders always use its current settings",
        default=False)


class LightspeedSceneSettings(bpy.types.PropertyGroup):
    """Per scene: how to bake and relight."""

    resolution_scale: FloatProperty(
        name="Preview Resolution", subtype="PERCENTAGE", min=1.0, max=100.0, default=100.0,
        precision=0, description="Viewport bake resolution, in percent of the render "
                                 "resolution (final renders always use 100 %)")
    samples: IntProperty(
        name="Samples", min=1, max=1024, default=16,
        description="Visibility samples per pixel of the bake (antialiasing, motion "
                    "blur, depth of field, transparency)")
    shading_rate: FloatProperty(
        name="Shading Rate", min=0.05, max=16.0, default=1.0,
        description="Shading samples per pixel area (smaller: finer shading, bigger "
                    "cache)")
    max_layers: IntProperty(
        name="Transparency Depth", min=1, max=64, default=8,
        description="Most transparent surfaces seen through per subpixel sample")
    opacity_threshold: FloatProperty(
        name="Opacity Threshold", min=0.5, max=1.0, default=0.996, precision=3,
        description="Accumulated opacity at which a sample stops looking through")
    seed: IntProperty(name="Seed", min=0, default=0, description="Sampling pattern seed")
    half_channels: BoolProperty(
        name="Half-Float Cache", default=False,
        description="Store the deep-framebuffer channels as 16-bit floats (half the "
                    "memory, small error)")
    memory_budget_mb: FloatProperty(
        name="Memory Budget", min=16.0, max=65536.0, default=1024.0, precision=0,
        description="Caches larger than this (MB) are cut into tiles")
    shadow_mode: EnumProperty(
        name="Shadows", default="RAYS",
        items=(("RAYS", "Ray Traced", "Shadow rays through the bake's geometry"),
               ("MAPS", "Shadow Maps", "Shadow maps (faster, approximate)")),
        description="How the relighting computes shadows of moved lights")
    light_samples: IntProperty(
        name="Light Samples", min=0, max=4096, default=0,
        description="Shadow samples per area/soft light (0: the runtime's default)")
    cache_root: StringProperty(
        name="Cache Folder", subtype="DIR_PATH", default="//lightspeed_cache",
        description="Where bakes are kept ('//' is the .blend's folder; the temporary "
                    "folder for an unsaved file)")


classes = (LightspeedEditableInput, LightspeedMaterialSettings, LightspeedLightSettings,
           LightspeedSceneSettings)

_POINTERS = ((bpy.types.Scene, LightspeedSceneSettings),
             (bpy.types.Material, LightspeedMaterialSettings),
             (bpy.types.Light, LightspeedLightSettings))


def register() -> None:
    """Register the groups and attach them as ``.lightspeed``."""
    for cls in classes:
        bpy.utils.register_class(cls)
    for owner, group in _POINTERS:
        owner.lightspeed = PointerProperty(type=group, name="Lightspeed")


def unregister() -> None:
    """Detach and unregister (reverse order)."""
    for owner, _group in reversed(_POINTERS):
        if hasattr(owner, "lightspeed"):
            del owner.lightspeed
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
