"""The Blender node-tree frontend on hand-built trees, evaluated with the numpy backend.

No bpy: trees are ``scene.NodeTree`` data, shaped like the exporter's (identifiers, types,
defaults, ``settings``).  Values are read back through an Emission shader (the lowered
program's ``emission`` output is the colour) or through the BSDF response to one light.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lightspeed.compiler import ir
from lightspeed.compiler.backends.numpy_backend import Env, LightInstance, evaluate, shade
from lightspeed.compiler.closures import lower_surface
from lightspeed.compiler.frontends import blender_nodes as bn
from lightspeed.compiler.frontends import converters, principled, textures
from lightspeed.compiler.frontends._ggx_tables import vndf_albedo
from lightspeed.compiler.lights import sun_light
from lightspeed.compiler.program import compile_material
from lightspeed.compiler.scene import (Image, InterfaceSocket, Light, Link, Material, Node,
                                       NodeTree, SceneSnapshot, Socket)

# --------------------------------------------------------------------------- builders


def S(ident: str, stype: str, default=None, name: str | None = None, enabled: bool = True,
      linked: bool = False) -> Socket:
    return Socket(ident, name or ident, stype, default, enabled, linked)


def output_node() -> Node:
    return Node("Material Output", "ShaderNodeOutputMaterial",
                inputs=[S("Surface", "SHADER"), S("Volume", "SHADER"),
                        S("Displacement", "VECTOR", (0.0, 0.0, 0.0))],
                settings={"is_active_output": True, "target": "ALL"})


def emission(name: str = "Emission", color=(1.0, 1.0, 1.0, 1.0), strength: float = 1.0) -> Node:
    return Node(name, "ShaderNodeEmission",
                inputs=[S("Color", "RGBA", color), S("Strength", "VALUE", strength),
                        S("Weight", "VALUE", 0.0, enabled=False)],
                outputs=[S("Emission", "SHADER")])


def value(name: str, v: float) -> Node:
    return Node(name, "ShaderNodeValue", outputs=[S("Value", "VALUE", v)])


def rgb(name: str, c) -> Node:
    return Node(name, "ShaderNodeRGB", outputs=[S("Color", "RGBA", tuple(c) + (1.0,))])


def math_node(name: str, op: str, a: float = 0.5, b: float = 0.5, c: float = 0.0,
              clamp: bool = False) -> Node:
    return Node(name, "ShaderNodeMath",
                inputs=[S("Value", "VALUE", a), S("Value_001", "VALUE", b, name="Value"),
                        S("Value_002", "VALUE", c, name="Value")],
                outputs=[S("Value", "VALUE", 0.0)],
                settings={"operation": op, "use_clamp": clamp})


def combine_xyz(name: str, x=0.0, y=0.0, z=0.0) -> Node:
    return Node(name, "ShaderNodeCombineXYZ",
                inputs=[S("X", "VALUE", x), S("Y", "VALUE", y), S("Z", "VALUE", z)],
                outputs=[S("Vector", "VECTOR")])


def reroute(name: str, stype: str = "RGBA") -> Node:
    return Node(name, "NodeReroute", inputs=[S("Input", stype)], outputs=[S("Output", stype)])


def L(a: str, sa: str, b: str, sb: str, **kw) -> Link:
    return Link(a, sa, b, sb, **kw)


def mark_linked(tree: NodeTree) -> NodeTree:
    """Set ``Socket.linked`` as the exporter does (from the links)."""
    by = {n.name: n for n in tree.nodes}
    for ln in tree.links:
        for s in by[ln.to_node].inputs:
            if s.identifier == ln.to_socket:
                s.linked = True
        for s in by[ln.from_node].outputs:
            if s.identifier == ln.from_socket:
                s.linked = True
    return tree


def scene(nodes, links, groups=None, name: str = "M", images=None) -> SceneSnapshot:
    tree = mark_linked(NodeTree(name, list(nodes), list(links)))
    snap = SceneSnapshot(materials={name: Material(name, node_tree=tree)})
    for gname, gtree in (groups or {}).items():
        snap.node_groups[gname] = mark_linked(gtree)
    snap.images.update(images or {})
    return snap


def emitted(snap: SceneSnapshot, name: str = "M", n: int = 1, geom=None,
            editable=()) -> tuple[np.ndarray, list]:
    """The emission colour of material ``name`` (rows: samples) and the diagnostics."""
    prog, diags = bn.lower_material(snap, name, set(editable))
    ir.validate(prog)
    low = lower_surface(prog)
    out = evaluate(low, Env(n=n, geom=geom or {}), ["emission"])["emission"]
    return out, diags


def through_emission(extra_nodes, link_to_color: tuple[str, str], links=(), **kw):
    """A material whose Emission colour is fed by ``link_to_color``."""
    nodes = [output_node(), emission()] + list(extra_nodes)
    lks = [L("Emission", "Emission", "Material Output", "Surface"),
           L(link_to_color[0], link_to_color[1], "Emission", "Color")] + list(links)
    return scene(nodes, lks, **kw)


# --------------------------------------------------------------------------- basics


def test_emission_of_rgb_is_exact():
    snap = through_emission([rgb("RGB", (0.25, 0.5, 0.75))], ("RGB", "Color"))
    out, diags = emitted(snap)
    np.testing.assert_allclose(out[0], [0.25, 0.5, 0.75], rtol=1e-7)
    assert diags == []


def test_unlinked_surface_is_black_and_missing_material_is_default():
    snap = scene([output_node()], [])
    out, _ = emitted(snap)
    assert np.all(out == 0.0)
    prog, diags = bn.lower_material(snap, "Nope", set())
    # Blender's default surface: a Principled BSDF at its defaults (specular over
    # diffuse), not Cycles' own grey diffuse (issue 17: measured with Cycles 5.0.1).
    assert prog.output("surface").op == "closure_add"
    assert any("not in the scene" in str(d) for d in diags)


def test_material_without_nodes_uses_diffuse_colour():
    snap = SceneSnapshot(materials={"M": Material("M", node_tree=None,
                                                  diffuse_color=(0.1, 0.2, 0.3, 1.0))})
    prog, _ = bn.lower_material(snap, "M", set())
    assert prog.output("surface").op == "bsdf_diffuse"


def test_cycles_output_beats_all_and_active_wins():
    out_eevee = output_node()
    out_eevee.name, out_eevee.settings = "Out EEVEE", {"is_active_output": True,
                                                       "target": "EEVEE"}
    out_all = output_node()
    out_all.name, out_all.settings = "Out All", {"is_active_output": True, "target": "ALL"}
    out_cycles = output_node()
    out_cycles.name, out_cycles.settings = "Out Cycles", {"is_active_output": False,
                                                          "target": "CYCLES"}
    nodes = [out_eevee, out_all, out_cycles, emission("E1", (1, 0, 0, 1)),
             emission("E2", (0, 1, 0, 1)), emission("E3", (0, 0, 1, 1))]
    links = [L("E1", "Emission", "Out EEVEE", "Surface"),
             L("E2", "Emission", "Out All", "Surface"),
             L("E3", "Emission", "Out Cycles", "Surface")]
    out, _ = emitted(scene(nodes, links))
    np.testing.assert_array_equal(out[0], [0.0, 0.0, 1.0])


# --------------------------------------------------------------------------- links


def test_reroutes_pass_through():
    snap = through_emission([rgb("RGB", (0.1, 0.2, 0.3)), reroute("R1"), reroute("R2")],
                            ("R2", "Output"),
                            links=[L("RGB", "Color", "R1", "Input"),
                                   L("R1", "Output", "R2", "Input")])
    out, _ = emitted(snap)
    np.testing.assert_allclose(out[0], [0.1, 0.2, 0.3], rtol=1e-7)


def test_unlinked_reroute_leaves_the_default():
    snap = through_emission([reroute("R1")], ("R1", "Output"))
    out, _ = emitted(snap)
    np.testing.assert_array_equal(out[0], [1.0, 1.0, 1.0])  # the Emission Color default


def test_muted_and_invalid_links_are_ignored():
    nodes = [output_node(), emission(color=(0.3, 0.3, 0.3, 1.0)), rgb("A", (1, 0, 0))]
    for kw in ({"muted": True}, {"valid": False}):
        links = [L("Emission", "Emission", "Material Output", "Surface"),
                 L("A", "Color", "Emission", "Color", **kw)]
        out, _ = emitted(scene(nodes, links))
        np.testing.assert_allclose(out[0], [0.3, 0.3, 0.3], rtol=1e-6)


def test_link_into_a_disabled_socket_is_ignored():
    e = emission(color=(0.3, 0.3, 0.3, 1.0))
    e.inputs[0].enabled = False
    snap = scene([output_node(), e, rgb("A", (1, 0, 0))],
                 [L("Emission", "Emission", "Material Output", "Surface"),
                  L("A", "Color", "Emission", "Color")])
    out, _ = emitted(snap)
    np.testing.assert_allclose(out[0], [0.3, 0.3, 0.3], rtol=1e-6)


def test_muted_node_passes_its_linked_input():
    m = math_node("Math", "MULTIPLY", 0.3, 5.0)
    m.mute = True
    snap = through_emission([m, value("V", 0.7)], ("Math", "Value"),
                            links=[L("V", "Value", "Math", "Value")])
    out, _ = emitted(snap)
    np.testing.assert_allclose(out[0], [0.7, 0.7, 0.7], rtol=1e-7)


def test_muted_node_with_unlinked_input_leaves_the_destination_default():
    m = math_node("Math", "MULTIPLY", 0.3, 5.0)
    m.mute = True
    snap = through_emission([m], ("Math", "Value"))
    out, _ = emitted(snap)
    np.testing.assert_array_equal(out[0], [1.0, 1.0, 1.0])


def test_muted_shader_node_passes_the_first_linked_shader():
    mix = Node("Mix", "ShaderNodeMixShader", mute=True,
               inputs=[S("Fac", "VALUE", 0.5), S("Shader", "SHADER"),
                       S("Shader_001", "SHADER", name="Shader")],
               outputs=[S("Shader", "SHADER")])
    nodes = [output_node(), mix, emission("E1", (1, 0, 0, 1)), emission("E2", (0, 1, 0, 1))]
    links = [L("Mix", "Shader", "Material Output", "Surface"),
             L("E2", "Emission", "Mix", "Shader_001")]
    out, _ = emitted(scene(nodes, links))
    np.testing.assert_array_equal(out[0], [0.0, 1.0, 0.0])


def test_internal_link_priorities():
    n = Node("N", "X", inputs=[S("f", "VALUE"), S("v", "VECTOR"), S("c", "RGBA")],
             outputs=[S("oc", "RGBA"), S("ov", "VECTOR"), S("of", "VALUE"), S("os", "SHADER")])
    assert bn.internal_link(n, n.outputs[0]).identifier == "c"
    assert bn.internal_link(n, n.outputs[1]).identifier == "v"
    assert bn.internal_link(n, n.outputs[2]).identifier == "f"
    assert bn.internal_link(n, n.outputs[3]) is None
    # (linked inputs' preference is checked against Blender's own internal links in
    # tests/blender/test_frontend_scenes.py)


# --------------------------------------------------------------------------- conversions


def test_colour_to_float_is_luminance_and_vector_to_float_is_average():
    m = math_node("Math", "ADD", 0.0, 0.0)
    snap = through_emission([m, rgb("C", (0.2, 0.5, 0.9))], ("Math", "Value"),
                            links=[L("C", "Color", "Math", "Value")])
    out, _ = emitted(snap)
    np.testing.assert_allclose(out[0, 0], 0.2 * 0.2126 + 0.5 * 0.7152 + 0.9 * 0.0722, rtol=1e-6)
    snap = through_emission([m, combine_xyz("V", 0.3, 0.6, 1.2)], ("Math", "Value"),
                            links=[L("V", "Vector", "Math", "Value")])
    out, _ = emitted(snap)
    np.testing.assert_allclose(out[0, 0], 0.7, rtol=1e-6)


def test_float_broadcasts_and_vector_becomes_colour():
    out, _ = emitted(through_emission([value("V", 0.4)], ("V", "Value")))
    np.testing.assert_allclose(out[0], [0.4] * 3, rtol=1e-7)
    out, _ = emitted(through_emission([combine_xyz("X", 0.1, 0.2, 0.3)], ("X", "Vector")))
    np.testing.assert_allclose(out[0], [0.1, 0.2, 0.3], rtol=1e-7)


def test_value_into_a_shader_socket_is_an_emission():
    snap = scene([output_node(), value("V", 0.5)], [L("V", "Value", "Material Output", "Surface")])
    out, _ = emitted(snap)
    np.testing.assert_allclose(out[0], [0.5] * 3, rtol=1e-7)


def test_shader_into_a_value_socket_is_dropped():
    m = math_node("Math", "ADD", 0.25, 0.0)
    d = Node("D", "ShaderNodeBsdfDiffuse", inputs=[S("Color", "RGBA", (0.8, 0.8, 0.8, 1.0)),
                                                  S("Roughness", "VALUE", 0.0),
                                                  S("Normal", "VECTOR", (0.0, 0.0, 0.0))],
             outputs=[S("BSDF", "SHADER")])
    snap = through_emission([m, d], ("Math", "Value"), links=[L("D", "BSDF", "Math", "Value")])
    out, diags = emitted(snap)
    np.testing.assert_allclose(out[0], [0.25] * 3, rtol=1e-7)
    assert any("shader cannot feed" in str(dg) for dg in diags)


# --------------------------------------------------------------------------- groups


def _group(name: str, inner_nodes, inner_links, inputs, outputs) -> NodeTree:
    iface = [InterfaceSocket(i, nm, "INPUT", t, d) for i, nm, t, d in inputs] + \
        [InterfaceSocket(i, nm, "OUTPUT", t, None) for i, nm, t in outputs]
    gin = Node("Group Input", "NodeGroupInput",
               outputs=[S(i, t, d, name=nm) for i, nm, t, d in inputs])
    gout = Node("Group Output", "NodeGroupOutput",
                inputs=[S(i, t, name=nm) for i, nm, t in outputs],
                settings={"is_active_output": True})
    return NodeTree(name, [gin, gout] + list(inner_nodes), list(inner_links), iface)


def _group_node(name: str, group: str, inputs, outputs) -> Node:
    return Node(name, "ShaderNodeGroup", group=group,
                inputs=[S(i, t, d, name=nm) for i, nm, t, d in inputs],
                outputs=[S(i, t, name=nm) for i, nm, t in outputs])


def test_group_is_inlined_with_interface_sockets_and_defaults():
    # Inner: out = in_a * in_b (a Math node); in_b is unlinked on the group node.
    inner = _group("Times", [math_node("Mul", "MULTIPLY")],
                   [L("Group Input", "Socket_0", "Mul", "Value"),
                    L("Group Input", "Socket_1", "Mul", "Value_001"),
                    L("Mul", "Value", "Group Output", "Socket_2")],
                   inputs=[("Socket_0", "A", "VALUE", 1.0), ("Socket_1", "B", "VALUE", 1.0)],
                   outputs=[("Socket_2", "Out", "VALUE")])
    g = _group_node("G", "Times", [("Socket_0", "A", "VALUE", 1.0),
                                   ("Socket_1", "B", "VALUE", 3.0)],
                    [("Socket_2", "Out", "VALUE")])
    snap = through_emission([g, value("V", 0.25)], ("G", "Socket_2"),
                            links=[L("V", "Value", "G", "Socket_0")], groups={"Times": inner})
    out, diags = emitted(snap)
    np.testing.assert_allclose(out[0], [0.75] * 3, rtol=1e-6)  # 0.25 * group node's 3.0
    assert diags == []


def test_nested_groups_and_group_outputs_of_shaders():
    inner = _group("Inner", [math_node("Add", "ADD", 0.0, 0.5)],
                   [L("Group Input", "Socket_0", "Add", "Value"),
                    L("Add", "Value", "Group Output", "Socket_1")],
                   inputs=[("Socket_0", "X", "VALUE", 0.0)], outputs=[("Socket_1", "Y", "VALUE")])
    outer = _group("Outer", [_group_node("In", "Inner", [("Socket_0", "X", "VALUE", 0.0)],
                                         [("Socket_1", "Y", "VALUE")]), emission()],
                   [L("Group Input", "Socket_0", "In", "Socket_0"),
                    L("In", "Socket_1", "Emission", "Strength"),
                    L("Emission", "Emission", "Group Output", "Socket_1")],
                   inputs=[("Socket_0", "X", "VALUE", 0.0)],
                   outputs=[("Socket_1", "Shader", "SHADER")])
    g = _group_node("G", "Outer", [("Socket_0", "X", "VALUE", 0.25)],
                    [("Socket_1", "Shader", "SHADER")])
    snap = scene([output_node(), g], [L("G", "Socket_1", "Material Output", "Surface")],
                 groups={"Inner": inner, "Outer": outer})
    out, _ = emitted(snap)
    np.testing.assert_allclose(out[0], [0.75] * 3, rtol=1e-6)


def test_missing_group_is_a_diagnostic():
    g = _group_node("G", "Gone", [], [("Socket_0", "Out", "RGBA")])
    snap = through_emission([g], ("G", "Socket_0"))
    _, diags = emitted(snap)
    assert any("'Gone' is missing" in str(d) and d.node == "G" for d in diags)


# --------------------------------------------------------------------------- editable


def _principled_scene() -> SceneSnapshot:
    p = Node("Principled BSDF", "ShaderNodeBsdfPrincipled",
             inputs=[S("Base Color", "RGBA", (0.8, 0.2, 0.1, 1.0)), S("Metallic", "VALUE", 0.0),
                     S("Roughness", "VALUE", 0.5), S("IOR", "VALUE", 1.5),
                     S("Alpha", "VALUE", 1.0), S("Normal", "VECTOR", (0.0, 0.0, 0.0)),
                     S("Coat Weight", "VALUE", 0.0), S("Sheen Weight", "VALUE", 0.0),
                     S("Emission Color", "RGBA", (1.0, 1.0, 1.0, 1.0)),
                     S("Emission Strength", "VALUE", 0.0)],
             outputs=[S("BSDF", "SHADER")], settings={"distribution": "MULTI_GGX"})
    return scene([output_node(), p], [L("Principled BSDF", "BSDF", "Material Output", "Surface")])


def test_editable_inputs_become_material_params_with_their_defaults():
    snap = _principled_scene()
    prog, diags = bn.lower_material(snap, "M", {"M.Principled BSDF.Roughness",
                                               "M.Principled BSDF.Base Color"})
    params = prog.params()
    assert set(params) == {"M.Principled BSDF.Roughness", "M.Principled BSDF.Base Color"}
    assert params["M.Principled BSDF.Roughness"].attr("kind") == "material"
    assert params["M.Principled BSDF.Roughness"].attr("default") == 0.5
    assert params["M.Principled BSDF.Base Color"].type == ir.COLOR
    assert diags == []
    compiled = compile_material(prog, dynamic=params)
    assert compiled.dynamic_params == frozenset(params)


def test_editable_coat_weight_keeps_the_coat_lobe():
    snap = _principled_scene()
    prog, _ = bn.lower_material(snap, "M", {"M.Principled BSDF.Coat Weight"})
    ops = {n.op for n in prog.nodes}
    prog0, _ = bn.lower_material(snap, "M", set())
    assert sum(1 for n in prog.nodes if n.op == "bsdf_ggx") == \
        sum(1 for n in prog0.nodes if n.op == "bsdf_ggx") + 1
    assert "param" in ops


def test_unknown_editable_name_is_reported():
    _, diags = bn.lower_material(_principled_scene(), "M", {"M.Principled BSDF.Nope",
                                                           "Other.Node.Input"})
    msgs = [str(d) for d in diags]
    assert any("M.Principled BSDF.Nope" in m for m in msgs)
    assert not any("Other.Node.Input" in m for m in msgs)


def test_value_node_is_editable_by_its_output():
    snap = through_emission([value("Gain", 0.4)], ("Gain", "Value"))
    prog, _ = bn.lower_material(snap, "M", {"M.Gain.Value"})
    assert "M.Gain.Value" in prog.params()
    out = evaluate(lower_surface(prog), Env(n=1, params={"M.Gain.Value": 0.9}),
                   ["emission"])["emission"]
    np.testing.assert_allclose(out[0], [0.9] * 3, rtol=1e-7)


# --------------------------------------------------------------------------- diagnostics


def test_unsupported_nodes_get_a_diagnostic_and_a_fallback():
    weird = Node("Weird Shader", "ShaderNodeSomethingNew",
                 inputs=[S("Color", "RGBA", (0.2, 0.4, 0.6, 1.0))], outputs=[S("BSDF", "SHADER")])
    snap = scene([output_node(), weird], [L("Weird Shader", "BSDF", "Material Output", "Surface")])
    prog, diags = bn.lower_material(snap, "M", set())
    assert any(d.material == "M" and d.node == "Weird Shader" for d in diags)
    assert prog.output("surface").op == "bsdf_diffuse"
    compile_material(prog)  # the compile still succeeds
    odd = Node("Odd", "ShaderNodeOdd", outputs=[S("Fac", "VALUE", 0.3)])
    out, diags = emitted(through_emission([odd], ("Odd", "Fac")))
    np.testing.assert_allclose(out[0], [0.3] * 3, rtol=1e-7)
    assert any(d.node == "Odd" and "ShaderNodeOdd" in d.message for d in diags)


def test_diagnostic_names_the_node_inside_its_group():
    inner = _group("G1", [Node("Odd", "ShaderNodeOdd", outputs=[S("Fac", "VALUE", 0.0)])],
                   [L("Odd", "Fac", "Group Output", "Socket_0")], inputs=[],
                   outputs=[("Socket_0", "F", "VALUE")])
    g = _group_node("Grp", "G1", [], [("Socket_0", "F", "VALUE")])
    _, diags = emitted(through_emission([g], ("Grp", "Socket_0"), groups={"G1": inner}))
    assert any(d.node == "Grp/Odd" for d in diags)


# --------------------------------------------------------------------------- nodes


@pytest.mark.parametrize("op,a,b,expect", [("ADD", 0.25, 0.5, 0.75), ("DIVIDE", 1.0, 0.0, 0.0),
                                           ("POWER", 2.0, 0.5, math.sqrt(2.0))])
def test_math_node_uses_the_node_library(op, a, b, expect):
    out, _ = emitted(through_emission([math_node("Math", op, a, b)], ("Math", "Value")))
    np.testing.assert_allclose(out[0, 0], expect, rtol=1e-6)


def test_mix_shader_clamps_its_factor_and_add_shader_adds():
    mix = Node("Mix", "ShaderNodeMixShader",
               inputs=[S("Fac", "VALUE", 1.5), S("Shader", "SHADER"),
                       S("Shader_001", "SHADER", name="Shader")], outputs=[S("Shader", "SHADER")])
    add = Node("Add", "ShaderNodeAddShader",
               inputs=[S("Shader", "SHADER"), S("Shader_001", "SHADER", name="Shader")],
               outputs=[S("Shader", "SHADER")])
    nodes = [output_node(), mix, add, value("F", 1.5), emission("E1", (1, 0, 0, 1)),
             emission("E2", (0, 1, 0, 1)), emission("E3", (0, 0, 1, 1))]
    links = [L("Add", "Shader", "Material Output", "Surface"), L("Mix", "Shader", "Add", "Shader"),
             L("E3", "Emission", "Add", "Shader_001"), L("F", "Value", "Mix", "Fac"),
             L("E1", "Emission", "Mix", "Shader"), L("E2", "Emission", "Mix", "Shader_001")]
    out, _ = emitted(scene(nodes, links))
    np.testing.assert_allclose(out[0], [0.0, 1.0, 1.0], atol=1e-7)


def test_mapping_point_matches_euler_rotation():
    mp = Node("Mapping", "ShaderNodeMapping",
              inputs=[S("Vector", "VECTOR", (0.0, 0.0, 0.0)),
                      S("Location", "VECTOR", (0.1, 0.2, 0.3)),
                      S("Rotation", "VECTOR", (0.3, -0.4, 1.1)),
                      S("Scale", "VECTOR", (2.0, 1.0, 0.5))],
              outputs=[S("Vector", "VECTOR")], settings={"vector_type": "POINT"})
    snap = through_emission([mp, combine_xyz("V", 0.3, -0.7, 0.9)], ("Mapping", "Vector"),
                            links=[L("V", "Vector", "Mapping", "Vector")])
    out, _ = emitted(snap)
    x, y, z = 0.3, -0.4, 1.1
    rx = np.array([[1, 0, 0], [0, math.cos(x), -math.sin(x)], [0, math.sin(x), math.cos(x)]])
    ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    rz = np.array([[math.cos(z), -math.sin(z), 0], [math.sin(z), math.cos(z), 0], [0, 0, 1]])
    ref = rz @ ry @ rx @ (np.array([0.3, -0.7, 0.9]) * [2.0, 1.0, 0.5]) + [0.1, 0.2, 0.3]
    np.testing.assert_allclose(out[0], ref, rtol=1e-5, atol=1e-6)


def _ramp_node(ramp) -> Node:
    return Node("Ramp", "ShaderNodeValToRGB", inputs=[S("Fac", "VALUE", 0.5)],
                outputs=[S("Color", "RGBA"), S("Alpha", "VALUE")], settings={"color_ramp": ramp})


def test_color_ramp_linear_and_constant():
    ramp = {"interpolation": "LINEAR", "color_mode": "RGB", "hue_interpolation": "NEAR",
            "elements": [[0.2, 0.0, 0.0, 0.0, 1.0], [0.6, 1.0, 0.5, 0.0, 0.5]]}
    geom_x = np.linspace(-0.2, 1.2, 57, dtype=np.float32)
    nodes = [_ramp_node(ramp), Node("Geo", "ShaderNodeNewGeometry",
                                    outputs=[S("Position", "VECTOR")])]
    sep = Node("Sep", "ShaderNodeSeparateXYZ", inputs=[S("Vector", "VECTOR")],
               outputs=[S("X", "VALUE"), S("Y", "VALUE"), S("Z", "VALUE")])
    links = [L("Geo", "Position", "Sep", "Vector"), L("Sep", "X", "Ramp", "Fac")]
    p = np.stack([geom_x, np.zeros_like(geom_x), np.zeros_like(geom_x)], -1)
    out, _ = emitted(through_emission(nodes + [sep], ("Ramp", "Color"), links=links),
                     n=len(geom_x), geom={"P": p})
    t = np.clip((np.clip(geom_x, 0, 1) - 0.2) / 0.4, 0, 1)
    np.testing.assert_allclose(out[:, 0], t, atol=2e-3)  # Cycles' 256-entry table
    np.testing.assert_allclose(out[:, 1], 0.5 * t, atol=2e-3)
    ramp["interpolation"] = "CONSTANT"
    nodes[0] = _ramp_node(ramp)
    out, _ = emitted(through_emission(nodes + [sep], ("Ramp", "Color"), links=links),
                     n=len(geom_x), geom={"P": p})
    x = np.clip(geom_x, 0, 1)
    step = np.floor(x * 255) / 255 >= 0.6
    np.testing.assert_array_equal(out[:, 0], step.astype(np.float32))


def test_colorband_evaluate_modes_are_continuous_and_bounded():
    for ipo in ("LINEAR", "EASE", "CONSTANT", "CARDINAL", "B_SPLINE"):
        for mode in ("RGB", "HSV", "HSL"):
            ramp = {"interpolation": ipo, "color_mode": mode, "hue_interpolation": "NEAR",
                    "elements": [[0.1, 1.0, 0.0, 0.0, 1.0], [0.5, 0.0, 1.0, 0.2, 1.0],
                                 [0.9, 0.1, 0.2, 1.0, 0.0]]}
            table = converters.ramp_table(ramp)
            assert table.shape == (256, 4) and np.isfinite(table).all()
            np.testing.assert_allclose(table[0], [1.0, 0.0, 0.0, 1.0], atol=1e-6)


def test_checker_and_gradient():
    chk = Node("Checker", "ShaderNodeTexChecker",
               inputs=[S("Vector", "VECTOR"), S("Color1", "RGBA", (1, 1, 1, 1)),
                       S("Color2", "RGBA", (0, 0, 0, 1)), S("Scale", "VALUE", 2.0)],
               outputs=[S("Color", "RGBA"), S("Fac", "VALUE")])
    geo = Node("TC", "ShaderNodeTexCoord", outputs=[S("Object", "VECTOR")])
    pts = np.array([[0.1, 0.1, 0.1], [0.6, 0.1, 0.1], [0.6, 0.6, 0.1], [-0.1, 0.1, 0.1]],
                   np.float32)
    snap = through_emission([chk, geo], ("Checker", "Fac"),
                            links=[L("TC", "Object", "Checker", "Vector")])
    out, _ = emitted(snap, n=4, geom={"object": pts})
    np.testing.assert_array_equal(out[:, 0], [0.0, 1.0, 0.0, 1.0])  # as svm_checker
    grad = Node("Gradient", "ShaderNodeTexGradient", inputs=[S("Vector", "VECTOR")],
                outputs=[S("Color", "RGBA"), S("Fac", "VALUE")],
                settings={"gradient_type": "QUADRATIC"})
    out, _ = emitted(through_emission([grad], ("Gradient", "Fac")), n=4,
                     geom={"generated": pts})  # unlinked Vector is Generated
    np.testing.assert_allclose(out[:, 0], np.clip(pts[:, 0], 0, None) ** 2, rtol=1e-6)


def test_noise_texture_calls_the_library():
    noise = Node("Noise", "ShaderNodeTexNoise",
                 inputs=[S("Vector", "VECTOR"), S("W", "VALUE", 0.0, enabled=False),
                         S("Scale", "VALUE", 5.0), S("Detail", "VALUE", 2.0),
                         S("Roughness", "VALUE", 0.5), S("Lacunarity", "VALUE", 2.0),
                         S("Offset", "VALUE", 0.0, enabled=False),
                         S("Gain", "VALUE", 1.0, enabled=False),
                         S("Distortion", "VALUE", 0.0)],
                 outputs=[S("Fac", "VALUE", name="Factor"), S("Color", "RGBA")],
                 settings={"noise_dimensions": "3D", "noise_type": "FBM", "normalize": True})
    prog, diags = bn.lower_material(through_emission([noise], ("Noise", "Color")), "M", set())
    assert diags == []
    assert any(n.op == "lib" and n.attr("func") == "tex_noise" for n in prog.nodes)
    pts = np.random.default_rng(1).uniform(-1, 1, (16, 3)).astype(np.float32)
    out = evaluate(lower_surface(prog), Env(n=16, geom={"generated": pts}), ["emission"])
    assert np.isfinite(out["emission"]).all() and out["emission"].std() > 0.01


def test_image_texture_missing_is_magenta_and_generated_image_is_sampled():
    img = Node("Image", "ShaderNodeTexImage", image="Gen", inputs=[S("Vector", "VECTOR")],
               outputs=[S("Color", "RGBA"), S("Alpha", "VALUE")],
               settings={"interpolation": "Closest", "extension": "REPEAT",
                         "projection": "FLAT"})
    px = np.zeros((2, 2, 4), np.float32)
    px[..., 3] = 1.0
    px[0, 0, :3] = (1.0, 0.0, 0.0)  # bottom-left texel: v = 0 is row 0
    images = {"Gen": Image("Gen", source="GENERATED", colorspace="Non-Color", size=(2, 2),
                           pixels=px)}
    snap = through_emission([img], ("Image", "Color"), images=images)
    prog, diags = bn.lower_material(snap, "M", set())
    uv = np.array([[0.25, 0.25, 0.0], [0.75, 0.75, 0.0]], np.float32)
    env = Env(n=2, geom={"uv:": uv}, images={"Gen": textures.load_image(snap, "Gen")})
    out = evaluate(lower_surface(prog), env, ["emission"])["emission"]
    np.testing.assert_array_equal(out, [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    img.image = "Gone"
    snap.images["Gone"] = Image("Gone", filepath="/nonexistent/x.png")
    out, diags = emitted(snap)
    np.testing.assert_array_equal(out[0], [1.0, 0.0, 1.0])
    assert any(d.node == "Image" and "magenta" in d.message for d in diags)


def test_srgb_images_are_decoded_after_the_lookup():
    img = Node("Image", "ShaderNodeTexImage", image="Gen", inputs=[S("Vector", "VECTOR")],
               outputs=[S("Color", "RGBA"), S("Alpha", "VALUE")],
               settings={"interpolation": "Closest", "extension": "EXTEND"})
    px = np.full((1, 1, 4), 0.5, np.float32)
    px[..., 3] = 1.0
    snap = through_emission([img], ("Image", "Color"),
                            images={"Gen": Image("Gen", source="GENERATED", colorspace="sRGB",
                                                 size=(1, 1), pixels=px)})
    prog, _ = bn.lower_material(snap, "M", set())
    env = Env(n=1, geom={"uv:": np.zeros((1, 3), np.float32)},
              images={"Gen": textures.load_image(snap, "Gen")})
    out = evaluate(lower_surface(prog), env, ["emission"])["emission"]
    stored = round(0.5 * 255) / 255  # 8-bit storage, as Cycles keeps it
    np.testing.assert_allclose(out[0], ((stored + 0.055) / 1.055) ** 2.4, rtol=1e-5)


# --------------------------------------------------------------------------- normals


def _diffuse_with_normal(normal_src: tuple[str, str], extra, links):
    d = Node("Diffuse", "ShaderNodeBsdfDiffuse",
             inputs=[S("Color", "RGBA", (1.0, 1.0, 1.0, 1.0)), S("Roughness", "VALUE", 0.0),
                     S("Normal", "VECTOR", (0.0, 0.0, 0.0))], outputs=[S("BSDF", "SHADER")])
    lks = [L("Diffuse", "BSDF", "Material Output", "Surface"),
           L(normal_src[0], normal_src[1], "Diffuse", "Normal")] + list(links)
    return scene([output_node(), d] + list(extra), lks)


def _normal_used(snap, geom, n):
    """The shading normal the Diffuse lobe uses, read back from the lowered closure."""
    prog, diags = bn.lower_material(snap, "M", set())
    lobe = next(x for x in prog.nodes if x.op == "bsdf_diffuse")
    nprog = ir.Program("n", (("n", lobe.args[1]),))
    return evaluate(nprog, Env(n=n, geom=geom))["n"], diags


def test_bump_of_a_position_gradient_tilts_the_normal_analytically():
    # height = 0.5 * P.x  -> normal = normalize(N - distance * 0.5 * x_tangential)
    sep = Node("Sep", "ShaderNodeSeparateXYZ", inputs=[S("Vector", "VECTOR")],
               outputs=[S("X", "VALUE"), S("Y", "VALUE"), S("Z", "VALUE")])
    geo = Node("Geo", "ShaderNodeNewGeometry", outputs=[S("Position", "VECTOR")])
    mul = math_node("Mul", "MULTIPLY", 0.0, 0.5)
    bump = Node("Bump", "ShaderNodeBump",
                inputs=[S("Strength", "VALUE", 1.0), S("Distance", "VALUE", 0.2),
                        S("Filter Width", "VALUE", 0.1), S("Height", "VALUE", 1.0),
                        S("Normal", "VECTOR", (0.0, 0.0, 0.0))],
                outputs=[S("Normal", "VECTOR")], settings={"invert": False})
    snap = _diffuse_with_normal(("Bump", "Normal"), [sep, geo, mul, bump],
                                [L("Geo", "Position", "Sep", "Vector"),
                                 L("Sep", "X", "Mul", "Value"),
                                 L("Mul", "Value", "Bump", "Height")])
    nrm = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]], np.float32)
    geom = {"N": nrm, "P": np.array([[0.3, 0.1, 0.0], [2.0, -1.0, 0.5]], np.float32)}
    got, _ = _normal_used(snap, geom, 2)
    grad = np.array([0.5, 0.0, 0.0])
    for i, n0 in enumerate(nrm.astype(np.float64)):
        g_t = grad - n0 * (grad @ n0)
        ref = n0 - 0.2 * g_t
        np.testing.assert_allclose(got[i], ref / np.linalg.norm(ref), atol=2e-4)


def test_material_displacement_is_bump_only():
    """Displacement into the Material Output perturbs N for every closure (Cycles' default
    'Bump Only'): height 0.5 * P.x along N tilts the normal like Bump with distance 1."""
    sep = Node("Sep", "ShaderNodeSeparateXYZ", inputs=[S("Vector", "VECTOR")],
               outputs=[S("X", "VALUE"), S("Y", "VALUE"), S("Z", "VALUE")])
    geo = Node("Geo", "ShaderNodeNewGeometry", outputs=[S("Position", "VECTOR")])
    mul = math_node("Mul", "MULTIPLY", 0.0, 0.5)
    disp = Node("Disp", "ShaderNodeDisplacement",
                inputs=[S("Height", "VALUE", 0.0), S("Midlevel", "VALUE", 0.0),
                        S("Scale", "VALUE", 1.0), S("Normal", "VECTOR", (0.0, 0.0, 0.0))],
                outputs=[S("Displacement", "VECTOR")], settings={"space": "WORLD"})
    d = Node("Diffuse", "ShaderNodeBsdfDiffuse",
             inputs=[S("Color", "RGBA", (1.0, 1.0, 1.0, 1.0)), S("Roughness", "VALUE", 0.0),
                     S("Normal", "VECTOR", (0.0, 0.0, 0.0))], outputs=[S("BSDF", "SHADER")])
    snap = scene([output_node(), d, sep, geo, mul, disp],
                 [L("Diffuse", "BSDF", "Material Output", "Surface"),
                  L("Geo", "Position", "Sep", "Vector"), L("Sep", "X", "Mul", "Value"),
                  L("Mul", "Value", "Disp", "Height"),
                  L("Disp", "Displacement", "Material Output", "Displacement")])
    nrm = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]], np.float32)
    geom = {"N": nrm, "P": np.array([[0.3, 0.1, 0.0], [2.0, -1.0, 0.5]], np.float32)}
    got, diags = _normal_used(snap, geom, 2)
    assert any("Bump Only" in d.message for d in diags)
    for i, n0 in enumerate(nrm.astype(np.float64)):
        # h = 0.5 x dot(N, N): its surface gradient is the tangential part of (0.5, 0, 0)
        g = np.array([0.5, 0.0, 0.0])
        ref = n0 - (g - n0 * (g @ n0))
        np.testing.assert_allclose(got[i], ref / np.linalg.norm(ref), atol=2e-4)


def test_flat_tangent_normal_map_keeps_the_normal():
    nm = Node("NormalMap", "ShaderNodeNormalMap",
              inputs=[S("Strength", "VALUE", 1.0), S("Color", "RGBA", (0.5, 0.5, 1.0, 1.0))],
              outputs=[S("Normal", "VECTOR")], settings={"space": "TANGENT", "uv_map": ""})
    snap = _diffuse_with_normal(("NormalMap", "Normal"), [nm], [])
    nrm = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]], np.float32)
    geom = {"N": nrm, "tangent:": np.array([[1, 0, 0], [0, 1, 0]], np.float32),
            "backfacing": np.zeros(2, np.float32)}
    got, _ = _normal_used(snap, geom, 2)
    np.testing.assert_allclose(got, nrm, atol=1e-6)


# --------------------------------------------------------------------------- principled


def test_principled_white_lambert_limit():
    """Specular IOR Level 0 leaves a pure Lambert base: 0.8 / pi * cos * E."""
    snap = _principled_scene()
    p = snap.materials["M"].node_tree.node("Principled BSDF")
    p.inputs.append(S("Specular IOR Level", "VALUE", 0.0))
    prog, _ = bn.lower_material(snap, "M", set())
    n = np.array([[0.0, 0.0, 1.0]], np.float32)
    env = Env(n=1, geom={"P": np.zeros((1, 3), np.float32), "N": n, "I": n})
    light = LightInstance(sun_light(), {"energy": 2.0, "angle": 0.0,
                                        "direction": (0.0, -0.6, -0.8)})
    out = shade(lower_surface(prog), env, [light])
    np.testing.assert_allclose(out[0], np.array([0.8, 0.2, 0.1]) / math.pi * 0.8 * 2.0,
                               rtol=1e-5)


def test_layering_albedo_quadrature_matches_a_dense_integration():
    rng = np.random.default_rng(3)
    for _ in range(12):
        r, mu, eta = rng.uniform(0.1, 1.0), rng.uniform(0.05, 1.0), rng.uniform(1.2, 2.2)
        node = principled.gen_schlick_s(ir.const(r * r), ir.const(mu), ir.const(eta))
        got = float(evaluate(ir.Program("s", (("s", node),)), Env(n=1))["s"][0])
        assert abs(got - vndf_albedo(r * r, mu, 200, eta)[1]) < 0.015, (r, mu, eta)


def test_ggx_tables_reproduce():
    from lightspeed.compiler.frontends import _ggx_tables as t

    for i in (3, 7, 10):
        for j in (2, 6, 11):
            e = vndf_albedo(t.R_KNOTS[i] ** 2, t.MU_KNOTS[j], 120)[0]
            assert abs(e - t.E[i][j]) < 5e-3
        node = principled.ggx_E(ir.const(t.R_KNOTS[i]), ir.const(t.MU_KNOTS[5]))
        got = float(evaluate(ir.Program("e", (("e", node),)), Env(n=1))["e"][0])
        assert abs(got - t.E[i][5]) < 1e-5


# --------------------------------------------------------------------------- world, lights


def test_world_background():
    bg = Node("Background", "ShaderNodeBackground",
              inputs=[S("Color", "RGBA", (0.2, 0.4, 0.6, 1.0)), S("Strength", "VALUE", 2.0)],
              outputs=[S("Background", "SHADER")])
    wout = Node("World Output", "ShaderNodeOutputWorld", inputs=[S("Surface", "SHADER")],
                settings={"is_active_output": True, "target": "ALL"})
    from lightspeed.compiler.scene import World

    tree = mark_linked(NodeTree("World", [bg, wout],
                                [L("Background", "Background", "World Output", "Surface")]))
    snap = SceneSnapshot(world=World("World", node_tree=tree))
    prog, diags = bn.lower_world(snap)
    ir.validate(prog)
    out = evaluate(lower_surface(prog), Env(n=1, geom={"I": np.array([[0, 0, 1.0]], np.float32)}),
                   ["emission"])["emission"]
    np.testing.assert_allclose(out[0], [0.4, 0.8, 1.2], rtol=1e-6)
    assert diags == []


def _light_with_tree(nodes, links) -> Light:
    lout = Node("Light Output", "ShaderNodeOutputLight", inputs=[S("Surface", "SHADER")],
                settings={"is_active_output": True, "target": "ALL"})
    tree = mark_linked(NodeTree("Lamp", [lout] + list(nodes), list(links)))
    m = np.eye(4)
    m[:3, 3] = (0.0, 0.0, 2.0)
    return Light("Lamp", type="POINT", matrix_world=m, energy=100.0, radius=0.0,
                 node_tree=tree)


def _point_radiance(prog, params, p):
    from lightspeed.compiler.backends.numpy_backend import evaluate_light
    from lightspeed.compiler.lights import light_params

    return evaluate_light(LightInstance(prog, params), p, 0)["radiance"]


def test_light_tree_emission_strength_and_falloff():
    from lightspeed.compiler.lights import light_params, point_light

    e = emission("Emission", (1.0, 0.5, 0.25, 1.0), 2.0)
    lamp = _light_with_tree([e], [L("Emission", "Emission", "Light Output", "Surface")])
    snap = SceneSnapshot(lights=[lamp])
    prog, params, diags = bn.lower_light_tree(snap, lamp)
    ir.validate(prog)
    assert params == {"Emission.Color": (1.0, 0.5, 0.25), "Emission.Strength": 2.0}
    p = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], np.float32)
    base = _point_radiance(point_light(), light_params(lamp), p)
    got = _point_radiance(prog, {**light_params(lamp), **params}, p)
    np.testing.assert_allclose(got, base * np.array([2.0, 1.0, 0.5]), rtol=1e-6)
    # Linear falloff: strength * distance on top of the inverse square law.
    fo = Node("Falloff", "ShaderNodeLightFalloff",
              inputs=[S("Strength", "VALUE", 3.0), S("Smooth", "VALUE", 0.0)],
              outputs=[S("Quadratic", "VALUE"), S("Linear", "VALUE"), S("Constant", "VALUE")])
    lamp = _light_with_tree([emission(), fo],
                            [L("Emission", "Emission", "Light Output", "Surface"),
                             L("Falloff", "Linear", "Emission", "Strength")])
    prog, params, _ = bn.lower_light_tree(SceneSnapshot(lights=[lamp]), lamp)
    got = _point_radiance(prog, {**light_params(lamp), **params}, p)
    dist = np.linalg.norm(p - [0.0, 0.0, 2.0], axis=1)
    np.testing.assert_allclose(got, base * (3.0 * dist)[:, None], rtol=1e-5)


def test_light_without_tree_is_the_shared_program():
    from lightspeed.compiler.lights import point_light

    lamp = Light("Lamp", type="POINT")
    prog, params, diags = bn.lower_light_tree(SceneSnapshot(lights=[lamp]), lamp)
    assert prog is point_light() and params == {} and diags == []
