"""The add-on's settings: one PropertyGroup per ID type, all under ``.lightspeed``.

* ``scene.lightspeed`` (:class:`LightspeedSceneSettings`): bake and relighting knobs
  and the cache folder; the bake knobs come from the bake-options schema (every option
  an artist sets, with its default, range and help: ``engine/settings.py``).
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

from ..engine.settings import property_specs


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
    shadow_mode: EnumProperty(
        name="Shadows", default="RAYS",
        items=(("RAYS", "Ray Traced", "Shadow rays through the bake's geometry"),
               ("MAPS", "Shadow Maps", "Shadow maps (faster, approximate)")),
        description="How the relighting computes shadows of moved lights")
    shadow_device: EnumProperty(
        name="Shadow Device", default="AUTO",
        items=(("AUTO", "Automatic", "The CPU (Embree) when the GL device is a software "
                                     "renderer such as llvmpipe, else the GPU"),
               ("CPU", "CPU", "Shadow rays on the CPU (Embree; the numpy BVH without it), "
                              "their visibility uploaded to the GPU"),
               ("GPU", "GPU", "Shadow rays on the GPU (the GLSL BVH tracer)")),
        description="Where the relighting traces shadow rays (the status panel says "
                    "which it uses and why)")
    light_samples: IntProperty(
        name="Light Samples", min=0, max=4096, default=0,
        description="Samples over each light's shape (0: the runtime's default, 16 for "
                    "a light with a size, radius or angle and 1 for one without)")
    cache_root: StringProperty(
        name="Cache Folder", subtype="DIR_PATH", default="//lightspeed_cache",
        description="Where bakes are kept ('//' is the .blend's folder; the temporary "
                    "folder for an unsaved file)")


def _bake_properties() -> dict[str, Any]:
    """The bake knobs, derived from the bake-options schema (``engine/settings.py``):
    defaults, ranges, labels and descriptions are the schema's, not restated here."""
    makers = {"int": IntProperty, "float": FloatProperty, "bool": BoolProperty}
    return {p.attr: makers[p.kind](**p.kwargs) for p in property_specs()}


# Blender reads the annotations when the class is registered, so these join the
# hand-written ones above (the add-on's own knobs, which are not bake options).
LightspeedSceneSettings.__annotations__.update(_bake_properties())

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
