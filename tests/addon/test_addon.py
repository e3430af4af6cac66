"""The Blender add-on end to end: register, bake through the service, F12, viewport edits.

One small scene (``blender_scenes/basic`` at 48x27, 4 spp) is built once per module and
baked once through ``bpy.ops.lightspeed.bake()`` (the compiler service, started on
demand); the tests then drive the real engine paths: ``bpy.ops.render.render`` with
engine LIGHTSPEED, the viewport's update sorting with the real depsgraph (through a
``depsgraph_update_post`` handler, where ``depsgraph.updates`` is filled), the
relighting worker thread, a killed service, a batch render of a saved .blend.  The bpy-free
logic (update sorting, edits, the worker's queue) is tested without Blender in
``test_updates.py`` and ``test_relight.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import bpy  # noqa: E402  (the bpy layer: never skipped)

from lightspeed.compiler.imageio import read_image, write_image  # noqa: E402

RES = (48, 27)
SPP = 4
TOL_REL = 1e-5  # F12 vs `lightspeed render` of the same cache: same GL program, same data


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def addon():
    """The add-on registered in the bpy module (unregistered, and checked, at the end)."""
    import lightspeed.addon as addon_pkg

    addon_pkg.register()
    yield addon_pkg
    addon_pkg.unregister()


@pytest.fixture(scope="module")
def scene(addon, tmp_path_factory):
    """basic at 48x27, 4 spp, baked once through ``bpy.ops.lightspeed.bake()``."""
    import blender_scenes

    root = tmp_path_factory.mktemp("addon")
    sc = blender_scenes.build("basic", str(root / "assets"))
    sc.render.resolution_x, sc.render.resolution_y = RES
    sc.lightspeed.samples = SPP
    sc.lightspeed.cache_root = str(root / "cache")
    assert bpy.ops.lightspeed.bake() == {"FINISHED"}
    from lightspeed.addon.ui.operators import LAST

    cache = LAST["bake"]["cache"]
    assert LAST["bake"]["state"] == "done" and os.path.isfile(os.path.join(cache,
                                                                           "manifest.json"))
    sc["test_root"] = str(root)
    sc["test_cache"] = cache
    return sc


def _render_f12(sc, path: str, fmt: str = "OPEN_EXR") -> None:
    sc.render.engine = "LIGHTSPEED"
    st = sc.render.image_settings
    # bpy 5.0: multilayer EXR is a media type ("OPEN_EXR_MULTILAYER" then follows).
    st.media_type = "MULTI_LAYER_IMAGE" if fmt == "OPEN_EXR_MULTILAYER" else "IMAGE"
    if fmt != "OPEN_EXR_MULTILAYER":
        st.file_format = fmt
    st.color_depth = "32"
    st.color_mode = "RGBA"
    sc.render.filepath = path
    assert bpy.ops.render.render(write_still=True) == {"FINISHED"}
    assert os.path.isfile(path), f"{path} was not written"


def _cli(*args: str) -> dict:
    exe = os.path.join(os.path.dirname(sys.executable), "lightspeed")
    proc = subprocess.run([exe, *args, "--json"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _check_close(new: np.ndarray, ref: np.ndarray, tol: float, where: str, tmp) -> None:
    err = float(np.abs(new - ref).max())
    bound = tol * max(float(np.abs(ref[..., :3]).max()), 1e-12)
    if err > bound:
        for name, img in (("new", new), ("reference", ref), ("diff", np.abs(new - ref))):
            write_image(str(tmp / f"{where}_{name}.exr"), img.astype(np.float32))
        pytest.fail(f"{where}: max abs {err:.3g} > {bound:.3g} (images in {tmp})")


# --------------------------------------------------------------------------- engine


def test_registered_engine_and_panels(addon, scene):
    """The engine, operators and our panels exist; Blender's panels accept the engine."""
    assert "LIGHTSPEED" in {getattr(c, "bl_idname", "") for c in
                           bpy.types.RenderEngine.__subclasses__()}
    assert hasattr(bpy.ops.lightspeed, "bake") and hasattr(scene, "lightspeed")
    assert "LIGHTSPEED" in bpy.types.DATA_PT_context_light.COMPAT_ENGINES
    assert "LIGHTSPEED" in bpy.types.EEVEE_MATERIAL_PT_context_material.COMPAT_ENGINES
    assert hasattr(bpy.types.Material, "lightspeed") and hasattr(bpy.types.Light,
                                                                 "lightspeed")


