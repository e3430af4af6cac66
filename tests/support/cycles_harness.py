"""Render shader nodes with real Cycles and read back exact per-pixel values.

Method: a grid mesh whose every quad covers exactly one pixel of an orthographic camera.
Inputs are *face-domain* attributes, constant over each quad, read with Attribute nodes,
so each pixel sees exactly the float32 values we stored whatever the sub-pixel sample
position.  The node under test feeds an Emission shader (strength 1); with one sample,
no bounces, a Box filter and a float EXR, the Combined pass is the node's output,
negative and huge values included (checked: Cycles does not clamp emission).

Many cases go into one render: case k gets its own block of rows and its own material,
built by the case's builder.  Vectors and colours come back as RGB; a float output comes
back as grey (R = G = B).

(Shader AOVs would give more channels per render, but the AOV passes of bpy 5.0's
background renders do not reach the saved file, so we use Combined and more cases.)
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from typing import Callable, Sequence

import bpy
import numpy as np
import OpenImageIO as oiio

Socket = "bpy.types.NodeSocket"


@dataclass
class Graph:
    """A material node tree under construction, with the inputs as attribute sockets."""

    tree: "bpy.types.ShaderNodeTree"
    inputs: dict = field(default_factory=dict)

    def inp(self, name: str):
        """The output socket carrying input attribute ``name`` (float or vector)."""
        return self.inputs[name]

    def node(self, type_: str, inputs: dict | None = None, **props):
        """Add a node, set its properties, then connect/set its inputs.

        ``inputs`` maps an input index or identifier/name to an output socket (linked)
        or a constant (default value).  Properties are set before inputs because they
        change which sockets are available.
        """
        n = self.tree.nodes.new(type_)
        for k, v in props.items():
            setattr(n, k, v)
        for key, v in (inputs or {}).items():
            sock = self._input_socket(n, key)
            if isinstance(v, bpy.types.NodeSocket):
                self.tree.links.new(v, sock)
            else:
                dv = sock.default_value
                if hasattr(dv, "__len__") and not isinstance(v, (list, tuple)):
                    v = [v] * len(dv)
                if hasattr(dv, "__len__") and len(v) < len(dv):
                    v = list(v) + [1.0] * (len(dv) - len(v))
                sock.default_value = v
        return n

    @staticmethod
    def _input_socket(n, key):
        if isinstance(key, int):
            return n.inputs[key]
        for s in n.inputs:
            if s.identifier == key and s.enabled:
                return s
        for s in n.inputs:
            if s.name == key and s.enabled:
                return s
        for s in n.inputs:
            if s.identifier == key:
                return s
        raise KeyError(f"{n.bl_idname} has no input {key!r}")

    def link(self, out_socket, in_socket) -> None:
        """Connect two sockets."""
        self.tree.links.new(out_socket, in_socket)

    @staticmethod
    def out(n, key: int | str = 0):
        """An enabled output socket of node ``n`` by index, identifier or name."""
        if isinstance(key, int):
            return n.outputs[key]
        for s in n.outputs:
            if (s.identifier == key or s.name == key) and s.enabled:
                return s
        for s in n.outputs:
            if s.identifier == key or s.name == key:
                return s
        raise KeyError(f"{n.bl_idname} has no output {key!r}")


Builder = Callable[[Graph], object]


@dataclass
class RenderResult:
    """Per-case pixels (K, N, 3) and the pixel-centre positions each case's pixels saw."""

    pixels: np.ndarray
    positions: np.ndarray  # (K, N, 3) world position of each pixel centre


