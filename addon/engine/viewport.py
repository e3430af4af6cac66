"""The interactive viewport: depsgraph updates in, relit pixels on screen.

:class:`ViewportSession` is what one rendered 3D viewport runs.  Its parts:

* ``view_update(depsgraph)`` (Blender's ``RenderEngine.view_update``) returns quickly:
  it reads the depsgraph's updates, turns light changes and editable material-input
  changes into edits for the relighting worker (:mod:`.relight`), and only *notes*
  re-bake reasons.  The slow part (a full export, the scene key, submitting a bake)
  runs from :meth:`ViewportSession.poll`, a ``bpy.app.timers`` tick outside depsgraph
  evaluation.
* ``poll()`` also follows the bake job and, when it is done, loads the new cache into
  the worker, diffed against the current lights, so edits made during the bake stay.
* ``view_draw`` uploads the newest finished level into a ``gpu.types.GPUTexture``
  and draws it inside ``bind_display_space_shader`` (Blender's colour management), then
  the status line with ``blf``; it calls ``tag_redraw()`` while levels are still to
  come.  The last good image stays on screen while a re-bake runs or after a failure.

What the artist sees: in the camera view (Numpad 0) the relit image fills the camera
frame exactly, at the camera's resolution (times the preview scale), whatever the
viewport's size.  In any other view the last image is drawn fitted into the viewport,
with the line "Lightspeed previews the camera view: press Numpad 0" -- a lighting preview
is the camera's picture, and keeping it visible while the artist navigates to place a
light is more useful than a blank viewport.
"""

from __future__ import annotations

import threading
import time
import traceback
import weakref
from typing import Any

import bpy

from . import bake_job as bj
from .relight import RelightWorker
from .settings import bake_options, settings_of
from .updates import (Target, carry_frozen, diff_targets, editable_paths, frozen_lights,
                      material_state, read_lights, read_material, read_updates,
                      read_view_state, scene_key, sort_updates, view_reasons)

CAMERA_VIEW_HINT = "Lightspeed previews the camera view: press Numpad 0"
_TICK_S = 0.1
_LIVE: "weakref.WeakSet[ViewportSession]" = weakref.WeakSet()
_STRONG: list["ViewportSession"] = []  # sessions without an engine (scripts, tests)


# --------------------------------------------------------------------------- settings


