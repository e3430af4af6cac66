"""UsdPreviewSurface textures of stages from other tools read by read_usd as Blender's
own USD import builds them (issue 17): the Image Texture's extension (from wrapS) and
colour space (sourceColorSpace), the Vector Math multiply-add of the texture's scale and
bias, the Mapping node of a UsdTransform2d and the UV Map feeding it: the same nodes,
links and values in the snapshot as in Blender's node tree after ``wm.usd_import``."""

from __future__ import annotations

import bpy
import pytest

from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

from lightspeed.compiler.usd import read_usd
from tests.cli.test_cycles_usd_foreign import textured_stage

TOL = 1e-6

#: What is compared on each node kind: Blender property names, and input identifiers.
SETTINGS = {"ShaderNodeTexImage": ("extension", "interpolation"),
            "ShaderNodeVectorMath": ("operation",), "ShaderNodeMapping": ("vector_type",),
            "ShaderNodeUVMap": ("uv_map",), "ShaderNodeNormalMap": ("space", "uv_map")}
INPUTS = {"ShaderNodeVectorMath": ("Vector_001", "Vector_002"),
          "ShaderNodeMapping": ("Location", "Rotation", "Scale"),
          "ShaderNodeNormalMap": ("Strength",)}


def _values(v) -> tuple[float, ...]:
    return tuple(float(x) for x in (v if hasattr(v, "__len__") else (v,)))


def _blender_tree(mat) -> dict:
    nodes = {}
    for n in mat.node_tree.nodes:
        d = {"settings": {k: getattr(n, k) for k in SETTINGS.get(n.bl_idname, ())},
             "inputs": {k: _values(n.inputs[k].default_value)
                        for k in INPUTS.get(n.bl_idname, ())}}
        if n.bl_idname == "ShaderNodeTexImage":
            d["colorspace"] = n.image.colorspace_settings.name
        nodes[n.name] = (n.bl_idname, d)
    links = {(l.from_node.name, l.from_socket.identifier, l.to_node.name,
              l.to_socket.identifier) for l in mat.node_tree.links}
    return {"nodes": nodes, "links": links}


def _our_tree(snap, name: str) -> dict:
    tree = snap.materials[name].node_tree
    nodes = {}
    for n in tree.nodes:
        d = {"settings": {k: n.settings[k] for k in SETTINGS.get(n.type, ())},
             "inputs": {k: _values(n.input(k).default) for k in INPUTS.get(n.type, ())}}
        if n.type == "ShaderNodeTexImage":
            d["colorspace"] = snap.images[n.image].colorspace
        nodes[n.name] = (n.type, d)
    links = {(lk.from_node, lk.from_socket, lk.to_node, lk.to_socket) for lk in tree.links}
    return {"nodes": nodes, "links": links}


