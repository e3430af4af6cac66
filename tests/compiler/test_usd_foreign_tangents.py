"""MikkTSpace tangents of meshes read from USD stages (issue 17), against Blender's own
``Mesh.calc_tangents`` (bpy 5.0.1) on the same triangles, corner normals and UVs: a UV
sphere (seams, poles), a cube with seams (flat), a grid with a mirrored and a rotated
UV island, a sphere with a flat-shaded band, and degenerate cases (a zero-UV-area
triangle, a triangle with two coincident corners); then the reader's tangents of a
stage's normal-mapped meshes against Blender's on the reader's own triangles."""

from __future__ import annotations

import math

import bpy
import bmesh  # noqa: I001 - bmesh is importable only after bpy
import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

from lightspeed.compiler.usd import read_usd
from lightspeed.compiler.usd.tangents import mikktspace

#: Tangent tolerance (measured: 1.2e-7 on smooth meshes, 0 on flat ones; float32 rounding:
#: Blender sums group contributions in float32 in triangle order, this in float64).
TOL = 1e-6


def _get(coll, attr: str, n: int, width: int) -> np.ndarray:
    buf = np.empty(n * width, np.float32)
    coll.foreach_get(attr, buf)
    return buf.reshape(n, width) if width > 1 else buf


def _triangulated(me) -> None:
    bm = bmesh.new()
    bm.from_mesh(me)
    bmesh.ops.triangulate(bm, faces=bm.faces[:])
    bm.to_mesh(me)
    bm.free()


def _compare(me, uv: str = "UVMap") -> tuple[float, float]:
    """Blender's tangents of the all-triangle mesh ``me`` against ours on its data:
    (largest tangent difference, fraction of corners whose sign differs)."""
    nl = len(me.loops)
    nt = len(me.polygons)
    assert nl == 3 * nt
    pos = _get(me.vertices, "co", len(me.vertices), 3)
    tris = np.empty(nl, np.int32)
    me.loops.foreach_get("vertex_index", tris)
    normals = _get(me.corner_normals, "vector", nl, 3)
    uvs = _get(me.uv_layers[uv].uv, "vector", nl, 2)
    me.calc_tangents(uvmap=uv)
    want = _get(me.loops, "tangent", nl, 3)
    want_sign = _get(me.loops, "bitangent_sign", nl, 1)
    got = mikktspace(pos, tris.reshape(nt, 3), normals.reshape(nt, 3, 3),
                     uvs.reshape(nt, 3, 2)).reshape(nl, 4)
    return float(np.abs(got[:, :3] - want).max()), float(np.mean(got[:, 3] != want_sign))


def _fresh():
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _object_mesh(op, **kw):
    op(**kw)
    me = bpy.context.active_object.data
    _triangulated(me)
    return me


def test_uv_sphere_smooth() -> None:
    _fresh()
    me = _object_mesh(bpy.ops.mesh.primitive_uv_sphere_add, segments=24, ring_count=12)
    me.shade_smooth()
    err, signs = _compare(me)
    assert err <= TOL and signs == 0.0, (err, signs)


def test_cube_with_seams_flat() -> None:
    _fresh()
    me = _object_mesh(bpy.ops.mesh.primitive_cube_add)
    me.shade_flat()
    err, signs = _compare(me)
    assert err <= TOL and signs == 0.0, (err, signs)


def test_grid_with_mirrored_and_rotated_islands() -> None:
    """A smooth, bumped grid whose UVs are mirrored (u -> -u) on the left third and
    rotated 90 degrees on the right third: sign -1 where mirrored, seams between."""
    _fresh()
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=9, y_subdivisions=7, size=2.0)
    me = bpy.context.active_object.data
    for v in me.vertices:
        v.co.z = 0.15 * math.sin(2.0 * v.co.x) * math.cos(3.0 * v.co.y)
    bm = bmesh.new()
    bm.from_mesh(me)
    uv = bm.loops.layers.uv.active
    for f in bm.faces:
        cx = f.calc_center_median().x
        for lp in f.loops:
            u, v = lp[uv].uv
            if cx < -0.34:
                lp[uv].uv = (-u, v)
            elif cx > 0.34:
                lp[uv].uv = (1.0 - v, u)
    bmesh.ops.triangulate(bm, faces=bm.faces[:])
    bm.to_mesh(me)
    bm.free()
    me.shade_smooth()
    err, signs = _compare(me)
    assert err <= TOL and signs == 0.0, (err, signs)
    assert (np.array([lp.bitangent_sign for lp in me.loops]) < 0).any()


def test_sphere_with_a_flat_band() -> None:
    _fresh()
    me = _object_mesh(bpy.ops.mesh.primitive_uv_sphere_add, segments=16, ring_count=8)
    me.shade_smooth()
    for p in me.polygons:
        p.use_smooth = abs(p.center.z) > 0.3
    err, signs = _compare(me)
    assert err <= TOL and signs == 0.0, (err, signs)


