"""The scene graph of stages from other tools read by read_usd as Blender's own USD
import renders it (issue 17): material binding purposes (``full``, falling back to
``allPurpose``, then ``preview``) and collection-based bindings, proxy and guide purposes
and invisible prims left out, scenegraph instances (instanceable references) and point
instancers placed as Blender's depsgraph instances, and the smooth vertex normals Blender
gives a mesh without authored normals."""

from __future__ import annotations

import bpy
import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdShade

from lightspeed.compiler.usd import read_usd
from tests.cli.test_cycles_usd_foreign import _box_mesh, _material, scenegraph_stage

TOL = 1e-5


def _blender_instances() -> list[tuple[str, tuple[str, ...], np.ndarray]]:
    """(mesh, materials, world matrix) of every mesh Cycles renders, sorted."""
    dg = bpy.context.evaluated_depsgraph_get()
    out = []
    for inst in dg.object_instances:
        if inst.object.type == "MESH":
            ob = inst.object.original
            out.append((ob.data.name, tuple(m.name for m in ob.data.materials if m),
                        np.array(inst.matrix_world, dtype=np.float64)))
    return sorted(out, key=lambda r: (r[0], tuple(np.round(r[2], 4).ravel())))


def _our_instances(snap) -> list[tuple[str, tuple[str, ...], np.ndarray]]:
    out = [(i.mesh, tuple(i.materials), np.asarray(i.matrix_world, dtype=np.float64))
           for i in snap.instances]
    return sorted(out, key=lambda r: (r[0], tuple(np.round(r[2], 4).ravel())))


@pytest.fixture(scope="module")
def scenegraph(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("sg") / "scenegraph.usda")
    scenegraph_stage(path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    return path, _blender_instances(), read_usd(path)


def test_instances_and_bindings_are_blenders(scenegraph) -> None:
    _, theirs, snap = scenegraph
    ours = _our_instances(snap)
    assert [(m, b) for m, b, _ in ours] == [(m, b) for m, b, _ in theirs]
    for (name, _, a), (_, _, b) in zip(ours, theirs):
        assert np.abs(a - b).max() <= TOL, name


def test_the_stage_covers_what_it_claims(scenegraph) -> None:
    """Instances from both kinds of instancing, both purpose bindings, the collection
    binding; the proxy, guide and invisible walls (which would hide the rest) absent."""
    path, _, snap = scenegraph
    by_mesh: dict[str, list] = {}
    for i in snap.instances:
        by_mesh.setdefault(i.mesh, []).append(i)
    assert len(by_mesh["Pole"]) == 2 and len(by_mesh["Knob"]) == 2  # instanceable refs
    assert len(by_mesh["Ball"]) == 2 and len(by_mesh["Cube"]) == 3  # point instancer
    assert all(i.is_instance for m in ("Pole", "Ball", "Cube") for i in by_mesh[m])
    mats = {i.mesh: i.materials for i in snap.instances}
    assert mats["Crate"] == ["Red"] and mats["Panel"] == ["Green"]
    assert mats["Block"] == ["Yellow"]
    assert not {"Proxy", "Guide", "Hidden"} & set(by_mesh)


def test_all_purpose_wins_over_preview_and_preview_is_the_last_resort(tmp_path) -> None:
    path = str(tmp_path / "bind.usda")
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
    a = _material(st, "/W/Looks/All", (0.1, 0.2, 0.9), 0.5)
    p = _material(st, "/W/Looks/Preview", (0.1, 0.9, 0.1), 0.5)
    both = _box_mesh(st, "/W/Both", (1, 1, 1))
    api = UsdShade.MaterialBindingAPI.Apply(both.GetPrim())
    api.Bind(p, materialPurpose=UsdShade.Tokens.preview)
    api.Bind(a)
    only = _box_mesh(st, "/W/PreviewOnly", (1, 1, 1))
    only.AddTranslateOp().Set(Gf.Vec3d(2, 0, 0))
    UsdShade.MaterialBindingAPI.Apply(only.GetPrim()).Bind(
        p, materialPurpose=UsdShade.Tokens.preview)
    st.GetRootLayer().Save()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    theirs = {o.name: [m.name for m in o.data.materials] for o in bpy.data.objects}
    ours = {i.name: i.materials for i in read_usd(path).instances}
    assert ours == theirs == {"Both": ["All"], "PreviewOnly": ["Preview"]}


@pytest.mark.parametrize("orientation, scheme", [
    (UsdGeom.Tokens.rightHanded, UsdGeom.Tokens.none),
    (UsdGeom.Tokens.leftHanded, UsdGeom.Tokens.none),
    (UsdGeom.Tokens.rightHanded, UsdGeom.Tokens.catmullClark)])
def test_mesh_without_normals_is_smooth_as_in_blender(tmp_path, orientation, scheme) -> None:
    """Smooth vertex normals whatever the subdivision scheme; a catmullClark mesh is its
    control cage (Blender's import adds no Subdivision modifier at its defaults); a
    left-handed mesh's faces reversed and triangulated as Blender does."""
    path = str(tmp_path / "smooth.usda")
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
    box = _box_mesh(st, "/Box", (1.0, 2.0, 0.5))
    box.CreateOrientationAttr(orientation)
    box.CreateSubdivisionSchemeAttr(scheme)
    st.GetRootLayer().Save()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    assert not bpy.data.objects["Box"].modifiers
    me = bpy.data.objects["Box"].data
    me.calc_loop_triangles()
    n = len(me.loop_triangles)
    loops = np.zeros(n * 3, np.int32)
    me.loop_triangles.foreach_get("loops", loops)
    corner = np.zeros((len(me.loops), 3), np.float32)
    me.corner_normals.foreach_get("vector", corner.ravel())
    tri_verts = np.zeros(n * 3, np.int32)
    me.loop_triangles.foreach_get("vertices", tri_verts)
    theirs = {tuple(sorted(map(int, tri_verts[3 * k:3 * k + 3]))):
              corner[loops[3 * k:3 * k + 3]][np.argsort(tri_verts[3 * k:3 * k + 3])]
              for k in range(n)}
    mesh = read_usd(path).meshes["Box"]
    assert len(mesh.triangles) == n
    for tri, nrm in zip(mesh.triangles, mesh.corner_normals):
        key = tuple(sorted(map(int, tri)))
        assert np.abs(nrm[np.argsort(tri)] - theirs[key]).max() <= TOL, key
