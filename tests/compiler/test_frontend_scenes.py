"""Every material of every blender_scenes scene lowers, validates and compiles; and the
frontend's emulations of Blender (internal links of muted nodes, Color Ramp tables,
curve mappings) agree with Blender's own answers.

No shader code is written here: materials come from the scene scripts through the real
exporter, and each one goes through ``lower_material`` -> ``ir.validate`` ->
``compile_material`` (with no editable input and with every Principled input of the
material editable), and its lowered program is evaluated with numpy at a few shading
samples (outputs must be finite).
"""

from __future__ import annotations


import bpy
import numpy as np
import pytest


import blender_scenes  # noqa: E402

from lightspeed.addon.engine.export import export_scene  # noqa: E402
from lightspeed.compiler import ir  # noqa: E402
from lightspeed.compiler.backends.numpy_backend import Env, shade  # noqa: E402
from lightspeed.compiler.closures import lower_surface  # noqa: E402
from lightspeed.compiler.frontends import blender_nodes as bn  # noqa: E402
from lightspeed.compiler.frontends import converters  # noqa: E402
from lightspeed.compiler.frontends.textures import load_image  # noqa: E402
from lightspeed.compiler.lights import light_instance, light_params  # noqa: E402
from lightspeed.compiler.program import compile_material  # noqa: E402
from lightspeed.compiler.scene import Node, Socket  # noqa: E402

pytestmark = pytest.mark.blender

#: Principled inputs that may have no effect on the preview (see principled.py): the
#: subsurface ones where the Subsurface Weight is 0 (elsewhere the translucency pass
#: reads Radius and Scale), the others never.
UNMODELLED = {"Subsurface Radius", "Subsurface Scale", "Subsurface Anisotropy",
              "Subsurface IOR", "Thin Film Thickness", "Thin Film IOR", "Weight"}


def _geom_inputs(program: ir.Program, n: int, rng: np.random.Generator) -> dict:
    """Plausible values for every geometry input the program reads."""
    out = {}
    normal = rng.normal(size=(n, 3))
    normal[:, 2] = np.abs(normal[:, 2]) + 0.2
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    for node in program.nodes:
        if node.op != "geom":
            continue
        name = node.attr("name")
        t = ir.geom_type(name)
        if name in ("N", "Ng", "I"):
            out[name] = normal if name != "I" else np.tile([0.0, 0.0, 1.0], (n, 1))
        elif name.startswith("tangent"):
            t_ = np.cross(normal, [0.0, 1.0, 0.0])
            out[name] = t_ / np.linalg.norm(t_, axis=1, keepdims=True)
        elif t == ir.FLOAT:
            out[name] = rng.uniform(0, 1, n)
        else:
            out[name] = rng.uniform(-1, 1, (n, ir.TYPE_SIZE[t]))
        out[name] = np.asarray(out[name], np.float32)
    return out


@pytest.mark.parametrize("scene_name", blender_scenes.SCENES)
def test_every_material_lowers_validates_and_compiles(scene_name, tmp_path):
    blender_scenes.build(scene_name, str(tmp_path / "assets"))
    snap = export_scene(bpy.context.evaluated_depsgraph_get())
    assert snap.materials, scene_name
    rng = np.random.default_rng(0)
    lights = [light_instance(lt) for lt in snap.lights][:4]
    tried_editable = False
    for name in sorted(snap.materials):
        prog, diags = bn.lower_material(snap, name, set())
        ir.validate(prog)
        warnings = [str(d) for d in diags if d.severity != "info"]
        assert not warnings, f"{scene_name}/{name}: {warnings}"
        compiled = compile_material(prog)
        assert compiled.static.kind == ir.STATIC
        # Every Principled input editable (one material per scene, to keep this fast):
        # the split must still succeed.
        tree = snap.materials[name].node_tree
        editable = {f"{name}.{n.name}.{s.name}" for n in (tree.nodes if tree else [])
                    if n.type == "ShaderNodeBsdfPrincipled"
                    for s in n.inputs if s.enabled and not s.linked and s.type != "SHADER"
                    and s.name not in ("Normal", "Coat Normal", "Tangent")}
        if editable and not tried_editable:
            tried_editable = True
            prog_e, diags_e = bn.lower_material(snap, name, editable)
            ir.validate(prog_e)
            params = set(prog_e.params())
            assert params <= editable and params, f"{scene_name}/{name}"
            # Inputs that cannot change the preview are reported, not silently dropped.
            unused = {p for p in editable - params}
            said = {m for d in diags_e for m in unused if m in d.message}
            assert said == unused, f"{scene_name}/{name}: {unused - said}"
            assert all(p.split(".")[-1] in UNMODELLED for p in unused), unused
            compile_material(prog_e, dynamic=params)
        # Numbers: the lowered program at a few samples, against the scene's lights.
        low = lower_surface(prog)
        images = {n.attr("image"): load_image(snap, n.attr("image"))
                  for n in low.nodes if n.op == "tex2d"}
        env = Env(n=8, geom=_geom_inputs(low, 8, rng), images=images)
        up = np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (8, 1))
        ng = np.asarray(env.geom.get("Ng", env.geom.get("N", up)), np.float32)
        rgb = shade(low, env, lights, normals=ng)  # the light normal: area lights read it
        assert np.isfinite(rgb).all(), f"{scene_name}/{name}"
        assert (rgb >= -1e-6).all(), f"{scene_name}/{name}"
    world, diags = bn.lower_world(snap)
    ir.validate(world)
    assert not [d for d in diags if d.severity != "info"]
    for lt in snap.lights:
        prog, params, diags = bn.lower_light_tree(snap, lt)
        ir.validate(prog)
        assert set(params) <= set(prog.params())
        assert set(light_params(lt)) <= set(prog.params()) | {"location", "direction"}