def test_f12_matches_cli_render_of_the_same_cache(scene, tmp_path):
    """F12 through the engine equals `lightspeed render` of the cache the bake made."""
    from lightspeed.addon.engine import bake_job

    before = bake_job.SERVICE.process.client().jobs() if bake_job.SERVICE.process else []
    out = str(tmp_path / "f12.exr")
    _render_f12(scene, out)
    after = bake_job.SERVICE.process.client().jobs() if bake_job.SERVICE.process else []
    assert len(after) == len(before), "F12 baked again instead of finding the cache"
    ref_path = str(tmp_path / "cli.exr")
    _cli("render", scene["test_cache"], "-o", ref_path, "--level", "3")
    new, ref = read_image(out), read_image(ref_path)
    assert new.shape == ref.shape == (RES[1], RES[0], 4)
    assert float(ref[..., :3].max()) > 0.01  # a lit image, not black
    _check_close(new, ref, TOL_REL, "f12", tmp_path)


_VIEW_DRAW_CHECK = r"""
import json, sys
import bpy, gpu
import numpy as np
from mathutils import Matrix

import lightspeed.addon as addon
from lightspeed.addon.engine import viewport
from lightspeed.addon.engine.relight import Frame, Status

addon.register()
sc = bpy.context.scene
sc.render.engine = "BLENDER_WORKBENCH"  # a GPU render makes bpy's gpu module usable
sc.render.resolution_x = sc.render.resolution_y = 8
bpy.ops.render.render()
sc.render.engine = "LIGHTSPEED"

h, w = 27, 48
yy, xx = np.mgrid[0:h, 0:w]
img = np.stack([xx / (w - 1), yy / (h - 1), np.full((h, w), 0.25), np.ones((h, w))],
               -1).astype(np.float32)  # row 0 at the top


class Worker:
    status = Status(state="idle")

    def latest(self):
        return Frame(img, 3, {"total_s": 0.002}, 1, "")

    def stop(self):
        pass


class Engine:
    stats = None

    def bind_display_space_shader(self, scene):
        pass

    def unbind_display_space_shader(self):
        pass

    def update_stats(self, a, b):
        self.stats = [a, b]

    def tag_redraw(self):
        pass


class Region:
    width, height = w, 161  # fitted at scale 1: rows 67..93 from the bottom


class RV3D:
    view_perspective = "PERSP"  # not the camera view: fitted, with the hint


class Context:
    region, region_data = Region(), RV3D()


class Depsgraph:
    scene = sc


engine = Engine()
vs = viewport.ViewportSession(engine)
vs.worker = Worker()
engine._lightspeed_viewport = vs
off = gpu.types.GPUOffScreen(Region.width, Region.height, format="RGBA32F")
with off.bind():
    fb = gpu.state.active_framebuffer_get()
    fb.clear(color=(0.0, 0.0, 0.0, 0.0))
    with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
        gpu.matrix.load_matrix(Matrix.Identity(4))
        gpu.matrix.load_projection_matrix(Matrix((
            (2.0 / Region.width, 0, 0, -1), (0, 2.0 / Region.height, 0, -1),
            (0, 0, 1, 0), (0, 0, 0, 1))))
        viewport.view_draw(engine, Context(), Depsgraph())
    got = np.array(fb.read_color(0, 0, Region.width, Region.height, 4, 0, "FLOAT")
                   .to_list(), dtype=np.float32).reshape(Region.height, Region.width, 4)
off.free()
vs.close()
drawn = got[67:67 + h][::-1]  # bottom-up rows back to row 0 at the top
err = float(np.abs(drawn[..., :3] - img[..., :3]).max())
addon.unregister()
print(json.dumps({"err": err, "stats": engine.stats}))
"""