def render_size(scene: Any) -> tuple[int, int]:
    """The render resolution after its percentage."""
    r = scene.render
    pct = r.resolution_percentage
    return max(1, r.resolution_x * pct // 100), max(1, r.resolution_y * pct // 100)


def relight_options(scene: Any) -> dict[str, Any]:
    """Worker settings: light samples (0 = the runtime's default), shadow mode and
    shadow device ("auto", "cpu" or "gpu": where shadow rays are traced)."""
    p = scene.lightspeed
    return {"light_samples": p.light_samples or None, "shadow_mode": p.shadow_mode.lower(),
            "shadow_device": p.shadow_device.lower()}


def scene_cache_root(scene: Any) -> str:
    """The scene's cache root as an absolute path."""
    return bj.cache_root(scene.lightspeed.cache_root, bpy.data.filepath)


# --------------------------------------------------------------------------- session


class ViewportSession:
    """One viewport's relighting: updates -> edits/bakes, worker, what to draw."""

    def __init__(self, engine: Any = None) -> None:
        self.worker: RelightWorker | None = None
        self.worker_options: dict[str, Any] = {}
        self.job: bj.BakeJob | None = None
        self.cache_dir = ""
        self.key = ""
        self.options: dict[str, Any] = {}
        self.editable: list[str] = []
        self.target: Target | None = None
        self.view: Any = None
        self.material_digests: dict[str, str] = {}
        self.pending_reasons: list[str] = []  # re-bake reasons awaiting the key check
        self.needs_sync = True  # first update: full export
        self.state = "starting"  # starting, baking, rebaking, ready, error
        self.message = ""
        self.stats: dict[str, int] = {"updates": 0, "edits": 0, "rebakes": 0,
                                      "rebake_checks": 0, "ignored": 0}
        self.last_edits: list[Any] = []
        self.texture: Any = None
        self._texture_serial = -1
        self._lock = threading.Lock()
        self._closed = False
        _LIVE.add(self)
        if engine is None:
            _STRONG.append(self)
        ensure_timer()

    # ---- view_update: quick

    def view_update(self, depsgraph: Any) -> None:
        """Sort the depsgraph's updates: edits now, re-bake reasons for :meth:`poll`."""
        if self._closed:
            return
        try:
            self._view_update(depsgraph)
        except Exception as exc:  # never let an update crash Blender's UI
            traceback.print_exc()
            self.state, self.message = "error", f"update failed: {_one_line(exc)}"

    def _view_update(self, depsgraph: Any) -> None:
        scene = depsgraph.scene
        self.stats["updates"] += 1
        if self.needs_sync or self.target is None:
            self.needs_sync = True
            return
        if relight_options(scene) != self.worker_options:
            self._ensure_worker(scene)  # shadow settings or quality changed: same cache
        editable = editable_paths(bpy.data.materials)
        options = bake_options(settings_of(scene), editable, render_size(scene), True)
        view = read_view_state(depsgraph, options)
        plan = sort_updates(read_updates(depsgraph),
                            camera=scene.camera.name if scene.camera else "")
        reasons = plan.rebake + view_reasons(self.view, view)
        self.view = view
        if editable != self.editable:
            reasons.append("the editable material inputs changed")
        values = dict(self.target.material_values)
        names = set(self.material_digests) if plan.all_materials else plan.materials
        for name in sorted(names):
            got = read_material(depsgraph, name)
            if got is None:
                continue
            digest, vals = material_state(got[0], got[1], editable)
            if self.material_digests.get(name, digest) != digest:
                reasons.append(f"material '{name}' changed")
            values.update(vals)
        lights = read_lights(depsgraph) if plan.lights_changed else self.target.lights
        frozen = frozen_lights(depsgraph)
        new = carry_frozen(self.target, Target(lights, values, frozen))
        edits = diff_targets(self.target, new)
        self.target = new
        if edits:
            self.stats["edits"] += len(edits)
            self.last_edits = edits
            if self.worker is not None:
                self.worker.submit(edits)
        if reasons:
            self.pending_reasons.extend(r for r in reasons if r not in self.pending_reasons)
        elif plan.empty and not edits:
            self.stats["ignored"] += 1

    # ---- poll: the timer's work, on the main thread outside depsgraph evaluation

    def poll(self, depsgraph: Any = None) -> bool:
        """Do the slow part (export, key check, bake submit/follow); True: redraw."""
        if self._closed:
            return False
        redraw = False
        try:
            dg = depsgraph or bpy.context.evaluated_depsgraph_get()
            if self.needs_sync or self.pending_reasons:
                self._sync(dg)
                redraw = True
            redraw |= self._follow_job(dg)
        except Exception as exc:
            traceback.print_exc()
            self.state, self.message = "error", _one_line(exc)
            redraw = True
        return redraw

    def _sync(self, dg: Any) -> None:
        """Full export; bake (or load) when the scene key differs from the cache's."""
        from .export import export_scene

        reasons, self.pending_reasons = self.pending_reasons, []
        self.needs_sync = False
        scene = dg.scene
        self.stats["rebake_checks"] += 1
        editable = editable_paths(bpy.data.materials)
        options = bake_options(settings_of(scene), editable, render_size(scene), True)
        # The viewport depsgraph; motion blur steps the frame, which is allowed here.
        snap = export_scene(dg)
        key = scene_key(snap, editable)
        self.view = read_view_state(dg, options)
        self.material_digests = {
            name: material_state(m, snap.node_groups, editable)[0]
            for name, m in snap.materials.items()}
        fresh = Target({lt.name: lt for lt in snap.lights},
                       material_state_values(snap, editable), frozen_lights(dg))
        old_target = self.target
        self.target = carry_frozen(old_target, fresh)
        self.editable = editable
        root = scene_cache_root(scene)
        cache_dir = bj.cache_dir_for(key, options, root)
        self._ensure_worker(scene)
        if cache_dir == self.cache_dir and self.worker is not None:
            if old_target is not None:  # key unchanged: whatever changed is an edit
                self.worker.submit(diff_targets(old_target, self.target))
            if self.state != "error":
                self.state, self.message = "ready", ""
            return
        self.key, self.options = key, options
        if bj.cache_ready(cache_dir):
            self._load(cache_dir)
            return
        if self.job is not None and self.job.cache_dir == cache_dir \
                and not self.job.state.finished:
            return  # that bake is already running
        if self.job is not None and not self.job.state.finished:
            self.job.cancel()  # superseded (the service would do it too)
        self.stats["rebakes"] += 1
        self.state = "rebaking" if self.cache_dir else "baking"
        self.message = "; ".join(reasons) if reasons else ""
        self.job = bj.submit(bj.SERVICE, snap, options, root)
        if self.job.state.finished:  # failed to submit
            self.state, self.message = "error", self.job.state.message

    def _ensure_worker(self, scene: Any) -> None:
        opts = relight_options(scene)
        if self.worker is not None and self.worker.alive and opts == self.worker_options:
            return
        if self.worker is not None:
            self.worker.stop()
        self.worker_options = opts
        self.worker = RelightWorker(**opts).start()
        if self.cache_dir:  # settings changed: relight the same cache anew
            self.worker.load(self.cache_dir, self.target)

    def _load(self, cache_dir: str) -> None:
        self.cache_dir = cache_dir
        if self.worker is not None:
            self.worker.load(cache_dir, self.target)
        self.state, self.message = "ready", ""

    def _follow_job(self, dg: Any) -> bool:
        job = self.job
        if job is None:
            return False
        before = (job.state.state, job.state.progress)
        st = job.poll()
        if st.state == "done":
            self.job = None
            self._load(job.cache_dir)
            return True
        if st.finished:
            self.job = None
            self.state = "error"
            self.message = st.message or f"bake {st.state}"
            return True
        return before != (st.state, st.progress)

    # ---- what to show

    def status_line(self) -> str:
        """One line for the viewport overlay and ``update_stats``."""
        job = self.job
        if job is not None and not job.state.finished:
            pct = int(round(job.state.progress * 100))
            what = "Re-baking" if self.state == "rebaking" else "Baking"
            line = f"{what} {pct}%"
            if job.state.stage:
                line += f" ({job.state.stage})"
            if self.message:
                line += f": {self.message}"
            return line
        w = self.worker.status if self.worker is not None else None
        if self.state == "error":
            return f"Error: {self.message}"
        if w is not None and w.state in ("error", "needs_rebake"):
            return ("Needs a re-bake: " if w.state == "needs_rebake" else "Error: ") + w.message
        frame = self.worker.latest() if self.worker is not None else None
        if frame is None:
            return "Loading cache" if self.cache_dir else "Starting"
        ms = frame.timings.get("total_s", 0.0) * 1000.0
        return f"Level {frame.level + 1}/4 in {ms:.1f} ms"

    def busy(self) -> bool:
        """Whether more is coming soon (levels to refine, a cache being loaded)."""
        if self.worker is None:
            return False
        st = self.worker.status.state
        frame = self.worker.latest()
        return st in ("loading", "rendering") or (frame is not None and not frame.final
                                                   and st not in ("error", "needs_rebake"))

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Scripts and tests: poll until the bake is loaded and the last level is out."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.poll()
            w = self.worker
            if self.state == "error":
                return False
            frame = w.latest() if w is not None else None
            # The worker must have taken the current cache (a load may still be queued).
            if self.job is None and frame is not None and frame.cache_dir == self.cache_dir \
                    and frame.final and w.status.state in ("idle", "needs_rebake", "error"):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        """Stop the worker (its GL is released on its own thread); forget the texture."""
        if self._closed:
            return
        self._closed = True
        if self.worker is not None:
            self.worker.stop()
            self.worker = None
        self.texture = None
        _LIVE.discard(self)
        if self in _STRONG:
            _STRONG.remove(self)


def material_state_values(snap: Any, editable: list[str]) -> dict[str, Any]:
    """Editable input values of every material of a snapshot."""
    from .updates import material_values

    return material_values(snap.materials.values(), editable)


# --------------------------------------------------------------------------- registry


def live_sessions() -> list[ViewportSession]:
    """Every open viewport session (for the panel and unregister)."""
    return [s for s in list(_LIVE) if not s._closed]


def close_all() -> None:
    """Close every session (file load, add-on unregister)."""
    for s in live_sessions():
        s.close()
    _STRONG.clear()


def _tick() -> float | None:
    sessions = live_sessions()
    if not sessions:
        return None  # the timer ends with the last session
    redraw = False
    for s in sessions:
        redraw |= s.poll()
        redraw |= s.busy()
    if redraw:
        _tag_viewports()
    return _TICK_S


def ensure_timer() -> None:
    """Start the polling timer if it is not running."""
    if not bpy.app.timers.is_registered(_tick):
        bpy.app.timers.register(_tick, first_interval=_TICK_S, persistent=False)


def stop_timer() -> None:
    """Stop the polling timer."""
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)


