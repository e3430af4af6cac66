"""The Lightspeed RenderEngine: a thin class that dispatches to ``addon/engine`` modules.

As Cycles' add-on does, the class only forwards: F12/batch renders to
:mod:`.render_final`, viewport updates and drawing to :mod:`.viewport`.  It holds one
reference, the viewport session, which it closes when Blender frees the engine.
"""

from __future__ import annotations

from typing import Any

import bpy

from . import render_final, viewport


class LightspeedRenderEngine(bpy.types.RenderEngine):
    """Interactive lighting preview after Lightspeed (SIGGRAPH 2007)."""

    bl_idname = "LIGHTSPEED"
    bl_label = "Lightspeed"
    bl_use_preview = False  # material/light previews would each need a bake
    bl_use_postprocess = True
    bl_use_shading_nodes_custom = False  # Blender's own shader node editor
    # Drawing uses Blender's gpu module inside view_draw, where its context is current;
    # the relighting has its own EGL context on its own thread.
    bl_use_gpu_context = False

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._lightspeed_viewport = None

    def __del__(self) -> None:
        # Stops the worker thread; it releases its own GL on that thread (never here).
        vs = getattr(self, "_lightspeed_viewport", None)
        if vs is not None:
            vs.close()

    def render(self, depsgraph: Any) -> None:
        """F12 / batch render."""
        render_final.render(self, depsgraph)

    def update_render_passes(self, scene: Any = None, renderlayer: Any = None) -> None:
        """Declare Combined and the light-group passes."""
        render_final.update_render_passes(self, scene, renderlayer)

    def view_update(self, context: Any, depsgraph: Any) -> None:
        """Depsgraph updates -> relighting edits (quick)."""
        viewport.view_update(self, context, depsgraph)

    def view_draw(self, context: Any, depsgraph: Any) -> None:
        """Draw the newest refinement level."""
        viewport.view_draw(self, context, depsgraph)