def test_view_draw_puts_the_newest_level_on_screen(tmp_path):
    """view_draw uploads the newest frame and draws it upright, fitted in the region.

    Runs in a child process: bpy's gpu module draws in background mode only once a GPU
    render has made Blender's own context, which must not be current on the thread
    this test process's moderngl contexts use (DESIGN.md 6).  The display-space shader
    needs a live RenderEngine, so a stand-in binds nothing: this checks the upload, the
    row order, the placement and the status line, not the colour management (and not
    the blf text, which bpy draws nothing of in background mode).
    """
    script = tmp_path / "view_draw_check.py"
    script.write_text(_VIEW_DRAW_CHECK)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["err"] <= 2e-3, out  # float texture, no colour management: exact-ish
    assert out["stats"] == ["Lightspeed", "Level 4/4 in 2.0 ms"]


def test_lightgroup_pass(scene, tmp_path, monkeypatch):
    """A view-layer light group becomes a Combined_<group> pass: that light alone.

    The pass is read where the engine writes it into the render result: bpy 5.0's
    background renders save only Combined to a multilayer EXR (as with shader AOVs,
    see cycles_harness.py), so the saved file cannot show it.
    """
    from lightspeed.addon.engine import render_final

    written: dict[str, np.ndarray] = {}
    real = render_final._write

    def spy(render_pass, image):
        written[render_pass.name] = image.copy()
        real(render_pass, image)

    monkeypatch.setattr(render_final, "_write", spy)
    vl = scene.view_layers[0]
    lg = vl.lightgroups.add(name="keygroup")
    scene.objects["Key"].lightgroup = lg.name
    try:
        _render_f12(scene, str(tmp_path / "f12.exr"))
        assert set(written) == {"Combined", "Combined_keygroup"}
        group = written["Combined_keygroup"][..., :3]
        # The group image is the full image minus the image without the Key light.
        full = str(tmp_path / "full.exr")
        nokey = str(tmp_path / "nokey.exr")
        _cli("render", scene["test_cache"], "-o", full)
        _cli("render", scene["test_cache"], "-o", nokey, "--set", "Key.energy=0")
        ref = read_image(full)[..., :3] - read_image(nokey)[..., :3]
        assert float(ref.max()) > 0.01
        _check_close(group, ref, 1e-4, "lightgroup", tmp_path)
    finally:
        scene.objects["Key"].lightgroup = ""
        vl.lightgroups.remove(lg)


# --------------------------------------------------------------------------- viewport


@pytest.fixture
def live(scene):
    """A viewport session fed by a depsgraph_update_post handler (as view_update is)."""
    from lightspeed.addon.engine.viewport import ViewportSession

    vs = ViewportSession()

    def handler(_scene, depsgraph):
        vs.view_update(depsgraph)

    bpy.app.handlers.depsgraph_update_post.append(handler)
    try:
        vs.poll(bpy.context.evaluated_depsgraph_get())
        assert vs.wait_idle(60), vs.status_line()
        yield vs
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(handler)
        vs.close()


def test_light_edit_is_a_session_edit_and_levels_are_published(scene, live):
    """Changing a light's energy is a SetLight edit, never a re-bake; 4 levels follow."""
    from lightspeed.addon.engine.updates import SetLight

    assert live.cache_dir == scene["test_cache"]  # found again from the scene's hash
    first = live.worker.latest()
    assert first is not None and first.final
    light = bpy.data.lights["Key"]
    old = light.energy
    try:
        light.energy = old * 3.0
        bpy.context.view_layer.update()
        assert live.last_edits == [SetLight("Key", {"energy": pytest.approx(old * 3.0)})]
        assert live.pending_reasons == [] and live.job is None
        seen = set()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            f = live.worker.latest()
            if f.serial > first.serial:
                seen.add(f.level)
                if f.final:
                    break
            time.sleep(0.001)
        assert 3 in seen, seen
        final = live.worker.latest()
        assert final.image.shape == (RES[1], RES[0], 4)
        assert float(final.image[..., :3].mean()) > float(first.image[..., :3].mean())
        assert live.stats["rebakes"] == 0
        # A moved light is an edit too (matrix only).
        scene.objects["Key"].location.x += 0.5
        bpy.context.view_layer.update()
        assert [set(e.props) for e in live.last_edits] == [{"matrix_world"}]
        assert live.pending_reasons == []
    finally:
        light.energy = old
        scene.objects["Key"].location.x -= 0.5
        bpy.context.view_layer.update()