@pytest.fixture(scope="module")
def trees(tmp_path_factory) -> dict:
    path = str(tmp_path_factory.mktemp("tex") / "textured.usda")
    textured_stage(path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    snap = read_usd(path)
    return {m.name: (_blender_tree(m), _our_tree(snap, m.name)) for m in bpy.data.materials}


@pytest.mark.parametrize("material", ["Floor", "Ramp"])
def test_texture_nodes_are_blenders(trees, material) -> None:
    theirs, ours = trees[material]
    assert ours["links"] == theirs["links"]
    assert set(ours["nodes"]) == set(theirs["nodes"])
    for name, (kind, d) in theirs["nodes"].items():
        our_kind, od = ours["nodes"][name]
        assert our_kind == kind, name
        assert od["settings"] == d["settings"], name
        assert od.get("colorspace") == d.get("colorspace"), name
        for key, want in d["inputs"].items():
            assert od["inputs"][key] == pytest.approx(want, abs=TOL), (name, key)


def test_the_set_covers_scale_bias_transform_wrap_and_raw(trees) -> None:
    """The stage has what this file checks: both nodes Blender adds, two wrap modes and
    both colour spaces (a changed builder must not silently drop one)."""
    floor, ramp = trees["Floor"][0]["nodes"], trees["Ramp"][0]["nodes"]
    kinds = {k for k, _ in floor.values()}
    assert {"ShaderNodeVectorMath", "ShaderNodeMapping"} <= kinds
    images = [d for k, d in list(floor.values()) + list(ramp.values())
              if k == "ShaderNodeTexImage"]
    assert {d["settings"]["extension"] for d in images} == {"REPEAT", "MIRROR"}
    assert {d["colorspace"] for d in images} == {"sRGB", "Non-Color"}


# --------------------------------------------------------------------------- float inputs

#: The input each node's chain continues from, toward the image.
_UPSTREAM = {"ShaderNodeTexImage": "Vector", "ShaderNodeVectorMath": "Vector",
             "ShaderNodeSeparateColor": "Color", "ShaderNodeMapping": "Vector"}
_SOCKETS = ("Base Color", "Roughness", "Metallic", "Alpha", "Coat Weight", "Coat Roughness",
            "Emission Color", "IOR")


def _blender_chain(mat, node: str, sock: str):
    """What feeds ``node.sock``, back to the UV: (kind, output, colour space, values)."""
    links = [lk for lk in mat.node_tree.links
             if lk.to_node.name == node and lk.to_socket.identifier == sock]
    if not links:
        return None
    n, out = links[0].from_node, links[0].from_socket.identifier
    cs = n.image.colorspace_settings.name if n.bl_idname == "ShaderNodeTexImage" else None
    vals = tuple(round(float(x), 5) for k in ("Vector_001", "Vector_002")
                 for x in n.inputs[k].default_value) \
        if n.bl_idname == "ShaderNodeVectorMath" else None
    up = _UPSTREAM.get(n.bl_idname)
    return (n.bl_idname, out, cs, vals), (_blender_chain(mat, n.name, up) if up else None)


def _our_chain(snap, tree, node: str, sock: str):
    links = [lk for lk in tree.links if lk.to_node == node and lk.to_socket == sock]
    if not links:
        return None
    n, out = tree.node(links[0].from_node), links[0].from_socket
    cs = snap.images[n.image].colorspace if n.type == "ShaderNodeTexImage" else None
    vals = tuple(round(float(x), 5) for k in ("Vector_001", "Vector_002")
                 for x in n.input(k).default) if n.type == "ShaderNodeVectorMath" else None
    up = _UPSTREAM.get(n.type)
    return (n.type, out, cs, vals), (_our_chain(snap, tree, n.name, up) if up else None)


def _float_stage(path: str, image: str) -> None:
    """Textures on the float inputs, as tools write them: one texture's r, g and a on
    roughness, metallic and opacity; another's rgb on emission and its b on the coat
    (``auto`` on a colour and a float input of one image); r and a after a scale and
    bias; and a diffuse texture of an image another material reads as data."""
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
    n = [0]

    def material(wire) -> None:
        name = f"M{n[0]}"
        mesh = UsdGeom.Mesh.Define(st, f"/W/Q{n[0]}")
        mesh.CreatePointsAttr([(n[0], 0, 0), (n[0] + 1, 0, 0), (n[0] + 1, 1, 0), (n[0], 1, 0)])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        mat = UsdShade.Material.Define(st, f"/W/{name}")
        surf = UsdShade.Shader.Define(st, f"/W/{name}/S")
        surf.CreateIdAttr("UsdPreviewSurface")

        def tex(tname: str, file: str = image, space: str = "auto",
                scale=None, bias=None) -> UsdShade.Shader:
            t = UsdShade.Shader.Define(st, f"/W/{name}/{tname}")
            t.CreateIdAttr("UsdUVTexture")
            t.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(file)
            t.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(space)
            if scale:
                t.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*scale))
                t.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*bias))
            return t

        def hook(inp: str, t: UsdShade.Shader, out: str) -> None:
            kind = Sdf.ValueTypeNames.Float3 if out == "rgb" else Sdf.ValueTypeNames.Float
            typ = Sdf.ValueTypeNames.Color3f if out == "rgb" else Sdf.ValueTypeNames.Float
            surf.CreateInput(inp, typ).ConnectToSource(t.CreateOutput(out, kind))

        wire(tex, hook)
        mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
        n[0] += 2

    def channels(tex, hook) -> None:
        t = tex("T")
        hook("roughness", t, "r")
        hook("metallic", t, "g")
        hook("opacity", t, "a")

    def shared(tex, hook) -> None:
        t = tex("T", file="other.png")
        hook("emissiveColor", t, "rgb")
        hook("clearcoat", t, "b")

    def scaled(tex, hook) -> None:
        t = tex("T", scale=(0.5, 0.5, 0.5, 0.5), bias=(0.1, 0.1, 0.1, 0.1))
        hook("roughness", t, "r")
        hook("opacity", t, "a")

    def diffuse(tex, hook) -> None:
        hook("diffuseColor", tex("T", file="third.png"), "rgb")

    def data(tex, hook) -> None:
        hook("ior", tex("T", file="third.png", space="raw"), "r")

    for wire in (channels, shared, scaled, diffuse, data):
        material(wire)
    st.GetRootLayer().Save()


def test_float_input_textures_are_blenders(tmp_path) -> None:
    import OpenImageIO as oiio
    import numpy as np

    rng = np.random.default_rng(3)
    for name in ("rgba.png", "other.png", "third.png"):
        buf = oiio.ImageBuf(rng.random((8, 8, 4)).astype(np.float32))
        buf.set_write_format(oiio.UINT8)
        buf.write(str(tmp_path / name))
    path = str(tmp_path / "floats.usda")
    _float_stage(path, "rgba.png")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    snap = read_usd(path)
    assert len(bpy.data.materials) == 5
    for mat in bpy.data.materials:
        tree = snap.materials[mat.name].node_tree
        for sock in _SOCKETS:
            assert _our_chain(snap, tree, "Principled BSDF", sock) == \
                _blender_chain(mat, "Principled BSDF", sock), (mat.name, sock)
    # what the stage is for: both kinds of channel link, and the shared image turned data
    kinds = {c[0][0] for mat in bpy.data.materials for s in _SOCKETS
             if (c := _blender_chain(mat, "Principled BSDF", s))}
    assert {"ShaderNodeSeparateColor", "ShaderNodeTexImage", "ShaderNodeVectorMath"} <= kinds
    assert bpy.data.images["third.png"].colorspace_settings.name == "Non-Color"


