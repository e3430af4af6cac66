"""Panels shown when the render engine is Lightspeed, and Blender's own panels we reuse.

* Render properties > Lightspeed: preview resolution, samples, shading rate,
  transparency depth/threshold, shadows (mode, light samples), memory budget, cache
  folder; Bake / Clear Cache / Compare with Cycles.
* Render properties > Lightspeed > Status: baking x %, re-baking (and why), errors,
  the cache's statistics and bake timings, the last relight level and its time, the
  last edits.
* Material properties > Lightspeed Editable Inputs: every unlinked input of every
  node, with a checkbox: checked inputs stay editable after the bake.
* Light properties > Lightspeed: Freeze.

Blender's standard light, material, world, light-group and film panels are shown for
our engine by adding "LIGHTSPEED" to their ``COMPAT_ENGINES`` (only those that exist in
this Blender; removed again on unregister).
"""

from __future__ import annotations

from typing import Any

import bpy

from ..engine import bake_job as bj
from ..engine import viewport
from . import operators

ENGINE = "LIGHTSPEED"

#: Blender/Cycles panels that make sense for our engine (missing ones are skipped).
STANDARD_PANELS = (
    "DATA_PT_context_light", "CYCLES_LIGHT_PT_light", "CYCLES_LIGHT_PT_nodes",
    "CYCLES_LIGHT_PT_beam_shape", "DATA_PT_custom_props_light", "DATA_PT_light_animation",
    "EEVEE_MATERIAL_PT_context_material", "CYCLES_MATERIAL_PT_surface",
    "MATERIAL_PT_custom_props", "MATERIAL_PT_animation",
    "WORLD_PT_context_world", "CYCLES_WORLD_PT_surface",
    "CYCLES_OBJECT_PT_lightgroup", "CYCLES_OBJECT_PT_visibility",
    "CYCLES_RENDER_PT_passes_lightgroups", "CYCLES_RENDER_PT_film_pixel_filter",
    "CYCLES_RENDER_PT_film_transparency", "CYCLES_RENDER_PT_motion_blur",
    "DATA_PT_camera_dof", "DATA_PT_camera_dof_aperture",
)
_ADDED: list[str] = []  # the panels we added ourselves to (only those are undone)


class LightspeedPanel:
    """Mixin: shown only when the scene's engine is Lightspeed."""

    COMPAT_ENGINES = {ENGINE}

    @classmethod
    def poll(cls, context: Any) -> bool:
        """Only for our engine."""
        return context.engine in cls.COMPAT_ENGINES


class LIGHTSPEED_PT_render(LightspeedPanel, bpy.types.Panel):
    """Bake and relighting settings."""

    bl_label = "Lightspeed"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"

    def draw(self, context: Any) -> None:
        """Settings and the three actions."""
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        p = context.scene.lightspeed
        col = layout.column(align=True)
        col.prop(p, "resolution_scale")
        col.prop(p, "samples")
        col.prop(p, "adaptive_spp")
        col.prop(p, "shading_rate")
        col.prop(p, "detail_tolerance")
        col = layout.column(align=True, heading="Transparency")
        col.prop(p, "max_layers", text="Depth")
        col.prop(p, "opacity_threshold", text="Threshold")
        col = layout.column(align=True, heading="Shadows")
        col.prop(p, "shadow_mode", text="Mode")
        col.prop(p, "shadow_device", text="Device")
        col.prop(p, "light_samples", text="Quality")
        col = layout.column(align=True)
        col.prop(p, "memory_budget_mb")
        col.prop(p, "half_channels")
        col.prop(p, "seed")
        layout.prop(p, "cache_root")
        row = layout.row(align=True)
        row.operator(operators.LIGHTSPEED_OT_bake.bl_idname, icon="RENDER_STILL")
        row.operator(operators.LIGHTSPEED_OT_clear_cache.bl_idname, icon="TRASH")
        layout.operator(operators.LIGHTSPEED_OT_compare_cycles.bl_idname, icon="IMAGE_DATA")