def test_frozen_light_edits_wait_until_unfrozen(scene, live):
    """Freeze: edits of that light are not relit until it is unfrozen."""
    from lightspeed.addon.engine.updates import SetLight

    light = bpy.data.lights["Area"]
    old = light.energy
    try:
        light.lightspeed.freeze = True
        bpy.context.view_layer.update()
        live.last_edits = []
        light.energy = old * 2
        bpy.context.view_layer.update()
        assert live.last_edits == []
        light.lightspeed.freeze = False
        bpy.context.view_layer.update()
        assert live.last_edits == [SetLight("Area", {"energy": pytest.approx(old * 2)})]
    finally:
        light.lightspeed.freeze = False
        light.energy = old
        bpy.context.view_layer.update()


def test_camera_move_rebakes_and_keeps_the_old_cache(scene, live):
    """A camera move is a re-bake (not an edit); the old cache stays; the new one loads."""
    cam = scene.objects["Camera"]
    old_cache = live.cache_dir
    cam.location.x += 0.25
    try:
        bpy.context.view_layer.update()
        assert live.last_edits == []  # nothing for the session: the camera is baked
        assert any("camera" in r for r in live.pending_reasons)
        live.poll()
        assert live.state == "rebaking" and live.job is not None
        assert "Re-baking" in live.status_line()
        assert live.worker.latest() is not None  # the last image stays on screen
        assert live.wait_idle(90), live.status_line()
        assert live.cache_dir != old_cache and os.path.isdir(live.cache_dir)
        assert os.path.isfile(os.path.join(old_cache, "manifest.json"))
        assert live.stats["rebakes"] == 1
    finally:
        cam.location.x -= 0.25
        bpy.context.view_layer.update()


def test_editable_material_input_is_an_edit(scene, live):
    """Marking an input editable re-bakes once; then changing it is an edit; changing a
    non-editable input of the same material is a re-bake reason."""
    from lightspeed.addon.engine.updates import SetMaterialInput

    mat = bpy.data.materials["RoughPlastic"]
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    rough = bsdf.inputs["Roughness"]
    old = rough.default_value
    assert bpy.ops.lightspeed.toggle_editable(material=mat.name, node=bsdf.name,
                                              socket=rough.identifier) == {"FINISHED"}
    try:
        bpy.context.view_layer.update()
        assert live.pending_reasons
        live.poll()
        assert live.wait_idle(90), live.status_line()
        assert "RoughPlastic.Principled BSDF.Roughness" in live.options["dynamic"]
        rough.default_value = 0.2
        bpy.context.view_layer.update()
        assert live.last_edits == [SetMaterialInput("RoughPlastic.Principled BSDF.Roughness",
                                                    pytest.approx(0.2))]
        assert live.pending_reasons == []
        assert live.wait_idle(30)
        assert live.worker.status.state == "idle", live.worker.status
        bsdf.inputs["Base Color"].default_value = (0.1, 0.9, 0.1, 1.0)
        bpy.context.view_layer.update()
        assert any("RoughPlastic" in r for r in live.pending_reasons)
    finally:
        bsdf.inputs["Base Color"].default_value = (0.7, 0.12, 0.08, 1.0)
        rough.default_value = old
        bpy.ops.lightspeed.toggle_editable(material=mat.name, node=bsdf.name,
                                           socket=rough.identifier)
        bpy.context.view_layer.update()


# --------------------------------------------------------------------------- service


def test_service_killed_mid_bake_is_reported_and_restarted(scene):
    """Killing the service mid-bake: a failed job with a message, the old cache whole,
    and the next bake starts a new service."""
    from lightspeed.addon.engine import bake_job
    from lightspeed.addon.engine.export import export_scene
    from lightspeed.addon.engine.settings import bake_options, settings_of
    from lightspeed.addon.engine.viewport import render_size
    from lightspeed.compiler.bake.cache_io import load_bake

    old_cache = scene["test_cache"]
    scene.lightspeed.samples = SPP + 4  # another cache: a real bake to interrupt
    try:
        snap = export_scene(bpy.context.evaluated_depsgraph_get())
        options = bake_options(settings_of(scene), [], render_size(scene), True)
        job = bake_job.submit(bake_job.SERVICE, snap, options,
                              os.path.dirname(old_cache))
        pid = bake_job.SERVICE.process.pid
        deadline = time.monotonic() + 30
        while job.poll().state == "queued" and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(pid, signal.SIGKILL)
        st = job.wait(timeout=30)
        assert st.state == "failed" and "service" in st.message and "Bake" in st.message
        assert not bake_job.cache_ready(job.cache_dir)
        load_bake(old_cache)  # checksums verified: the old cache is whole
        restarts = bake_job.SERVICE.restarts
        assert bpy.ops.lightspeed.bake() == {"FINISHED"}
        assert bake_job.SERVICE.restarts == restarts + 1
        assert bake_job.SERVICE.process.pid != pid
    finally:
        scene.lightspeed.samples = SPP