def _tag_viewports() -> None:
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return
    for window in wm.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


# --------------------------------------------------------------------------- engine glue


def view_update(engine: Any, context: Any, depsgraph: Any) -> None:
    """``RenderEngine.view_update``: create the session once, then sort updates."""
    vs = engine_session(engine)
    vs.view_update(depsgraph)
    if vs.needs_sync:
        engine.update_stats("Lightspeed", "Exporting")


def engine_session(engine: Any) -> ViewportSession:
    """The engine instance's viewport session (made on first use)."""
    vs = getattr(engine, "_lightspeed_viewport", None)
    if vs is None or vs._closed:
        vs = ViewportSession(engine)
        engine._lightspeed_viewport = vs
    return vs


def _camera_rect(context: Any, scene: Any) -> tuple[float, float, float, float] | None:
    """The camera frame in region pixels (x, y, width, height), in camera view."""
    from bpy_extras.view3d_utils import location_3d_to_region_2d

    cam = scene.camera
    rv3d = context.region_data
    if cam is None or rv3d is None or rv3d.view_perspective != "CAMERA":
        return None
    mw = cam.matrix_world
    pts = [location_3d_to_region_2d(context.region, rv3d, mw @ v)
           for v in cam.data.view_frame(scene=scene)]
    if any(p is None for p in pts):
        return None
    xs, ys = [p.x for p in pts], [p.y for p in pts]
    return min(xs), min(ys), max(xs) - min(xs), max(ys) - min(ys)


