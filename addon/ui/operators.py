"""Operators: Bake, Clear Cache, Compare with Cycles, and marking inputs editable.

``lightspeed.bake`` exports the viewport depsgraph and bakes it in the compiler service.
Invoked from the UI it runs modally (progress in the status bar and the panel, Esc
cancels); executed from a script or in background mode it waits, so the next line of
the script finds the cache.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from typing import Any

import bpy
import numpy as np
from bpy.props import StringProperty

from ..engine import bake_job as bj
from ..engine import settings
from ..engine import viewport
from ..engine.updates import editable_paths

#: The last operator bake and comparison, for the panel (plain data only).
LAST: dict[str, Any] = {"bake": None, "compare": None}


def _export_and_submit(context: Any) -> bj.BakeJob:
    from ..engine.export import export_scene

    scene = context.scene
    dg = context.evaluated_depsgraph_get()
    snap = export_scene(dg)
    editable = editable_paths(bpy.data.materials)
    options = settings.bake_options(settings.settings_of(scene), editable,
                                    viewport.render_size(scene), True)
    return bj.submit(bj.SERVICE, snap, options, viewport.scene_cache_root(scene))


def _job_report(job: bj.BakeJob) -> dict[str, Any]:
    st = job.state
    return {"state": st.state, "message": st.message, "cache": job.cache_dir,
            "progress": st.progress, "stage": st.stage}


class LIGHTSPEED_OT_bake(bpy.types.Operator):
    """Bake the scene for Lightspeed in the compiler service (the viewport's cache)"""

    bl_idname = "lightspeed.bake"
    bl_label = "Bake"
    bl_options = {"REGISTER"}

    _timer: Any = None
    _job: bj.BakeJob | None = None

    def execute(self, context: Any) -> set[str]:
        """Script/background: bake and wait."""
        job = _export_and_submit(context)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            st = job.wait(on_progress=lambda s: wm.progress_update(int(s.progress * 100)))
        finally:
            wm.progress_end()
        return self._done(job, st)

    def invoke(self, context: Any, event: Any) -> set[str]:
        """UI: bake in the background and follow it modally."""
        if bpy.app.background:
            return self.execute(context)
        self._job = _export_and_submit(context)
        LAST["bake"] = _job_report(self._job)
        if self._job.state.finished:
            return self._done(self._job, self._job.state)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context: Any, event: Any) -> set[str]:
        """Follow the job; Esc cancels it."""
        job = self._job
        if event.type == "ESC":
            job.cancel()
        elif event.type != "TIMER":
            return {"PASS_THROUGH"}
        st = job.poll()
        LAST["bake"] = _job_report(job)
        context.window_manager.progress_update(int(st.progress * 100))
        for area in context.screen.areas if context.screen else []:
            if area.type == "PROPERTIES":
                area.tag_redraw()
        if not st.finished:
            return {"PASS_THROUGH"}
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        return self._done(job, st)

    def _done(self, job: bj.BakeJob, st: bj.JobState) -> set[str]:
        LAST["bake"] = _job_report(job)
        if st.state != "done":
            self.report({"ERROR"}, f"Lightspeed bake {st.state}: {st.message}")
            return {"CANCELLED"}
        for vs in viewport.live_sessions():
            vs.needs_sync = True  # the viewport picks up the new cache
        self.report({"INFO"}, f"Lightspeed: baked {job.cache_dir}")
        return {"FINISHED"}


class LIGHTSPEED_OT_clear_cache(bpy.types.Operator):
    """Delete this scene's Lightspeed caches (the next preview or render bakes again)"""

    bl_idname = "lightspeed.clear_cache"
    bl_label = "Clear Cache"
    bl_options = {"REGISTER"}

    def execute(self, context: Any) -> set[str]:
        """Remove every cache directory under the scene's cache folder."""
        root = viewport.scene_cache_root(context.scene)
        removed = 0
        if os.path.isdir(root):
            for name in os.listdir(root):
                path = os.path.join(root, name)
                # Only what we wrote: caches (manifest of ours) and snapshot files.
                if name == ".snapshots" or bj.cache_ready(path):
                    shutil.rmtree(path, ignore_errors=True)
                    removed += 1
        for vs in viewport.live_sessions():
            vs.needs_sync = True
        self.report({"INFO"}, f"Lightspeed: removed {removed} cache(s) from {root}")
        return {"FINISHED"}