class LIGHTSPEED_PT_status(LightspeedPanel, bpy.types.Panel):
    """What the preview is doing; cache statistics and timings."""

    bl_label = "Status"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"
    bl_parent_id = "LIGHTSPEED_PT_render"

    def draw(self, context: Any) -> None:
        """State line, cache statistics, last level, last edits, notes."""
        layout = self.layout
        sessions = viewport.live_sessions()
        bake = operators.LAST.get("bake")
        if bake and bake["state"] not in ("done",):
            if bake["state"] in ("queued", "running"):
                layout.label(text=f"Baking {int(bake['progress'] * 100)}% {bake['stage']}",
                             icon="TIME")
            else:
                layout.label(text=f"Bake {bake['state']}: {bake['message']}", icon="ERROR")
        if not sessions:
            layout.label(text="No viewport preview (set the viewport to Rendered)",
                         icon="INFO")
        for vs in sessions:
            line = vs.status_line()
            icon = "ERROR" if line.startswith(("Error", "Needs")) else "INFO"
            layout.label(text=line, icon=icon)
            if vs.worker is not None:
                for note in vs.worker.notes:
                    layout.label(text=note, icon="INFO")
                log = vs.worker.status.edit_log[-3:]
                if log:
                    box = layout.box()
                    box.label(text=f"Edits relit: {vs.worker.status.edits_applied}")
                    for e in log:
                        box.label(text=e)
            if vs.cache_dir:
                _cache_box(layout, vs.cache_dir)
        cmp = operators.LAST.get("compare")
        if cmp:
            box = layout.box()
            box.label(text="Compared with Cycles", icon="IMAGE_DATA")
            box.label(text=f"mean {cmp['mean_8bit_pct']:.3f} %  p99 {cmp['p99_8bit_pct']:.3f} % "
                      "of 8-bit")
            box.label(text=f"rmse {cmp['rmse']:.4g}, Cycles {cmp.get('cycles_spp')} spp in "
                      f"{cmp.get('cycles_s') or 0:.1f} s")


def _cache_box(layout: Any, cache_dir: str) -> None:
    s = bj.cache_summary(cache_dir)
    if not s:
        return
    box = layout.box()
    res = s.get("resolution") or ["?", "?"]
    box.label(text=f"Cache {res[0]}x{res[1]}, {s['bytes'] / 2**20:.1f} MB", icon="FILE_CACHE")
    box.label(text=f"Shading samples {s.get('shading_samples')}, IFB entries "
              f"{s.get('ifb_entries')} for {s.get('subpixel_samples')} subpixels")
    t = s.get("timings", {})
    total = t.get("total_s")
    if total is not None:
        box.label(text=f"Bake {total:.2f} s, {s.get('materials')} materials")
    for d in s.get("diagnostics", [])[:3]:
        box.label(text=d, icon="ERROR")


class LIGHTSPEED_PT_material(LightspeedPanel, bpy.types.Panel):
    """Which node inputs stay editable after the bake."""

    bl_label = "Lightspeed Editable Inputs"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "material"

    @classmethod
    def poll(cls, context: Any) -> bool:
        """Our engine and a material with nodes."""
        mat = getattr(context, "material", None)
        return super().poll(context) and mat is not None and mat.node_tree is not None

    def draw(self, context: Any) -> None:
        """One checkbox per unlinked input, grouped by node."""
        layout = self.layout
        mat = context.material
        props = mat.lightspeed
        layout.label(text="Checked inputs are relit live; others are baked.")
        for node in mat.node_tree.nodes:
            inputs = [s for s in node.inputs if not s.is_linked and s.enabled
                      and hasattr(s, "default_value") and s.type != "SHADER"]
            if not inputs:
                continue
            box = layout.box()
            box.label(text=node.label or node.name)
            col = box.column(align=True)
            for s in inputs:
                on = props.find(node.name, s.identifier) >= 0
                op = col.operator(operators.LIGHTSPEED_OT_toggle_editable.bl_idname,
                                  text=s.name, depress=on,
                                  icon="CHECKBOX_HLT" if on else "CHECKBOX_DEHLT",
                                  emboss=False)
                op.material, op.node, op.socket = mat.name, node.name, s.identifier


class LIGHTSPEED_PT_light(LightspeedPanel, bpy.types.Panel):
    """Per-light preview options."""

    bl_label = "Lightspeed"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "data"

    @classmethod
    def poll(cls, context: Any) -> bool:
        """Our engine and a light."""
        return super().poll(context) and getattr(context, "light", None) is not None

    def draw(self, context: Any) -> None:
        """Freeze."""
        self.layout.prop(context.light.lightspeed, "freeze")


classes = (LIGHTSPEED_PT_render, LIGHTSPEED_PT_status, LIGHTSPEED_PT_material,
           LIGHTSPEED_PT_light)


def add_to_standard_panels() -> list[str]:
    """Show Blender's own panels for our engine; returns the names changed."""
    for name in STANDARD_PANELS:
        cls = getattr(bpy.types, name, None)
        engines = getattr(cls, "COMPAT_ENGINES", None)
        if isinstance(engines, set) and ENGINE not in engines:
            engines.add(ENGINE)
            _ADDED.append(name)
    return list(_ADDED)


def remove_from_standard_panels() -> None:
    """Undo :func:`add_to_standard_panels`."""
    while _ADDED:
        cls = getattr(bpy.types, _ADDED.pop(), None)
        engines = getattr(cls, "COMPAT_ENGINES", None)
        if isinstance(engines, set):
            engines.discard(ENGINE)