# --------------------------------------------------------------------------- Blender rules


def _shader_node_types() -> list[str]:
    skip = {"ShaderNode", "ShaderNodeTree", "ShaderNodeCustomGroup", "ShaderNodeGroup"}
    return sorted(n for n in dir(bpy.types) if n.startswith("ShaderNode") and n not in skip)


def test_internal_links_match_blender():
    """Muted nodes: our internal-link choice equals Blender's, for every shader node type,
    with no input linked and with each available input linked in turn."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    tree = bpy.data.materials.new("Mute").node_tree
    checked, mismatches = 0, []
    for idname in _shader_node_types():
        try:
            node = tree.nodes.new(idname)
        except RuntimeError:
            continue  # not instantiable in a material tree
        node.mute = True
        avail = [s for s in node.inputs if s.enabled]
        for linked in [None] + avail:
            link = None
            if linked is not None:
                src = tree.nodes.new("ShaderNodeEmission" if linked.type == "SHADER"
                                     else "ShaderNodeValue")
                link = tree.links.new(src.outputs[0], linked)
            ours_node = Node(node.name, idname, mute=True,
                             inputs=[Socket(s.identifier, s.name, s.type, None, s.enabled,
                                            s.is_linked) for s in node.inputs],
                             outputs=[Socket(s.identifier, s.name, s.type, None, s.enabled)
                                      for s in node.outputs])
            theirs = {ln.to_socket.identifier: ln.from_socket.identifier
                      for ln in node.internal_links}
            for out in ours_node.outputs:
                picked = bn.internal_link(ours_node, out)
                mine = picked.identifier if picked is not None else None
                checked += 1
                if mine != theirs.get(out.identifier):
                    mismatches.append(f"{idname}.{out.identifier} (linked: "
                                      f"{linked.identifier if linked else None}): ours {mine}, "
                                      f"Blender {theirs.get(out.identifier)}")
            if link is not None:
                tree.nodes.remove(link.from_node)
        tree.nodes.remove(node)
    assert checked > 500
    assert not mismatches, "\n".join(mismatches)


@pytest.mark.parametrize("mode", ["RGB", "HSV", "HSL"])
@pytest.mark.parametrize("interp", ["LINEAR", "EASE", "CONSTANT", "CARDINAL", "B_SPLINE"])
def test_color_ramp_table_matches_blender(interp, mode):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    mat = bpy.data.materials.new("Ramp")
    node = mat.node_tree.nodes.new("ShaderNodeValToRGB")
    ramp = node.color_ramp
    ramp.color_mode = mode
    ramp.interpolation = interp  # (Blender interpolates HSV/HSL ramps linearly anyway)
    ramp.hue_interpolation = "FAR" if interp == "EASE" else "NEAR"
    ramp.elements[0].position = 0.15
    ramp.elements[0].color = (0.9, 0.1, 0.0, 1.0)
    ramp.elements[1].position = 0.8
    ramp.elements[1].color = (0.1, 0.3, 1.0, 0.2)
    mid = ramp.elements.new(0.45)
    mid.color = (0.2, 0.9, 0.3, 0.7)
    data = {"interpolation": ramp.interpolation, "color_mode": ramp.color_mode,
            "hue_interpolation": ramp.hue_interpolation,
            "elements": [[e.position, *e.color] for e in ramp.elements]}
    xs = np.linspace(0.0, 1.0, 201)
    ours = np.array([converters.colorband_evaluate(data, float(x)) for x in xs])
    theirs = np.array([tuple(ramp.evaluate(float(x))) for x in xs])
    np.testing.assert_allclose(ours, theirs, atol=2e-5)


@pytest.mark.parametrize("handles", ["AUTO", "AUTO_CLAMPED", "VECTOR"])
@pytest.mark.parametrize("extend", ["EXTRAPOLATED", "HORIZONTAL"])
def test_curve_maps_match_blender(handles, extend):
    """RGB Curves: our port of Blender's curve-map evaluation against CurveMapping.evaluate."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    mat = bpy.data.materials.new("Curves")
    node = mat.node_tree.nodes.new("ShaderNodeRGBCurve")
    cm = node.mapping
    cm.extend = extend
    combined = cm.curves[3]
    for x, y in ((0.3, 0.6), (0.7, 0.75)):
        combined.points.new(x, y)
    red = cm.curves[0]
    red.points[0].location = (0.0, 0.1)
    red.points.new(0.5, 0.2)
    for c in (combined, red):
        for p in c.points:
            p.handle_type = handles
    cm.update()
    data = {"extend": cm.extend, "clip_min_x": cm.clip_min_x, "clip_max_x": cm.clip_max_x,
            "curves": [{"points": [[p.location[0], p.location[1], p.handle_type]
                                   for p in c.points]} for c in cm.curves]}
    maps = [converters.CurveMap(c["points"], cm.clip_min_x, cm.clip_max_x,
                                extend == "EXTRAPOLATED") for c in data["curves"]]
    xs = np.linspace(-0.3, 1.3, 161)
    for ci in (0, 3):
        ours = np.array([maps[ci](float(x)) for x in xs])
        theirs = np.array([cm.evaluate(cm.curves[ci], float(x)) for x in xs])
        np.testing.assert_allclose(ours, theirs, atol=2e-5, err_msg=f"curve {ci}")
    table, lo, hi = converters.curve_tables(data, 3, True)
    t = lo + np.arange(len(table)) / (len(table) - 1) * (hi - lo)
    theirs = np.array([cm.evaluate(red, cm.evaluate(combined, float(x))) for x in t])
    np.testing.assert_allclose(table[:, 0], theirs, atol=2e-5)