def fit_rect(region_w: int, region_h: int, img_w: int, img_h: int
             ) -> tuple[float, float, float, float]:
    """The largest rectangle of the image's aspect centred in the region."""
    s = min(region_w / max(img_w, 1), region_h / max(img_h, 1))
    w, h = img_w * s, img_h * s
    return (region_w - w) / 2.0, (region_h - h) / 2.0, w, h


def view_draw(engine: Any, context: Any, depsgraph: Any) -> None:
    """``RenderEngine.view_draw``: newest level -> GPUTexture -> display-space quad."""
    import gpu
    from gpu_extras.presets import draw_texture_2d

    vs = engine_session(engine)
    scene = depsgraph.scene
    region = context.region
    frame = vs.worker.latest() if vs.worker is not None else None
    if frame is not None:
        h, w = frame.image.shape[:2]
        if vs._texture_serial != frame.serial or vs.texture is None:
            # GPU rows go bottom-up; the runtime's row 0 is the top.
            flat = frame.image[::-1].ravel()
            buf = gpu.types.Buffer("FLOAT", flat.size, flat)
            vs.texture = gpu.types.GPUTexture((w, h), format="RGBA32F", data=buf)
            vs._texture_serial = frame.serial
        rect = _camera_rect(context, scene)
        in_camera = rect is not None
        if rect is None:
            rect = fit_rect(region.width, region.height, w, h)
        gpu.state.blend_set("ALPHA_PREMULT")
        engine.bind_display_space_shader(scene)
        draw_texture_2d(vs.texture, (rect[0], rect[1]), rect[2], rect[3])
        engine.unbind_display_space_shader()
        gpu.state.blend_set("NONE")
    else:
        in_camera = _camera_rect(context, scene) is not None
    line = vs.status_line()
    engine.update_stats("Lightspeed", line)
    _draw_text(region, [line] + ([] if in_camera else [CAMERA_VIEW_HINT]))
    if vs.busy() or frame is None:
        engine.tag_redraw()


def _draw_text(region: Any, lines: list[str]) -> None:
    import blf

    font = 0
    size = 13 * bpy.context.preferences.system.ui_scale
    blf.size(font, size)
    blf.color(font, 1.0, 1.0, 1.0, 0.9)
    blf.enable(font, blf.SHADOW)
    blf.shadow(font, 3, 0.0, 0.0, 0.0, 0.8)
    y = region.height - 2.2 * size
    for text in lines:
        blf.position(font, 1.2 * size, y, 0)
        blf.draw(font, text)
        y -= 1.5 * size
    blf.disable(font, blf.SHADOW)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
