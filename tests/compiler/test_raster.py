"""The hider's rasteriser on llvmpipe: coverage, barycentrics, depth peeling, motion."""

from __future__ import annotations

import numpy as np

from lightspeed.compiler.bake.camera import camera_rays
from lightspeed.compiler.bake.raster import PassSample, Rasterizer
from lightspeed.compiler.scene import Camera, Instance, Mesh, RenderSettings, SceneSnapshot

POS = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
TRIS = np.array([[0, 1, 2], [0, 2, 3]], np.int32)


def _scene(motion: bool = False) -> SceneSnapshot:
    quad = Mesh("q", POS, TRIS, np.zeros((2, 3, 3), np.float32), np.zeros(2, np.int32))
    cam = Camera(matrix_world=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 5],
                                        [0, 0, 0, 1.0]]))
    back = np.eye(4)
    back[:3, :3] *= 3
    back[2, 3] = -1
    front = Instance("A", "A", "q", 1)
    if motion:
        m1 = np.eye(4)
        m1[0, 3] = 1.0
        front.motion_times = np.array([-0.25, 0.25])
        front.motion_matrices = np.stack([np.eye(4), m1])
    return SceneSnapshot(render=RenderSettings(resolution_x=64, resolution_y=48), camera=cam,
                         meshes={"q": quad},
                         instances=[front, Instance("B", "B", "q", 2, matrix_world=back)])


def _hit_front(scene, jitter=(0.5, 0.5)):
    ys, xs = np.mgrid[0:48, 0:64]
    o, d = camera_rays(scene.camera, scene.render, xs + jitter[0], ys + jitter[1])
    t = -o[..., 2] / d[..., 2]
    p = o + d * t[..., None]
    return p, (np.abs(p[..., 0]) < 1) & (np.abs(p[..., 1]) < 1)


def test_coverage_barycentrics_and_depth_match_ray_casting(gl_ctx) -> None:
    scene = _scene()
    r = Rasterizer(gl_ctx, scene)
    try:
        for jitter in ((0.5, 0.5), (0.1, 0.8)):
            (layer,) = r.render_pass(PassSample(jitter))
            p, inside = _hit_front(scene, jitter)
            edge = np.abs(np.abs(p[..., :2]) - 1).min(axis=-1) < 1e-3
            assert np.array_equal((layer.instance == 1)[~edge], inside[~edge])
            v = POS[TRIS[layer.triangle]]
            b = layer.bary
            q = v[..., 0, :] * (1 - b[..., :1] - b[..., 1:]) + v[..., 1, :] * b[..., :1] \
                + v[..., 2, :] * b[..., 1:]
            assert np.abs(q[..., :2] - p[..., :2])[inside].max() < 1e-5
            assert np.allclose(layer.depth[inside], 5.0, atol=1e-5)
    finally:
        r.release()


def test_depth_peeling_finds_the_layer_behind(gl_ctx) -> None:
    r = Rasterizer(gl_ctx, _scene())
    try:
        first, second, third = r.render_pass(PassSample((0.5, 0.5)), layers=3)
    finally:
        r.release()
    front = first.instance == 1
    assert front.any()
    assert np.all(second.instance[front] == 2)  # the back quad behind the front one
    assert np.all(second.instance[~front] == 0)
    assert np.allclose(second.depth[front], 6.0, atol=1e-4)
    assert not third.instance.any()


def test_motion_moves_the_object_with_the_shutter_time(gl_ctx) -> None:
    r = Rasterizer(gl_ctx, _scene(motion=True))
    try:
        (a,) = r.render_pass(PassSample((0.5, 0.5), time=-0.25))
        (b,) = r.render_pass(PassSample((0.5, 0.5), time=0.25))
    finally:
        r.release()
    cols_a = np.nonzero((a.instance == 1).any(axis=0))[0]
    cols_b = np.nonzero((b.instance == 1).any(axis=0))[0]
    # One world unit at distance 5 with a 50 mm lens on 36 mm at 64 px: 64/(5*0.72) px.
    # (The left edge: the right one leaves the frame.)
    shift = cols_b.min() - cols_a.min()
    assert abs(shift - 64 / (5 * 0.72)) < 1.0


def test_the_context_factory_says_why_no_context_was_made(monkeypatch) -> None:
    import moderngl
    import pytest

    from lightspeed.compiler import gl_context
    from lightspeed.compiler.bake import raster

    def refuse(**kwargs):
        assert kwargs == {"standalone": True, "backend": "egl", "require": 460}
        raise Exception("no EGL device")

    monkeypatch.setattr(moderngl, "create_context", refuse)
    with pytest.raises(gl_context.GLError, match="cannot create an OpenGL 4.6 context "
                                                 "through EGL: no EGL device"):
        gl_context.create_context(require=460)
    # EGL on Linux only: glcontext's Windows and macOS wheels have wgl / darwin alone.
    assert gl_context.context_backend("linux") == "egl"
    assert gl_context.context_backend("win32") is None
    assert gl_context.context_backend("darwin") is None
    # One place makes contexts; the rasteriser's own errors are GL errors too.
    assert not hasattr(raster, "create_context")
    assert issubclass(raster.RasterError, gl_context.GLError)


def test_the_shared_context_is_at_least_gl_4_3(gl_ctx) -> None:
    assert gl_ctx.version_code >= 430


_BAKE_ON_GL_4_1 = """
import sys
import numpy as np
from lightspeed.compiler import gl_context
from lightspeed.compiler.bake.baker import bake
from tests.support import synthetic

try:
    gl_context.create_context()
except gl_context.GLError as exc:
    print("no 4.3:", exc)
else:
    sys.exit("a 4.3 context was made although Mesa was capped at 4.1")
r = bake(synthetic.scene())  # the baker makes its own context: 4.1 must be enough
ctx = gl_context.create_context(require=gl_context.RASTER_VERSION)
print("version", ctx.version_code)
ctx.release()
np.savez(sys.argv[1], offsets=r.ifb.offsets, sample=r.ifb.sample, weight=r.ifb.weight,
         triangle=r.sample_triangle, bary=r.sample_bary)
"""


def test_the_baker_runs_on_opengl_4_1(gl_ctx, tmp_path) -> None:
    """macOS stops at OpenGL 4.1: the baker's rasteriser needs no more, so a Mesa capped
    at 4.1 (no compute shaders, no 4.3 context) bakes the same indirect framebuffer."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from lightspeed.compiler.bake.baker import bake
    from lightspeed.compiler.gl_context import RASTER_VERSION, REQUIRED_VERSION
    from tests.support import synthetic

    assert RASTER_VERSION == 410 < REQUIRED_VERSION
    out = tmp_path / "ifb.npz"
    env = dict(os.environ, MESA_GL_VERSION_OVERRIDE="4.1", MESA_GLSL_VERSION_OVERRIDE="410")
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, "-c", _BAKE_ON_GL_4_1, str(out)], cwd=root,
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "no 4.3:" in proc.stdout and "version 410" in proc.stdout
    got = np.load(out)
    ref = bake(synthetic.scene(), ctx=gl_ctx)
    assert np.array_equal(got["offsets"], ref.ifb.offsets)
    assert np.array_equal(got["sample"], ref.ifb.sample)
    assert np.array_equal(got["weight"], ref.ifb.weight)
    assert np.array_equal(got["triangle"], ref.sample_triangle)
    assert np.array_equal(got["bary"], ref.sample_bary)
