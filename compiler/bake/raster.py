"""Visibility by rasterisation with moderngl: one pass per subpixel jitter.

Each pass renders every camera-visible instance with one projection (a subpixel jitter,
one lens position and one shutter time shared by the pass) into integer and float
targets: instance index, triangle index, perspective-correct barycentrics and view depth.
Transparency is handled by depth peeling: layer ``k`` keeps the nearest fragment behind
layer ``k - 1``, so the caller can composite layers front to back until the opacity
threshold is reached.  Scenes without transparent materials render one layer only.

The context comes from :func:`lightspeed.compiler.gl_context.create_context`; OpenGL
4.1 is enough (:data:`~lightspeed.compiler.gl_context.RASTER_VERSION`), so macOS bakes.  GL
objects are owned by :class:`Rasterizer` and released by :meth:`Rasterizer.release`,
never by a finaliser.  The description of what is uploaded (:class:`GeometryLayout`) is
plain data, kept apart from the GL objects.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ..gl_context import RASTER_VERSION, GLError, glsl_version
from ..scene import SceneSnapshot
from .camera import projection_matrix
from .motion import interpolate

# GLSL 4.10 core: the baker must run on OpenGL 4.1 (macOS), see gl_context.
_VERT = glsl_version(RASTER_VERSION) + """
uniform mat4 u_mvp;
in vec3 in_pos;
in vec2 in_bary;
out vec2 v_bary;
out float v_depth;
uniform mat4 u_mv;
void main() {
    vec4 pv = u_mv * vec4(in_pos, 1.0);
    v_depth = -pv.z;
    v_bary = in_bary;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
"""

_FRAG = glsl_version(RASTER_VERSION) + """
uniform uint u_instance;
uniform int u_peel;
uniform sampler2D u_prev_depth;
in vec2 v_bary;
in float v_depth;
layout(location = 0) out uvec2 out_ids;
layout(location = 1) out vec4 out_geo;
void main() {
    if (u_peel != 0) {
        float prev = texelFetch(u_prev_depth, ivec2(gl_FragCoord.xy), 0).r;
        // Strictly behind the previous layer (window depth, exact same pipeline).
        if (gl_FragCoord.z <= prev) discard;
    }
    out_ids = uvec2(u_instance + 1u, uint(gl_PrimitiveID));
    out_geo = vec4(v_bary, v_depth, gl_FragCoord.z);
}
"""


@dataclass(frozen=True)
class PassSample:
    """One visibility pass: subpixel jitter in [0,1)^2, lens position, shutter time."""

    jitter: tuple[float, float]
    lens: tuple[float, float] = (0.0, 0.0)
    time: float = 0.0


@dataclass(frozen=True)
class GeometryLayout:
    """What is uploaded for rasterisation: which instances, with how many triangles."""

    instances: tuple[str, ...]  # camera-visible instance names, index = id - 1
    meshes: tuple[str, ...]
    triangles: tuple[int, ...]


@dataclass
class Layer:
    """One depth layer of a pass, per pixel; ``instance`` is 0 where nothing was hit."""

    instance: np.ndarray  # (H, W) uint32: index into GeometryLayout.instances, plus one
    triangle: np.ndarray  # (H, W) uint32
    bary: np.ndarray  # (H, W, 2) float32: weights of the triangle's corners 1 and 2
    depth: np.ndarray  # (H, W) float32: distance along the camera axis
    window_depth: np.ndarray  # (H, W) float32


class RasterError(GLError):
    """A raster target the GL device cannot hold; the message says which limit."""


#: The GL limits a raster target must fit, per axis: (``ctx.info`` key, index into a
#: pair or None). Textures, the viewport and the framebuffer all bound it.
_WIDTH_LIMITS = (("GL_MAX_TEXTURE_SIZE", None), ("GL_MAX_VIEWPORT_DIMS", 0),
                 ("GL_MAX_FRAMEBUFFER_WIDTH", None))
_HEIGHT_LIMITS = (("GL_MAX_TEXTURE_SIZE", None), ("GL_MAX_VIEWPORT_DIMS", 1),
                  ("GL_MAX_FRAMEBUFFER_HEIGHT", None))
_GL_MIN_TEXTURE_SIZE = 1024  # what every GL 4.1 device guarantees


def target_size_limits(ctx) -> tuple[tuple[int, str], tuple[int, str]]:
    """The largest raster target this GL device holds: ((width, limit name), (height,
    limit name)), each the tightest of the texture, viewport and framebuffer limits."""
    info = ctx.info

    def tightest(limits: tuple[tuple[str, int | None], ...]) -> tuple[int, str]:
        found = [(int(info[name] if k is None else info[name][k]), name)
                 for name, k in limits if info.get(name) is not None]
        # The first of equal limits (the texture size, the one most often quoted).
        return min(found, key=lambda f: f[0]) if found else \
            (_GL_MIN_TEXTURE_SIZE, "GL_MAX_TEXTURE_SIZE")

    return tightest(_WIDTH_LIMITS), tightest(_HEIGHT_LIMITS)


def check_target_size(ctx, width: int, height: int, margin: int = 0) -> None:
    """RasterError, before anything is allocated, when an image of ``width`` x
    ``height`` plus a guard band of ``margin`` pixels per side exceeds the device."""
    (max_w, name_w), (max_h, name_h) = target_size_limits(ctx)
    tw, th = width + 2 * margin, height + 2 * margin
    if tw <= max_w and th <= max_h:
        return
    limit, name = (max_w, name_w) if tw > max_w else (max_h, name_h)
    band = f" ({tw}x{th} with the pixel filter's guard band)" if margin else ""
    raise RasterError(f"resolution {width}x{height}{band} exceeds this GL device's limit "
                      f"of {limit} pixels per side ({name}); lower the resolution")


class Rasterizer:
    """Rasterises a snapshot's camera-visible instances for many passes."""

    def __init__(self, ctx, scene: SceneSnapshot, margin: int = 0) -> None:
        self.ctx = ctx
        self.scene = scene
        # Targets cover the image plus a guard band of ``margin`` pixels on every side;
        # layer arrays are indexed [y + margin, x + margin].
        self.margin = int(margin)
        self.width = scene.render.width + 2 * self.margin
        self.height = scene.render.height + 2 * self.margin
        visible = [i for i in scene.instances if i.visible_camera]
        self._by_name = {i.name: i for i in visible}
        self.layout = GeometryLayout(
            instances=tuple(i.name for i in visible),
            meshes=tuple(i.mesh for i in visible),
            triangles=tuple(scene.meshes[i.mesh].triangle_count for i in visible))
        self._resources: list = []
        check_target_size(ctx, scene.render.width, scene.render.height, self.margin)
        try:
            self._build()
        except Exception:
            self.release()
            raise

    def _keep(self, obj):
        self._resources.append(obj)
        return obj

    def _build(self) -> None:
        ctx = self.ctx
        self.prog = self._keep(ctx.program(vertex_shader=_VERT, fragment_shader=_FRAG))
        self.vaos: dict[str, object] = {}
        for key in sorted(set(self.layout.meshes)):
            mesh = self.scene.meshes[key]
            # Unindexed: corner k of triangle t is vertex 3t+k, with barycentric tags.
            pos = mesh.positions[mesh.triangles].reshape(-1, 3).astype("f4")
            n = mesh.triangle_count
            bary = np.tile(np.array([[0, 0], [1, 0], [0, 1]], "f4"), (n, 1))
            vbo = self._keep(ctx.buffer(np.ascontiguousarray(pos).tobytes()))
            bbo = self._keep(ctx.buffer(np.ascontiguousarray(bary).tobytes()))
            self.vaos[key] = self._keep(ctx.vertex_array(
                self.prog, [(vbo, "3f", "in_pos"), (bbo, "2f", "in_bary")]))
        size = (self.width, self.height)
        self.ids = self._keep(ctx.texture(size, 2, dtype="u4"))
        self.geo = self._keep(ctx.texture(size, 4, dtype="f4"))
        self.depth_rb = self._keep(ctx.depth_texture(size))
        self.prev_depth = self._keep(ctx.texture(size, 1, dtype="f4"))
        self.prev_depth.filter = (ctx.NEAREST, ctx.NEAREST)
        self.fbo = self._keep(ctx.framebuffer([self.ids, self.geo], self.depth_rb))

    def release(self) -> None:
        """Release every GL object this rasteriser made."""
        for obj in reversed(self._resources):
            obj.release()
        self._resources.clear()

    def render_pass(self, sample: PassSample, layers: int = 1) -> list[Layer]:
        """Render one pass; ``layers > 1`` peels up to that many depth layers."""
        return list(self.iter_layers(sample, layers))

    def iter_layers(self, sample: PassSample, layers: int = 1) -> Iterator[Layer]:
        """Depth layers of one pass, nearest first, peeled only as they are asked for."""
        import moderngl

        cam = self.scene.camera
        cam_m = interpolate(cam.motion_times, cam.motion_matrices, sample.time) \
            if len(cam.motion_times) > 1 else cam.matrix_world
        view = np.linalg.inv(cam_m)
        # The pixel centre (i + 0.5) must see raster point i + jitter.
        shift = (sample.jitter[0] - 0.5, sample.jitter[1] - 0.5)
        proj = projection_matrix(cam, self.scene.render, jitter=shift, lens=sample.lens,
                                 margin=self.margin)
        ctx = self.ctx
        for layer in range(layers):
            self.fbo.use()
            ctx.viewport = (0, 0, self.width, self.height)
            self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.disable(moderngl.CULL_FACE)
            self.prog["u_peel"].value = 1 if layer else 0
            if layer:
                self.prev_depth.use(0)
                self.prog["u_prev_depth"].value = 0
            for idx, name in enumerate(self.layout.instances):
                inst = self._by_name[name]
                model = interpolate(inst.motion_times, inst.motion_matrices, sample.time) \
                    if inst.has_motion else inst.matrix_world
                mv = view @ model
                mvp = proj @ mv
                self.prog["u_mv"].write(mv.T.astype("f4").tobytes())
                self.prog["u_mvp"].write(mvp.T.astype("f4").tobytes())
                self.prog["u_instance"].value = idx
                self.vaos[self.layout.meshes[idx]].render(moderngl.TRIANGLES)
            ids = np.frombuffer(self.ids.read(), dtype="u4").reshape(self.height, self.width, 2)
            geo = np.frombuffer(self.geo.read(), dtype="f4").reshape(self.height, self.width, 4)
            # GL rows are bottom-up; images here are top-down.
            ids, geo = ids[::-1].copy(), geo[::-1].copy()
            lay = Layer(ids[:, :, 0], ids[:, :, 1], geo[:, :, :2].copy(), geo[:, :, 2].copy(),
                        geo[:, :, 3].copy())
            yield lay
            if layer + 1 < layers:
                if not np.any(lay.instance):
                    return
                # Where nothing was hit, nothing lies behind: keep far depth there.
                wd = np.where(lay.instance > 0, lay.window_depth, 2.0).astype("f4")
                self.prev_depth.write(np.ascontiguousarray(wd[::-1]).tobytes())