def test_degenerate_triangles() -> None:
    """A grid with one triangle's UVs collapsed to a point (zero UV area: it joins its
    neighbours' group) and one triangle whose corners share a position (degenerate:
    its corners copy their welded vertex's space)."""
    _fresh()
    me = _object_mesh(bpy.ops.mesh.primitive_grid_add, x_subdivisions=4, y_subdivisions=4,
                      size=2.0)
    me.shade_smooth()
    layer = me.uv_layers["UVMap"].uv
    p = me.polygons[5]
    for li in p.loop_indices:
        layer[li].vector = layer[p.loop_indices[0]].vector.copy()
    err, signs = _compare(me)
    assert err <= TOL and signs == 0.0, (err, signs)
    # move a vertex onto its neighbour: the triangles with both are degenerate
    i, j = me.edges[7].vertices
    me.vertices[i].co = me.vertices[j].co.copy()
    err, signs = _compare(me)
    assert err <= TOL and signs == 0.0, (err, signs)


# --------------------------------------------------------------------------- the reader


def _stage(path: str) -> None:
    """A bumped smooth grid and a flat box of quads with UV seams, both normal-mapped,
    and a plain quad whose material has no normal map (it gets no tangents)."""
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
    mat = UsdShade.Material.Define(st, "/W/Bumpy")
    surf = UsdShade.Shader.Define(st, "/W/Bumpy/S")
    surf.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(st, "/W/Bumpy/N")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("n.png")
    surf.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    plain = UsdShade.Material.Define(st, "/W/Plain")
    ps = UsdShade.Shader.Define(st, "/W/Plain/S")
    ps.CreateIdAttr("UsdPreviewSurface")
    plain.CreateSurfaceOutput().ConnectToSource(ps.ConnectableAPI(), "surface")
    k = 6
    pts = [(x / k * 2 - 1, y / k * 2 - 1, 0.2 * math.sin(3 * x / k) * math.cos(2 * y / k))
           for y in range(k + 1) for x in range(k + 1)]
    faces = [(y * (k + 1) + x, y * (k + 1) + x + 1, (y + 1) * (k + 1) + x + 1,
              (y + 1) * (k + 1) + x) for y in range(k) for x in range(k)]
    grid = UsdGeom.Mesh.Define(st, "/W/Grid")
    grid.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
    grid.CreateFaceVertexCountsAttr([4] * len(faces))
    grid.CreateFaceVertexIndicesAttr([i for f in faces for i in f])
    UsdGeom.PrimvarsAPI(grid).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        [Gf.Vec2f(x / k, y / k) for y in range(k + 1) for x in range(k + 1)])
    box = UsdGeom.Mesh.Define(st, "/W/Box")
    c = [(x, y, z) for z in (2, 3) for y in (-0.5, 0.5) for x in (-0.5, 0.5)]
    bf = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    box.CreatePointsAttr([Gf.Vec3f(*p) for p in c])
    box.CreateFaceVertexCountsAttr([4] * 6)
    box.CreateFaceVertexIndicesAttr([i for f in bf for i in f])
    box.CreateNormalsAttr([Gf.Vec3f(*nn) for nn in ((0, 0, -1), (0, 0, 1), (0, -1, 0),
                                                     (0, 1, 0), (-1, 0, 0), (1, 0, 0))
                           for _ in range(4)])
    box.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    UsdGeom.PrimvarsAPI(box).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying).Set(
        [Gf.Vec2f(*t) for i in range(6) for t in
         ((i / 6, 0), ((i + 1) / 6, 0), ((i + 1) / 6, 1), (i / 6, 1))])
    quad = UsdGeom.Mesh.Define(st, "/W/Quad")
    quad.CreatePointsAttr([(3, 0, 0), (4, 0, 0), (4, 1, 0), (3, 1, 0)])
    quad.CreateFaceVertexCountsAttr([4])
    quad.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    UsdGeom.PrimvarsAPI(quad).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        [(0, 0), (1, 0), (1, 1), (0, 1)])
    for prim, m in ((grid, mat), (box, mat), (quad, plain)):
        UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(m)
    st.GetRootLayer().Save()


def test_reader_tangents_are_blenders(tmp_path) -> None:
    """The reader computes tangents for the normal-mapped meshes only, on its own
    triangles and corner normals, equal to Blender's ``calc_tangents`` of them."""
    from lightspeed.addon.engine.export.meshes import triangle_tangents

    path = str(tmp_path / "tangents.usda")
    _stage(path)
    snap = read_usd(path)
    assert set(snap.meshes["Grid"].tangents) == {"st"}
    assert set(snap.meshes["Box"].tangents) == {"st"}
    assert not snap.meshes["Quad"].tangents
    _fresh()
    for key in ("Grid", "Box"):
        mesh = snap.meshes[key]
        want = triangle_tangents(mesh, "st")
        got = mesh.tangents["st"]
        assert np.abs(got[..., :3] - want[..., :3]).max() <= TOL, key
        assert np.array_equal(got[..., 3], want[..., 3]), key
