"""UsdGeom implicit prims (Sphere, Cube, Cylinder, Cone, Capsule, Plane) read by read_usd
as the meshes Blender's own USD import builds from them (issue 17)."""

from __future__ import annotations

import bpy
import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

from lightspeed.compiler.scene import SnapshotError
from lightspeed.compiler.usd import read_usd

# (prim name, schema, attributes), authored on a Y-up centimetre stage with transforms.
_SHAPES = [
    ("Ball", UsdGeom.Sphere, {"radius": 50.0}),
    ("Box", UsdGeom.Cube, {"size": 80.0}),
    ("Tube", UsdGeom.Cylinder, {"radius": 20.0, "height": 60.0, "axis": "X"}),
    ("Spike", UsdGeom.Cone, {"radius": 25.0, "height": 70.0, "axis": "Y"}),
    ("Pill", UsdGeom.Capsule, {"radius": 15.0, "height": 40.0, "axis": "Z"}),
    ("Floor", UsdGeom.Plane, {"width": 300.0, "length": 200.0, "axis": "Y"}),
    ("Wall", UsdGeom.Plane, {"width": 120.0, "length": 90.0, "axis": "X"}),
    ("Taper", "Cylinder_1", {"radiusBottom": 30.0, "radiusTop": 10.0, "height": 50.0}),
]


def _stage(path: str) -> None:
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(st, 0.01)
    root = UsdGeom.Xform.Define(st, "/World")
    st.SetDefaultPrim(root.GetPrim())
    for i, (name, schema, attrs) in enumerate(_SHAPES):
        if isinstance(schema, str):
            prim = st.DefinePrim(f"/World/{name}", schema)
            xf = UsdGeom.Xformable(prim)
            for k, v in attrs.items():
                prim.CreateAttribute(k, Sdf.ValueTypeNames.Double).Set(v)
        else:
            g = schema.Define(st, f"/World/{name}")
            prim, xf = g.GetPrim(), g
            for k, v in attrs.items():
                getattr(g, f"Create{k[0].upper()}{k[1:]}Attr")(v)
        xf.AddTranslateOp().Set(Gf.Vec3d(40.0 * i - 100.0, 10.0 * i, -5.0 * i))
        xf.AddRotateXYZOp().Set(Gf.Vec3d(10.0 * i, 20.0, -7.0 * i))
    st.GetRootLayer().Save()


def _area(tri_points: np.ndarray) -> float:
    a, b, c = tri_points[:, 0], tri_points[:, 1], tri_points[:, 2]
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("implicit") / "shapes.usda")
    _stage(path)
    snap = read_usd(path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.usd_import(filepath=path) == {"FINISHED"}
    blender = {}
    for obj in bpy.data.objects:
        if obj.type != "MESH":
            continue
        m = obj.data
        mw = np.array(obj.matrix_world)
        co = np.array([v.co for v in m.vertices], np.float64)
        world = co @ mw[:3, :3].T + mw[:3, 3]
        tris = [(p.vertices[0], p.vertices[j], p.vertices[j + 1])
                for p in m.polygons for j in range(1, len(p.vertices) - 1)]
        blender[obj.name] = {"points": world, "tris": np.array(tris),
                             "smooth": {p.use_smooth for p in m.polygons},
                             "normals": np.array([v.normal for v in m.vertices])}
    return snap, blender


@pytest.mark.parametrize("name", [s[0] for s in _SHAPES])
def test_implicit_prim_matches_blender_import(both, name):
    snap, blender = both
    assert not [d for d in snap.diagnostics if name in d], snap.diagnostics
    inst = next(i for i in snap.instances if i.name == name)
    mesh = snap.meshes[inst.mesh]
    m = np.asarray(inst.matrix_world)
    ours = np.asarray(mesh.positions, np.float64) @ m[:3, :3].T + m[:3, 3]
    ref = blender[name]
    assert len(mesh.triangles) == len(ref["tris"])
    assert np.allclose(ours.min(0), ref["points"].min(0), atol=1e-5)
    assert np.allclose(ours.max(0), ref["points"].max(0), atol=1e-5)
    ours_area = _area(ours[np.asarray(mesh.triangles)])
    assert ours_area == pytest.approx(_area(ref["points"][ref["tris"]]), rel=1e-5)
    # Same points in the same order; both meshes are in the prim's own space, so the
    # smooth normals compare directly with Blender's vertex normals.
    assert np.allclose(ours, ref["points"], atol=1e-5)
    n = np.asarray(mesh.corner_normals, np.float64).reshape(-1, 3)
    corner_vertex = np.asarray(mesh.triangles).reshape(-1)
    if ref["smooth"] == {True}:
        expect = ref["normals"][corner_vertex]
        expect /= np.linalg.norm(expect, axis=1, keepdims=True)
        assert np.allclose(n, expect, atol=1e-4)
    else:  # flat: every corner of a triangle has the face normal
        tri = np.asarray(mesh.positions, np.float64)[np.asarray(mesh.triangles)]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        fn /= np.linalg.norm(fn, axis=1, keepdims=True)
        assert np.allclose(n.reshape(-1, 3, 3), fn[:, None, :], atol=1e-5)


def test_bad_implicit_prim_is_named(tmp_path):
    path = str(tmp_path / "bad.usda")
    st = Usd.Stage.CreateNew(path)
    UsdGeom.Sphere.Define(st, "/Flat").CreateRadiusAttr(0.0)
    st.GetRootLayer().Save()
    with pytest.raises(SnapshotError, match="/Flat.*radius 0"):
        read_usd(path)
