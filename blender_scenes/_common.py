"""Shared helpers for the scene scripts: render settings, cameras, lights, materials and
numpy-built meshes.

Everything here is deterministic. Meshes are built with ``foreach_set`` from numpy arrays
(``bpy.ops.mesh.primitive_uv_sphere_add`` is slow at high resolution and needs an
operator context), with per-corner UVs so that no vertex is duplicated along a UV seam
(duplicated vertices would split smooth normals there).
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Sequence

import bpy
import numpy as np
from mathutils import Vector

# Fixed settings that every scene shares (DESIGN.md: Cycles, direct lighting only, same
# filter as the preview).
CYCLES_SAMPLES = 64
CYCLES_SEED = 0
FILTER_WIDTH = 1.5
WORLD_GREY = 0.02

Color = Sequence[float]


# --------------------------------------------------------------------------------------
# scene and render settings
# --------------------------------------------------------------------------------------


def new_scene(name: str, resolution: tuple[int, int] = (320, 180),
              percentage: int = 100) -> bpy.types.Scene:
    """Reset Blender to an empty factory state and configure the one scene for Cycles.

    The factory reset leaves exactly one scene, which is renamed and reused so it already
    is the window's scene.
    """
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.data.scenes[0]
    scene.name = name
    for window in bpy.context.window_manager.windows:
        window.scene = scene

    render = scene.render
    render.engine = "CYCLES"
    render.resolution_x, render.resolution_y = resolution
    render.resolution_percentage = percentage
    render.pixel_aspect_x = render.pixel_aspect_y = 1.0
    render.film_transparent = False
    render.use_motion_blur = False
    render.use_border = False
    scene.frame_start = 1
    scene.frame_end = 1
    scene.frame_current = 1

    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = CYCLES_SAMPLES
    cycles.preview_samples = 16
    cycles.seed = CYCLES_SEED
    cycles.use_animated_seed = False
    # Direct lighting only. Transparency is counted separately by Cycles, so give it
    # room for stacked layers.
    cycles.max_bounces = 0
    cycles.diffuse_bounces = 0
    cycles.glossy_bounces = 0
    cycles.transmission_bounces = 0
    cycles.volume_bounces = 0
    cycles.transparent_max_bounces = 16
    cycles.caustics_reflective = False
    cycles.caustics_refractive = False
    # bpy 5.0 names the pixel filter ``pixel_filter_type`` (not ``filter_type``).
    cycles.pixel_filter_type = "BLACKMAN_HARRIS"
    cycles.filter_width = FILTER_WIDTH
    # Denoising and adaptive sampling are on by default; both would bias comparisons
    # against the preview, and adaptive sampling makes the sample count data dependent.
    cycles.use_denoising = False
    cycles.use_preview_denoising = False
    cycles.use_adaptive_sampling = False
    cycles.sample_clamp_direct = 0.0
    cycles.sample_clamp_indirect = 0.0

    view = scene.view_settings
    scene.display_settings.display_device = "sRGB"
    view.view_transform = "Standard"
    view.look = "None"
    view.exposure = 0.0
    view.gamma = 1.0
    view.use_curve_mapping = False

    make_world(scene)
    return scene


def make_world(scene: bpy.types.Scene, grey: float = WORLD_GREY,
               strength: float = 1.0) -> bpy.types.World:
    """Give the scene a world with a dim uniform colour."""
    world = bpy.data.worlds.new("World")
    nodes = world.node_tree.nodes
    background = nodes["Background"]
    background.inputs["Color"].default_value = (grey, grey, grey, 1.0)
    background.inputs["Strength"].default_value = strength
    scene.world = world
    return world


def collection(scene: bpy.types.Scene, name: str,
               parent: bpy.types.Collection | None = None) -> bpy.types.Collection:
    """Create a collection linked under ``parent`` (default: the scene's master)."""
    col = bpy.data.collections.new(name)
    (parent or scene.collection).children.link(col)
    return col


def unlinked_collection(name: str) -> bpy.types.Collection:
    """A collection in bpy.data that no scene shows directly (for instancing, linking)."""
    return bpy.data.collections.new(name)


# --------------------------------------------------------------------------------------
# objects
# --------------------------------------------------------------------------------------


def add_object(name: str, data: bpy.types.ID | None,
               col: bpy.types.Collection,
               location: Sequence[float] = (0.0, 0.0, 0.0),
               rotation: Sequence[float] = (0.0, 0.0, 0.0),
               scale: Sequence[float] = (1.0, 1.0, 1.0)) -> bpy.types.Object:
    """Create an object for ``data`` (None: an empty) and link it into ``col``.

    ``rotation`` is XYZ Euler in degrees.
    """
    obj = bpy.data.objects.new(name, data)
    obj.location = location
    obj.rotation_euler = [math.radians(a) for a in rotation]
    obj.scale = scale
    col.objects.link(obj)
    return obj


def look_at(obj: bpy.types.Object, target: Sequence[float]) -> None:
    """Rotate ``obj`` so its -Z axis points at ``target`` and +Y is up (cameras, lights)."""
    direction = Vector(target) - Vector(obj.location)
    obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()


def make_camera(scene: bpy.types.Scene, location: Sequence[float],
                target: Sequence[float], lens: float = 50.0,
                name: str = "Camera") -> bpy.types.Object:
    """Create the scene camera at ``location`` looking at ``target``."""
    cam = bpy.data.cameras.new(name)
    cam.lens = lens
    cam.sensor_fit = "AUTO"
    cam.sensor_width = 36.0
    cam.clip_start = 0.05
    cam.clip_end = 200.0
    obj = add_object(name, cam, scene.collection, location)
    look_at(obj, target)
    scene.camera = obj
    return obj


def make_light(name: str, kind: str, col: bpy.types.Collection,
               location: Sequence[float], target: Sequence[float] | None = None,
               energy: float = 100.0, color: Color = (1.0, 1.0, 1.0),
               shadow: bool = True, **props: object) -> bpy.types.Object:
    """Create a light object and its data, both named ``name``.

    ``kind`` is POINT, SPOT, AREA or SUN; ``props`` are set on the light data (e.g.
    ``shadow_soft_size``, ``spot_size``, ``shape``, ``size_y``, ``angle``). Aimed at
    ``target`` when given (the light shines along its -Z axis).
    """
    light = bpy.data.lights.new(name, kind)
    light.energy = energy
    light.color = color
    light.use_shadow = shadow
    for key, value in props.items():
        setattr(light, key, value)
    obj = add_object(name, light, col, location)
    if target is not None:
        look_at(obj, target)
    return obj


# --------------------------------------------------------------------------------------
# materials
# --------------------------------------------------------------------------------------


def new_material(name: str) -> tuple[bpy.types.Material, bpy.types.ShaderNodeTree]:
    """A material with an empty node tree except its "Material Output" node.

    (In bpy 5.0 a new material already has nodes: Principled BSDF + Material Output.)
    """
    mat = bpy.data.materials.new(name)
    tree = mat.node_tree
    for node in list(tree.nodes):
        if node.bl_idname != "ShaderNodeOutputMaterial":
            tree.nodes.remove(node)
    out = tree.nodes.get("Material Output") or tree.nodes.new("ShaderNodeOutputMaterial")
    out.name = out.label = "Material Output"
    out.location = (300, 0)
    out.target = "ALL"
    return mat, tree


def node(tree: bpy.types.NodeTree, bl_idname: str, name: str,
         location: tuple[float, float] = (0.0, 0.0),
         inputs: dict[str, object] | None = None, **props: object) -> bpy.types.Node:
    """Add a node with a stable ``name`` (also its label), set properties, then inputs.

    ``inputs`` maps socket name (or identifier, for the Mix node whose sockets share
    names across data types) to a default value.
    """
    n = tree.nodes.new(bl_idname)
    n.name = n.label = name
    n.location = location
    for key, value in props.items():
        setattr(n, key, value)
    for key, value in (inputs or {}).items():
        socket_by_key(n.inputs, key).default_value = value
    return n


def socket_by_key(sockets: bpy.types.NodeInputs | bpy.types.NodeOutputs,
                  key: str | int) -> bpy.types.NodeSocket:
    """Find a socket by index, identifier, or first enabled socket with that name."""
    if isinstance(key, int):
        return sockets[key]
    for s in sockets:
        if s.identifier == key:
            return s
    for s in sockets:
        if s.name == key and s.enabled:
            return s
    raise KeyError(key)


def link(tree: bpy.types.NodeTree, src: bpy.types.Node, src_socket: str | int,
         dst: bpy.types.Node, dst_socket: str | int) -> None:
    """Link ``src.outputs[src_socket]`` to ``dst.inputs[dst_socket]``."""
    tree.links.new(socket_by_key(src.outputs, src_socket),
                   socket_by_key(dst.inputs, dst_socket))


def principled(name: str, base_color: Color = (0.8, 0.8, 0.8), roughness: float = 0.5,
               metallic: float = 0.0, **inputs: object
               ) -> tuple[bpy.types.Material, bpy.types.ShaderNodeTree, bpy.types.Node]:
    """A Principled BSDF material. Extra Principled inputs by socket name with spaces as
    underscores, e.g. ``Coat_Weight=1.0``, ``Specular_IOR_Level=0.8``.
    """
    mat, tree = new_material(name)
    bsdf = node(tree, "ShaderNodeBsdfPrincipled", "Principled BSDF", (0, 0))
    bsdf.inputs["Base Color"].default_value = (*base_color[:3], 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["Metallic"].default_value = metallic
    for key, value in inputs.items():
        socket = bsdf.inputs[key.replace("_", " ")]
        if socket.type == "RGBA" and len(value) == 3:  # type: ignore[arg-type]
            value = (*value, 1.0)  # type: ignore[misc]
        socket.default_value = value
    link(tree, bsdf, "BSDF", tree.nodes["Material Output"], "Surface")
    mat.diffuse_color = (*base_color[:3], 1.0)  # viewport solid colour
    return mat, tree, bsdf


def assign(obj: bpy.types.Object, *materials: bpy.types.Material) -> None:
    """Append materials to an object's mesh slots."""
    for mat in materials:
        obj.data.materials.append(mat)


# --------------------------------------------------------------------------------------
# meshes from numpy
# --------------------------------------------------------------------------------------


def mesh_from_arrays(name: str, verts: np.ndarray, corners: np.ndarray,
                     face_sizes: np.ndarray | int, uvs: np.ndarray | None = None,
                     smooth: bool = True,
                     material_indices: np.ndarray | None = None) -> bpy.types.Mesh:
    """Build a mesh with ``foreach_set``.

    verts: (V, 3) positions; corners: (C,) vertex index per face corner, faces laid out
    consecutively; face_sizes: corners per face (an int for uniform faces); uvs: (C, 2)
    per-corner UVs or None.
    """
    verts = np.ascontiguousarray(verts, dtype=np.float32).reshape(-1, 3)
    corners = np.ascontiguousarray(corners, dtype=np.int32).ravel()
    if np.isscalar(face_sizes):
        face_sizes = np.full(len(corners) // int(face_sizes), int(face_sizes), np.int32)
    face_sizes = np.asarray(face_sizes, dtype=np.int32)
    starts = np.zeros(len(face_sizes), np.int32)
    np.cumsum(face_sizes[:-1], out=starts[1:])

    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(verts))
    mesh.vertices.foreach_set("co", verts.ravel())
    mesh.loops.add(len(corners))
    mesh.loops.foreach_set("vertex_index", corners)
    mesh.polygons.add(len(face_sizes))
    mesh.polygons.foreach_set("loop_start", starts)
    if uvs is not None:
        layer = mesh.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", np.ascontiguousarray(uvs, np.float32).ravel())
    if material_indices is not None:
        mesh.polygons.foreach_set("material_index",
                                  np.asarray(material_indices, np.int32))
    mesh.polygons.foreach_set("use_smooth", np.full(len(face_sizes), smooth, bool))
    mesh.update(calc_edges=True)
    if mesh.validate(verbose=False):
        raise RuntimeError(f"mesh {name!r} was invalid and had to be corrected")
    return mesh


def _grid_quads(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Quad corner indices over a (rows+1) x (cols+1) vertex grid, and the (j, i) grid
    coordinates of each corner for UVs. Corners run counter-clockwise in (j, i).
    """
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    i, j = i.ravel(), j.ravel()
    ci = np.stack([i, i, i + 1, i + 1], axis=1)
    cj = np.stack([j, j + 1, j + 1, j], axis=1)
    return ci * (cols + 1) + cj, np.stack([cj, ci], axis=-1)


def grid_mesh(name: str, size_x: float, size_y: float, nx: int = 1,
              ny: int = 1) -> bpy.types.Mesh:
    """A flat plane in XY centred on the origin, normal +Z, UVs 0..1."""
    x = np.linspace(-size_x / 2, size_x / 2, nx + 1)
    y = np.linspace(-size_y / 2, size_y / 2, ny + 1)
    yy, xx = np.meshgrid(y, x, indexing="ij")
    verts = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    corners, grid = _grid_quads(ny, nx)
    uvs = grid.reshape(-1, 2) / np.array([nx, ny], float)
    return mesh_from_arrays(name, verts, corners.ravel(), 4, uvs, smooth=False)


def uv_sphere_mesh(name: str, radius: float = 1.0, segments: int = 48,
                   rings: int = 24) -> bpy.types.Mesh:
    """A UV sphere: quads between rings, triangle fans at the poles, per-corner UVs."""
    theta = np.linspace(0.0, math.pi, rings + 1)[1:-1]  # interior rings, top to bottom
    phi = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), st * np.sin(phi), ct * np.ones_like(phi)], -1)
    verts = np.concatenate([[[0, 0, 1]], ring.reshape(-1, 3), [[0, 0, -1]]]) * radius
    top, bottom = 0, len(verts) - 1
    nring = rings - 1

    # quads, counter-clockwise seen from outside: (i, j) (i+1, j) (i+1, j+1) (i, j+1)
    i, j = np.meshgrid(np.arange(nring - 1), np.arange(segments), indexing="ij")
    i, j = i.ravel(), j.ravel()
    ci = np.stack([i, i + 1, i + 1, i], 1)
    cj = np.stack([j, j, j + 1, j + 1], 1)
    quads = 1 + ci * segments + cj % segments
    quad_uv = np.stack([cj / segments, 1.0 - (ci + 1) / rings], -1)

    j = np.arange(segments)
    top_tris = np.stack([np.full(segments, top), 1 + j, 1 + (j + 1) % segments], 1)
    top_uv = np.stack([np.stack([(j + 0.5) / segments, j / segments,
                                 (j + 1) / segments], 1),
                       np.stack([np.ones(segments), np.full(segments, 1 - 1 / rings),
                                 np.full(segments, 1 - 1 / rings)], 1)], -1)
    base = 1 + (nring - 1) * segments
    bot_tris = np.stack([np.full(segments, bottom), base + (j + 1) % segments, base + j], 1)
    bot_uv = np.stack([np.stack([(j + 0.5) / segments, (j + 1) / segments,
                                 j / segments], 1),
                       np.stack([np.zeros(segments), np.full(segments, 1 / rings),
                                 np.full(segments, 1 / rings)], 1)], -1)

    corners = np.concatenate([top_tris.ravel(), quads.ravel(), bot_tris.ravel()])
    sizes = np.concatenate([np.full(segments, 3), np.full(len(quads), 4),
                            np.full(segments, 3)])
    uvs = np.concatenate([top_uv.reshape(-1, 2), quad_uv.reshape(-1, 2),
                          bot_uv.reshape(-1, 2)])
    return mesh_from_arrays(name, verts, corners, sizes, uvs, smooth=True)


def torus_mesh(name: str, major: float = 1.0, minor: float = 0.3,
               major_segments: int = 48, minor_segments: int = 16) -> bpy.types.Mesh:
    """A torus around +Z with per-corner UVs."""
    u = np.linspace(0.0, 2 * math.pi, major_segments, endpoint=False)
    v = np.linspace(0.0, 2 * math.pi, minor_segments, endpoint=False)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    r = major + minor * np.cos(vv)
    verts = np.stack([r * np.cos(uu), r * np.sin(uu), minor * np.sin(vv)], -1)
    i, j = np.meshgrid(np.arange(major_segments), np.arange(minor_segments),
                       indexing="ij")
    i, j = i.ravel(), j.ravel()
    ci = np.stack([i, i + 1, i + 1, i], 1)
    cj = np.stack([j, j, j + 1, j + 1], 1)
    corners = (ci % major_segments) * minor_segments + cj % minor_segments
    uvs = np.stack([ci / major_segments, cj / minor_segments], -1)
    return mesh_from_arrays(name, verts.reshape(-1, 3), corners.ravel(), 4,
                            uvs.reshape(-1, 2), smooth=True)


def box_mesh(name: str, size: Sequence[float] = (1.0, 1.0, 1.0)) -> bpy.types.Mesh:
    """An axis-aligned box centred on the origin, flat shaded, each face UV 0..1."""
    hx, hy, hz = (s / 2 for s in size)
    verts = np.array([[-hx, -hy, -hz], [hx, -hy, -hz], [hx, hy, -hz], [-hx, hy, -hz],
                      [-hx, -hy, hz], [hx, -hy, hz], [hx, hy, hz], [-hx, hy, hz]])
    faces = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4],
                      [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])
    uvs = np.tile([[0, 0], [1, 0], [1, 1], [0, 1]], (6, 1))
    return mesh_from_arrays(name, verts, faces.ravel(), 4, uvs, smooth=False)


def cylinder_mesh(name: str, radius_bottom: float = 1.0, radius_top: float = 1.0,
                  depth: float = 2.0, segments: int = 32) -> bpy.types.Mesh:
    """A capped cylinder (or cone with ``radius_top=0``) along +Z, base at z=0.

    The side is smooth shaded (it shares vertices only with itself); caps are separate
    vertices so the rim stays sharp.
    """
    phi = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    cone = radius_top <= 0.0
    bottom = np.stack([radius_bottom * c, radius_bottom * s, np.zeros(segments)], 1)
    top = (np.array([[0.0, 0.0, depth]]) if cone else
           np.stack([radius_top * c, radius_top * s, np.full(segments, depth)], 1))
    cap_b = bottom.copy()
    verts = [bottom, top, cap_b]
    j = np.arange(segments)
    jn = (j + 1) % segments
    nb, nt = segments, len(top)
    if cone:
        side = np.stack([j, jn, np.full(segments, nb)], 1)
        side_sizes = np.full(segments, 3)
        side_uv = np.stack([np.stack([j / segments, (j + 1) / segments,
                                      (j + 0.5) / segments], 1),
                            np.stack([np.zeros(segments), np.zeros(segments),
                                      np.ones(segments)], 1)], -1)
    else:
        side = np.stack([j, jn, nb + jn, nb + j], 1)
        side_sizes = np.full(segments, 4)
        side_uv = np.stack([np.stack([j, j + 1, j + 1, j], 1) / segments,
                            np.tile([0, 0, 1, 1], (segments, 1))], -1)
    offset = nb + nt
    cap_bottom = offset + j[::-1]  # facing -Z
    cap_corners = [cap_bottom]
    cap_sizes = [segments]
    cap_uvs = [np.stack([0.5 + 0.5 * c[::-1], 0.5 + 0.5 * s[::-1]], 1)]
    if not cone:
        verts.append(top.copy())
        cap_corners.append(offset + segments + j)  # facing +Z
        cap_sizes.append(segments)
        cap_uvs.append(np.stack([0.5 + 0.5 * c, 0.5 + 0.5 * s], 1))
    corners = np.concatenate([side.ravel(), *cap_corners])
    sizes = np.concatenate([side_sizes, cap_sizes])
    uvs = np.concatenate([side_uv.reshape(-1, 2), *cap_uvs])
    mesh = mesh_from_arrays(name, np.concatenate(verts), corners, sizes, uvs,
                            smooth=True)
    # Caps are flat.
    flags = np.ones(len(sizes), bool)
    flags[len(side_sizes):] = False
    mesh.polygons.foreach_set("use_smooth", flags)
    mesh.update()
    return mesh


def lathe_mesh(name: str, radius: Sequence[float], height: Sequence[float],
               segments: int = 48) -> bpy.types.Mesh:
    """A surface of revolution about +Z: the profile (radius[i], height[i]) from bottom
    to top, open at both ends unless a radius is 0 there. Smooth, per-corner UVs.
    """
    rad = np.asarray(radius, float)
    z = np.asarray(height, float)
    phi = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    verts = np.stack([rad[:, None] * np.cos(phi), rad[:, None] * np.sin(phi),
                      np.broadcast_to(z[:, None], (len(z), segments))], -1)
    i, j = np.meshgrid(np.arange(len(z) - 1), np.arange(segments), indexing="ij")
    i, j = i.ravel(), j.ravel()
    ci = np.stack([i, i, i + 1, i + 1], 1)
    cj = np.stack([j, j + 1, j + 1, j], 1)
    corners = ci * segments + cj % segments
    uvs = np.stack([cj / segments, ci / (len(z) - 1)], -1)
    return mesh_from_arrays(name, verts.reshape(-1, 3), corners.ravel(), 4,
                            uvs.reshape(-1, 2), smooth=True)


# --------------------------------------------------------------------------------------
# images
# --------------------------------------------------------------------------------------


def image_from_array(name: str, pixels: np.ndarray,
                     colorspace: str = "sRGB") -> bpy.types.Image:
    """A generated (in-memory) image from (H, W, 3|4) floats in [0, 1], row 0 at the
    bottom as Blender stores it.
    """
    h, w = pixels.shape[:2]
    if pixels.shape[2] == 3:
        pixels = np.concatenate([pixels, np.ones((h, w, 1))], axis=2)
    img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=False)
    img.colorspace_settings.name = colorspace
    img.pixels.foreach_set(np.ascontiguousarray(pixels, np.float32).ravel())
    img.update()
    return img


def write_png(pixels: np.ndarray, path: str) -> None:
    """Write (H, W, 3|4) floats in [0, 1] to an 8-bit PNG through Blender's image IO
    (no OpenImageIO: a plain ``blender --python`` does not have it on sys.path).
    """
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = image_from_array("__png_writer__", pixels, "sRGB")
    tmp.filepath_raw = path
    tmp.file_format = "PNG"
    tmp.save()
    bpy.data.images.remove(tmp)


def disk_image(name: str, pixels: np.ndarray, path: str,
               colorspace: str = "sRGB") -> bpy.types.Image:
    """Write ``pixels`` as a PNG at ``path`` and load it as an image datablock."""
    write_png(pixels, path)
    img = bpy.data.images.load(path, check_existing=False)
    img.name = name
    img.colorspace_settings.name = colorspace
    return img


def packed_image(name: str, pixels: np.ndarray,
                 colorspace: str = "Non-Color") -> bpy.types.Image:
    """An image packed into the .blend (no file needed on disk)."""
    img = image_from_array(name, pixels, colorspace)
    img.file_format = "PNG"
    img.filepath_raw = f"//{name}.png"  # a nominal path; the data is the packed PNG
    img.pack()
    return img


# --------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------


def script_args(argv: Sequence[str] | None = None) -> list[str]:
    """Arguments for a scene script: those after "--" when present (``blender -b
    --python script.py -- OUT.blend``), else everything after the script name.
    """
    argv = list(sys.argv if argv is None else argv)
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    return argv[1:]


def main(name: str, argv: Sequence[str] | None = None) -> None:
    """Entry point of ``python -m lightspeed.scenes.NAME OUT.blend``: build and save.

    Also ``python -m blender_scenes.NAME`` or ``python blender_scenes/NAME.py`` in a
    checkout, and ``blender -b --python .../NAME.py -- OUT.blend``.  The scene is built by
    the package this module belongs to (``lightspeed.scenes`` or ``blender_scenes``).
    """
    import importlib

    package = importlib.import_module(__package__)
    args = script_args(argv)
    if len(args) != 1 or not args[0].endswith(".blend"):
        raise SystemExit(f"usage: python -m {__package__}.{name} OUT.blend\n"
                         f"   or: blender -b --python {os.path.dirname(__file__)}/{name}.py"
                         f" -- OUT.blend")
    path = package.save(name, args[0])
    print(f"saved {name} to {path}")
