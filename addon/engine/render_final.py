"""F12 and batch renders: bake through the service (waiting), relight at full refinement.

``render(engine, depsgraph)`` is ``RenderEngine.render``:

1. export the render depsgraph (``frame_set`` of the engine drives motion blur);
2. find the cache from the scene key; if there is none, bake it through the compiler
   service and wait, with ``update_progress``/``update_stats`` and ``test_break()``
   cancelling the job (Esc in the render window);
3. relight on a short-lived worker thread with its own EGL context (never Blender's):
   the cache's lights are edited to the scene's current ones, level 3 (full);
4. write Combined (``rect.foreach_set``, rows bottom-up) and one ``Combined_<group>``
   pass per light group of the view layer (``view_layer.lightgroups``, lights assigned
   with ``object.lightgroup``), the image of the group's lights without background.

Failures are reported with ``engine.report`` and in the render window's stats; Blender
keeps running.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import bake_job as bj
from .relight import LEVELS, RelightWorker, render_lights
from .updates import Target, editable_paths, material_values, scene_key

PASS_PREFIX = "Combined_"


def lightgroup_passes(view_layer: Any) -> list[str]:
    """Pass names of a view layer's light groups."""
    groups = getattr(view_layer, "lightgroups", None) or []
    return [PASS_PREFIX + lg.name for lg in groups]


def update_render_passes(engine: Any, scene: Any, render_layer: Any) -> None:
    """``RenderEngine.update_render_passes``: Combined plus the light-group passes."""
    engine.register_pass(scene, render_layer, "Combined", 4, "RGBA", "COLOR")
    view_layer = scene.view_layers.get(render_layer.name)
    if view_layer is not None:
        for name in lightgroup_passes(view_layer):
            engine.register_pass(scene, render_layer, name, 4, "RGBA", "COLOR")


def relight_final(cache_dir: str, target: Target, groups: dict[str, list[str]],
                  light_samples: int | None = None, shadow_mode: str | None = None,
                  timeout: float = 600.0, shadow_device: str | None = None
                  ) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """Full-quality image of a cache showing ``target``, and one image per light group.

    Runs on a worker thread with its own EGL context, released before returning.
    ``shadow_device``: where shadow rays are traced ("auto", "cpu", "gpu"; None: the
    Session's default).  Returns (combined RGBA, {group: RGBA}, notes: fallbacks taken
    and the session's ``backend_note``, which names the shadow device).
    """
    worker = RelightWorker(light_samples=light_samples, shadow_mode=shadow_mode,
                           shadow_device=shadow_device, name="lightspeed-final").start()
    try:
        worker.load(cache_dir, target)

        def work(session: Any) -> tuple[np.ndarray, dict[str, np.ndarray]]:
            image = session.render(LEVELS - 1).image.copy()
            passes = {g: render_lights(session, [n for n in names if n in session.lights])
                      for g, names in groups.items()}
            return image, passes

        image, passes = worker.call(work).result(timeout)
        status = worker.status
        if status.state == "needs_rebake":
            raise RuntimeError(status.message)
        return image, passes, list(worker.notes)
    finally:
        worker.stop()


def final_image(depsgraph: Any, *, frame_set: Any = None, progress: Any = None,
                test_break: Any = None, stats: Any = None
                ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, Any]]:
    """Export, bake if needed (waiting), relight: the final image of a depsgraph.

    Returns (image, light-group images, info with the cache directory and notes).
    Raises RuntimeError with a readable message when the bake or relight fails.
    """
    from .export import export_scene
    from .settings import bake_options, settings_of
    from .viewport import relight_options, render_size, scene_cache_root

    import bpy

    scene = depsgraph.scene
    say = stats or (lambda text: None)
    say("Exporting")
    snap = export_scene(depsgraph, frame_set=frame_set) if frame_set else \
        export_scene(depsgraph)
    editable = editable_paths(bpy.data.materials)
    options = bake_options(settings_of(scene), editable, render_size(scene), False)
    root = scene_cache_root(scene)
    key = scene_key(snap, editable)
    cache_dir = bj.cache_dir_for(key, options, root)
    info: dict[str, Any] = {"cache": cache_dir, "baked": False, "notes": []}
    if not bj.cache_ready(cache_dir):
        job = bj.submit(bj.SERVICE, snap, options, root)

        def on_progress(st: bj.JobState) -> None:
            if progress is not None:
                progress(0.9 * st.progress)
            say(f"Baking {int(st.progress * 100)}% {st.stage}")

        st = job.wait(on_progress=on_progress, test_break=test_break)
        if st.state != "done":
            raise RuntimeError(st.message or f"bake {st.state}")
        info["baked"] = True
    say("Relighting")
    target = Target({lt.name: lt for lt in snap.lights},
                    material_values(snap.materials.values(), editable))
    view_layer = depsgraph.view_layer
    groups = {g.name: [lt.name for lt in snap.lights if lt.lightgroup == g.name]
              for g in (getattr(view_layer, "lightgroups", None) or [])}
    opts = relight_options(scene)
    image, passes, notes = relight_final(cache_dir, target, groups, **opts)
    info["notes"] = notes
    if progress is not None:
        progress(1.0)
    return image, passes, info


def render(engine: Any, depsgraph: Any) -> None:
    """``RenderEngine.render`` (F12, animation and batch renders)."""
    scene = depsgraph.scene
    r = scene.render
    w = max(1, r.resolution_x * r.resolution_percentage // 100)
    h = max(1, r.resolution_y * r.resolution_percentage // 100)
    try:
        image, passes, info = final_image(
            depsgraph, frame_set=engine.frame_set, progress=engine.update_progress,
            test_break=engine.test_break,
            stats=lambda text: engine.update_stats("Lightspeed", text))
    except Exception as exc:  # reported; Blender keeps running
        msg = " ".join(str(exc).split()) or type(exc).__name__
        engine.report({"ERROR"}, f"Lightspeed: {msg}")
        engine.update_stats("Lightspeed", f"Error: {msg}")
        return
    if image.shape[:2] != (h, w):
        engine.report({"ERROR"}, f"Lightspeed: the cache is {image.shape[1]}x"
                      f"{image.shape[0]}, the render {w}x{h}; bake again")
        return
    layer_name = depsgraph.view_layer.name
    for g in passes:
        engine.add_pass(PASS_PREFIX + g, 4, "RGBA", layer=layer_name)
    result = engine.begin_result(0, 0, w, h, layer=layer_name)
    try:
        layer = result.layers[0]
        _write(layer.passes["Combined"], image)
        for g, img in passes.items():
            p = layer.passes.find_by_name(PASS_PREFIX + g, "")
            if p is not None:
                _write(p, img)
    finally:
        engine.end_result(result)
    for note in info.get("notes", []):
        engine.report({"INFO"}, f"Lightspeed: {note}")
    engine.update_stats("Lightspeed", "Done" + (" (baked)" if info.get("baked") else ""))


def _write(render_pass: Any, image: np.ndarray) -> None:
    """RGBA row-0-at-top image -> a render pass (Blender's rows go bottom-up)."""
    flat = np.ascontiguousarray(image[::-1], dtype=np.float32).reshape(-1)
    render_pass.rect.foreach_set(flat)