def test_batch_render_of_a_saved_file(scene, tmp_path):
    """`blender -b scene.blend -E LIGHTSPEED -f 1` in the bpy module: open, render."""
    blend = str(tmp_path / "scene.blend")
    scene.render.engine = "CYCLES"
    bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True)
    first = str(tmp_path / "first.exr")
    _render_f12(bpy.context.scene, first)
    bpy.ops.wm.open_mainfile(filepath=blend)
    sc = bpy.context.scene
    assert sc.lightspeed.samples == SPP  # settings travel in the file
    out = str(tmp_path / "batch.exr")
    _render_f12(sc, out)
    _check_close(read_image(out), read_image(first), TOL_REL, "batch", tmp_path)


def test_compare_with_cycles_shows_a_heat_map(scene):
    """The Compare operator renders Cycles in a child process and loads the heat map."""
    from lightspeed.addon.ui.operators import LAST

    scene = bpy.context.scene  # the batch-render test reopened the file
    scene.cycles.samples = 64
    assert bpy.ops.lightspeed.compare_cycles() == {"FINISHED"}
    img = bpy.data.images["Lightspeed vs Cycles"]
    assert tuple(img.size) == RES
    m = LAST["compare"]
    assert all(np.isfinite(m[k]) for k in ("rmse", "mean_8bit_pct", "p99_8bit_pct"))
    # The same scene, lit the same way: a few percent at most (48x27, 64 spp Cycles).
    assert m["mean_8bit_pct"] < 5.0, m
    px = np.empty(RES[0] * RES[1] * 4, np.float32)
    img.pixels.foreach_get(px)
    assert px.reshape(-1, 4)[:, :3].max() > 0.0  # some error is shown, not a blank image


def test_clear_cache_removes_the_caches_and_f12_bakes_again(scene, tmp_path):
    """Clear Cache deletes this scene's caches; the next F12 bakes a new one."""
    from lightspeed.addon.engine import bake_job

    scene = bpy.context.scene  # the batch-render test reopened the file
    cache = scene["test_cache"]
    assert os.path.isdir(cache)
    assert bpy.ops.lightspeed.clear_cache() == {"FINISHED"}
    assert not os.path.exists(cache)
    jobs = len(bake_job.SERVICE.process.client().jobs()) if bake_job.SERVICE.process else 0
    _render_f12(scene, str(tmp_path / "again.exr"))
    assert len(bake_job.SERVICE.process.client().jobs()) == jobs + 1
    assert os.path.isfile(os.path.join(cache, "manifest.json"))  # same key, baked again


def test_unregister_leaves_nothing_behind(addon):
    """Last: unregister removes handlers, timers, the service, threads and panel hooks."""
    from lightspeed.addon import _on_load_pre
    from lightspeed.addon.engine import bake_job, viewport

    proc = bake_job.SERVICE.process
    addon.unregister()
    try:
        assert _on_load_pre not in bpy.app.handlers.load_pre
        assert not bpy.app.timers.is_registered(viewport._tick)
        assert bake_job.SERVICE.process is None
        assert proc is None or not proc.alive()
        assert not viewport.live_sessions()
        assert "LIGHTSPEED" not in bpy.types.DATA_PT_context_light.COMPAT_ENGINES
        assert not hasattr(bpy.types.Scene, "lightspeed")
        assert not hasattr(bpy.types, "LIGHTSPEED_OT_bake")
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and [t for t in threading.enumerate()
                                               if t.name.startswith("lightspeed")]:
            time.sleep(0.05)
        assert not [t.name for t in threading.enumerate() if t.name.startswith("lightspeed")]
    finally:
        addon.register()  # the module fixture unregisters at the end