# --------------------------------------------------------------------------- normal maps

#: Normal-map materials: (scale, bias) of the normal texture (None: not authored), its
#: colour space, whether a diffuse texture with its own scale and bias comes first.
NORMAL_CASES = {"Plain": (None, "auto", False), "Usual": (((2,) * 4, (-1,) * 4), "raw", False),
                "Flipped": (((2, -2, 2, 1), (-1, 1, -1, 0)), "auto", True),
                "AlphaOnly": (((1,) * 4, (0, 0, 0, 0.5)), "sRGB", False),
                "Unit": (((1,) * 4, (0,) * 4), "raw", True)}


def _normal_stage(path: str) -> None:
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
    for i, (name, (sb, space, diffuse)) in enumerate(NORMAL_CASES.items()):
        mesh = UsdGeom.Mesh.Define(st, f"/W/Q{i}")
        mesh.CreatePointsAttr([(2 * i, 0, 0), (2 * i + 1, 0, 0), (2 * i + 1, 1, 0),
                               (2 * i, 1, 0)])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
            [(0, 0), (1, 0), (1, 1), (0, 1)])
        mat = UsdShade.Material.Define(st, f"/W/{name}")
        surf = UsdShade.Shader.Define(st, f"/W/{name}/S")
        surf.CreateIdAttr("UsdPreviewSurface")
        reader = UsdShade.Shader.Define(st, f"/W/{name}/R")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
        uv = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

        def tex(tname: str, file: str, space_: str, sb_) -> UsdShade.Shader:
            t = UsdShade.Shader.Define(st, f"/W/{name}/{tname}")
            t.CreateIdAttr("UsdUVTexture")
            t.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(file)
            t.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(uv)
            t.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(space_)
            if sb_:
                t.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*sb_[0]))
                t.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*sb_[1]))
            return t

        if diffuse:
            d = tex("D", "d.png", "sRGB", ((0.5,) * 4, (0.1,) * 4))
            surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
                d.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
        n = tex("N", f"n{i}.png", space, sb)
        surf.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(
            n.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
        mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    st.GetRootLayer().Save()


@pytest.fixture(scope="module")
def normal_trees(tmp_path_factory) -> dict:
    import OpenImageIO as oiio
    import numpy as np

    d = tmp_path_factory.mktemp("normals")
    for name in ["d.png"] + [f"n{i}.png" for i in range(len(NORMAL_CASES))]:
        buf = oiio.ImageBuf(np.full((4, 4, 3), (0.5, 0.5, 1.0), np.float32))
        buf.set_write_format(oiio.UINT8)
        buf.write(str(d / name))
    path = str(d / "normals.usda")
    _normal_stage(path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    snap = read_usd(path)
    return {"snap": snap, "trees": {m.name: (_blender_tree(m), _our_tree(snap, m.name))
                                    for m in bpy.data.materials}}


@pytest.mark.parametrize("material", sorted(NORMAL_CASES))
def test_normal_map_nodes_are_blenders(normal_trees, material) -> None:
    theirs, ours = normal_trees["trees"][material]
    assert ours["links"] == theirs["links"]
    assert set(ours["nodes"]) == set(theirs["nodes"])
    for name, (kind, d) in theirs["nodes"].items():
        our_kind, od = ours["nodes"][name]
        assert our_kind == kind, name
        assert od["settings"] == d["settings"], name
        assert od.get("colorspace") == d.get("colorspace"), name
        for key, want in d["inputs"].items():
            assert od["inputs"][key] == pytest.approx(want, abs=TOL), (name, key)


def test_normal_maps_cover_both_forms_and_get_tangents(normal_trees) -> None:
    """Blender's pair appears exactly where scale/bias are neither absent nor the usual
    (2, -1); every normal-mapped mesh gets tangents of its render UV map, and no
    diagnostic says a normal map was ignored."""
    pairs = {m: sum(lk[2:] == ("Normal Map", "Color") and
                    t[0]["nodes"][lk[0]][0] == "ShaderNodeVectorMath" for lk in t[0]["links"])
             for m, t in normal_trees["trees"].items()}
    assert pairs == {"Plain": 0, "Usual": 0, "Flipped": 1, "AlphaOnly": 1, "Unit": 0}
    snap = normal_trees["snap"]
    assert all(set(m.tangents) == {"st"} for m in snap.meshes.values())
    assert not [d for d in snap.diagnostics if "normal map" in d]