class LIGHTSPEED_OT_compare_cycles(bpy.types.Operator):
    """Render the scene with Cycles (direct lighting, matched settings) in the background
and show the error of Lightspeed's final image as a heat map"""

    bl_idname = "lightspeed.compare_cycles"
    bl_label = "Compare with Cycles"
    bl_options = {"REGISTER"}

    def execute(self, context: Any) -> set[str]:
        """Lightspeed final image vs a Cycles subprocess render; heat map image."""
        from lightspeed.compiler.cycles import CyclesError, render_cycles
        from lightspeed.compiler.imageio import read_image
        from lightspeed.compiler.metrics import compare_images, heatmap

        from ..engine.render_final import final_image

        scene = context.scene
        wm = context.window_manager
        wm.progress_begin(0, 100)
        tmp = tempfile.mkdtemp(prefix="lightspeed-compare-")
        try:
            wm.progress_update(5)
            image, _passes, _info = final_image(context.evaluated_depsgraph_get())
            wm.progress_update(40)
            blend = os.path.join(tmp, "scene.blend")
            bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True, check_existing=False)
            out = os.path.join(tmp, "cycles.exr")
            h, w = image.shape[:2]
            report = render_cycles(blend, out, spp=max(16, scene.cycles.samples)
                                   if hasattr(scene, "cycles") else 64, res=(w, h))
            wm.progress_update(90)
            ref = read_image(out)
            metrics = compare_images(image, ref)
            heat = heatmap(image, ref)
            _show_image("Lightspeed vs Cycles", heat)
            LAST["compare"] = {**metrics, "cycles_spp": report.get("spp"),
                               "cycles_s": report.get("render_s")}
        except (CyclesError, RuntimeError, OSError) as exc:
            self.report({"ERROR"}, f"Lightspeed compare: {' '.join(str(exc).split())}")
            return {"CANCELLED"}
        finally:
            wm.progress_end()
            shutil.rmtree(tmp, ignore_errors=True)
        m = LAST["compare"]
        self.report({"INFO"}, f"Lightspeed vs Cycles: mean {m['mean_8bit_pct']:.3f} %, "
                    f"p99 {m['p99_8bit_pct']:.3f} % of 8-bit, rmse {m['rmse']:.4g}; "
                    f"heat map in image 'Lightspeed vs Cycles'")
        return {"FINISHED"}


def _show_image(name: str, rgb: np.ndarray) -> Any:
    """Put an RGB(A) row-0-at-top float image into ``bpy.data.images[name]``."""
    h, w = rgb.shape[:2]
    img = bpy.data.images.get(name)
    if img is None or tuple(img.size) != (w, h):
        if img is not None:
            bpy.data.images.remove(img)
        img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True)
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[..., :3] = rgb[..., :3]
    img.pixels.foreach_set(rgba[::-1].ravel())  # Blender's rows go bottom-up
    img.update()
    return img


class LIGHTSPEED_OT_toggle_editable(bpy.types.Operator):
    """Mark this node input editable (relit live) or baked"""

    bl_idname = "lightspeed.toggle_editable"
    bl_label = "Toggle Editable Input"
    bl_options = {"REGISTER", "UNDO"}

    material: StringProperty()
    node: StringProperty()
    socket: StringProperty()

    def execute(self, context: Any) -> set[str]:
        """Add or remove the entry."""
        mat = bpy.data.materials.get(self.material)
        node = mat.node_tree.nodes.get(self.node) if mat and mat.node_tree else None
        sock = next((s for s in node.inputs if s.identifier == self.socket), None) \
            if node else None
        if sock is None:
            self.report({"ERROR"}, f"material '{self.material}' has no input "
                        f"'{self.node}.{self.socket}'")
            return {"CANCELLED"}
        props = mat.lightspeed
        i = props.find(self.node, self.socket)
        if i >= 0:
            props.editable.remove(i)
        else:
            item = props.editable.add()
            item.node, item.socket = self.node, self.socket
            item.name = f"{mat.name}.{node.name}.{sock.name}"
        mat.update_tag()  # the viewport re-bakes with the new editable set
        return {"FINISHED"}


classes = (LIGHTSPEED_OT_bake, LIGHTSPEED_OT_clear_cache, LIGHTSPEED_OT_compare_cycles,
           LIGHTSPEED_OT_toggle_editable)