def reset_scene() -> "bpy.types.Scene":
    """A factory-reset scene set up for exact comparisons: Cycles on the CPU, one sample,
    direct light only, a box filter of one pixel, Standard view, 32-bit EXR output."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = 1
    sc.cycles.use_adaptive_sampling = False
    sc.cycles.use_denoising = False
    sc.cycles.max_bounces = 0
    sc.cycles.pixel_filter_type = "BOX"
    sc.cycles.filter_width = 0.01
    sc.cycles.seed = 0
    sc.render.resolution_percentage = 100
    sc.render.use_compositing = False
    sc.render.use_sequencer = False
    sc.view_settings.view_transform = "Standard"
    sc.view_settings.look = "None"
    sc.view_settings.exposure = 0.0
    sc.view_settings.gamma = 1.0
    sc.render.image_settings.media_type = "IMAGE"
    sc.render.image_settings.file_format = "OPEN_EXR"
    sc.render.image_settings.color_depth = "32"
    sc.render.image_settings.exr_codec = "ZIP"
    return sc


def render_cases(inputs: dict[str, np.ndarray], cases: Sequence[Builder], *,
                 width: int = 64, pixel_size: float = 1.0,
                 uv_angle: float = 0.0, smooth: bool = False,
                 back_faces: bool = False) -> RenderResult:
    """Render ``len(cases)`` node set-ups over the same per-pixel inputs with Cycles.

    ``inputs`` maps an attribute name to an array of shape (N,) (float attribute) or
    (N, 3) (vector attribute); every case sees the same N input values, one per pixel.
    Each builder receives a :class:`Graph` and returns the output socket to show.
    ``pixel_size`` is the world size of a pixel (the plane lies in z = 0, facing +z,
    seen from +z); ``uv_angle`` rotates the UV map (u along the rotated x axis) so
    that tangent-space tests can see a non-trivial tangent.  ``back_faces`` winds the
    quads clockwise, so that the camera sees their back (Cycles' backfacing flag).
    Returns the Combined RGB of every case's pixels in input order.
    """
    arrays = {k: np.asarray(v, dtype=np.float32) for k, v in inputs.items()}
    sizes = {a.shape[0] for a in arrays.values()}
    if len(sizes) != 1:
        raise ValueError(f"inputs must share N, got sizes {sizes}")
    n = sizes.pop()
    # Renders only 1 or 2 pixels tall come back black: keep at least 4 rows per case.
    rows = max(4, math.ceil(n / width))
    k_cases = len(cases)
    w, h = width, rows * k_cases
    sc = reset_scene()
    sc.render.resolution_x = w
    sc.render.resolution_y = h

    # Geometry: one quad per pixel, case k in rows [k*rows, (k+1)*rows).
    ii, jj = np.meshgrid(np.arange(w), np.arange(h))
    ii, jj = ii.ravel(), jj.ravel()
    nf = ii.size
    s = float(pixel_size)
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
    if back_faces:
        corners = corners[::-1].copy()
    verts = np.zeros((nf, 4, 3))
    verts[:, :, 0] = (ii[:, None] + corners[None, :, 0]) * s
    verts[:, :, 1] = (jj[:, None] + corners[None, :, 1]) * s
    mesh = bpy.data.meshes.new("grid")
    mesh.vertices.add(nf * 4)
    mesh.vertices.foreach_set("co", verts.reshape(-1).astype(np.float32))
    mesh.loops.add(nf * 4)
    mesh.loops.foreach_set("vertex_index", np.arange(nf * 4, dtype=np.int32))
    mesh.polygons.add(nf)
    mesh.polygons.foreach_set("loop_start", np.arange(0, nf * 4, 4, dtype=np.int32))
    mesh.update()
    mesh.validate()
    mesh.polygons.foreach_set("use_smooth", np.full(nf, smooth, dtype=bool))

    # Face index f -> (case, element): rows of width w, case-major.
    case_of_face = jj // rows
    elem_of_face = (jj % rows) * w + ii
    valid = elem_of_face < n
    src = np.where(valid, elem_of_face, 0)
    for name, a in arrays.items():
        if a.ndim == 1:
            attr = mesh.attributes.new(name, "FLOAT", "FACE")
            attr.data.foreach_set("value", a[src])
        else:
            attr = mesh.attributes.new(name, "FLOAT_VECTOR", "FACE")
            attr.data.foreach_set("vector", a[src].reshape(-1))
    mesh.polygons.foreach_set("material_index", case_of_face.astype(np.int32))

    # UV map: positions rotated by uv_angle, scaled to about [0, 1].
    uv = mesh.uv_layers.new(name="UVMap")
    ca, sa = math.cos(uv_angle), math.sin(uv_angle)
    p = verts.reshape(-1, 3)[:, :2] / (max(w, h) * s)
    uvs = np.stack([ca * p[:, 0] + sa * p[:, 1], -sa * p[:, 0] + ca * p[:, 1]], axis=-1)
    uv.data.foreach_set("uv", uvs.reshape(-1).astype(np.float32))

    obj = bpy.data.objects.new("grid", mesh)
    sc.collection.objects.link(obj)

    for k, build in enumerate(cases):
        mat = bpy.data.materials.new(f"case{k}")
        tree = mat.node_tree
        for nd in list(tree.nodes):
            tree.nodes.remove(nd)
        out = tree.nodes.new("ShaderNodeOutputMaterial")
        emis = tree.nodes.new("ShaderNodeEmission")
        emis.inputs["Strength"].default_value = 1.0
        tree.links.new(emis.outputs[0], out.inputs["Surface"])
        g = Graph(tree)
        for name, a in arrays.items():
            an = tree.nodes.new("ShaderNodeAttribute")
            an.attribute_type = "GEOMETRY"
            an.attribute_name = name
            g.inputs[name] = an.outputs["Fac" if a.ndim == 1 else "Vector"]
        result = build(g)
        tree.links.new(result, emis.inputs["Color"])
        mesh.materials.append(mat)

    cam = bpy.data.cameras.new("cam")
    cam.type = "ORTHO"
    cam.ortho_scale = max(w, h) * s
    cam.clip_start = 0.01
    cam.clip_end = 100.0
    cam_obj = bpy.data.objects.new("cam", cam)
    cam_obj.location = (w * s / 2, h * s / 2, 10.0)
    sc.collection.objects.link(cam_obj)
    sc.camera = cam_obj

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "out.exr")
        sc.render.filepath = path
        bpy.ops.render.render(write_still=True)
        img = oiio.ImageInput.open(path)
        if img is None:
            raise RuntimeError(f"cannot read the render: {oiio.geterror()}")
        spec = img.spec()
        px = np.asarray(img.read_image(0, 0, 0, 3, "float"), dtype=np.float32)
        img.close()
    px = px.reshape(spec.height, spec.width, 3)[::-1]  # rows bottom-up like the grid
    flat = px[jj, ii]
    pixels = np.zeros((k_cases, n, 3), dtype=np.float32)
    pixels[case_of_face[valid], elem_of_face[valid]] = flat[valid]
    centres = np.stack([(ii + 0.5) * s, (jj + 0.5) * s, np.zeros(nf)], axis=-1)
    positions = np.zeros((k_cases, n, 3), dtype=np.float64)
    positions[case_of_face[valid], elem_of_face[valid]] = centres[valid]
    return RenderResult(pixels=pixels, positions=positions)


def render_values(inputs: dict[str, np.ndarray], cases: Sequence[Builder], **kw) -> np.ndarray:
    """:func:`render_cases`, pixels only: shape (K, N, 3)."""
    return render_cases(inputs, cases, **kw).pixels
