"""Depsgraph updates -> relighting edits or re-bake reasons, without Blender.

:mod:`lightspeed.addon.engine.updates` is plain logic over plain data plus readers that
only touch the objects they are given, so everything here runs with stand-in objects
(``SimpleNamespace``) in the fast layer; the first test proves the module imports in a
process where bpy cannot be imported at all.
"""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from lightspeed.addon.engine.updates import (
    AddLight,
    Plan,
    RemoveLight,
    SetLight,
    SetMaterialInput,
    Target,
    Update,
    ViewState,
    carry_frozen,
    diff_lights,
    diff_material_values,
    diff_targets,
    editable_paths,
    frozen_lights,
    light_props,
    light_rest,
    material_digest,
    material_state,
    material_values,
    read_updates,
    read_view_state,
    scene_key,
    sort_updates,
    view_reasons,
)
from tests.support.blocking import BLENDER_MODULES, run_blocked
from lightspeed.compiler.scene import (Camera, Instance, Light, Material, Mesh, Node,
                                       NodeTree, SceneSnapshot, Socket)

# --------------------------------------------------------------------------- bpy-free


def test_updates_imports_with_bpy_blocked() -> None:
    """The module (and the add-on packages above it) import without Blender's modules."""
    proc = run_blocked(f"""
        try:
            import bpy
        except ImportError as exc:
            assert 'blocked' in str(exc)
        else:
            raise SystemExit('the blocker let bpy through')
        import lightspeed.addon
        import lightspeed.addon.engine.updates as u
        u.sort_updates([u.Update('LIGHT', 'Key')])
        loaded = [m for m in sys.modules if m.split('.')[0] in {BLENDER_MODULES!r}]
        assert not loaded, loaded
        print('ok')
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[-1] == "ok"


# --------------------------------------------------------------------------- sorting


def test_light_updates_are_light_rereads_not_rebakes() -> None:
    """A light moved, its data edited or its collection changed: re-read the lights."""
    for u in (Update("OBJECT", "Key", "LIGHT", transform=True),
              Update("OBJECT", "Key", "LIGHT", shading=True),
              Update("LIGHT", "Key"),
              Update("COLLECTION", "Lights", transform=True)):
        plan = sort_updates([u], camera="Camera")
        assert plan.lights_changed and not plan.rebake and not plan.materials, u
    # Selecting a light (no flag) is nothing at all.
    assert sort_updates([Update("OBJECT", "Key", "LIGHT")], camera="Camera").empty


def test_material_and_node_group_updates() -> None:
    """A material is re-read by name; a node group may be used anywhere: re-read all."""
    plan = sort_updates([Update("MATERIAL", "Gold", shading=True),
                         Update("NODETREE", "Shader Nodetree", embedded=True)])
    assert plan.materials == {"Gold"} and not plan.all_materials and not plan.rebake
    assert not plan.lights_changed  # an embedded tree comes with its material update
    plan = sort_updates([Update("NODETREE", "Wood Group")])
    assert plan.all_materials and plan.lights_changed and not plan.rebake


@pytest.mark.parametrize("update, reason", [
    (Update("OBJECT", "Camera", "CAMERA", transform=True), "camera 'Camera' moved"),
    (Update("CAMERA", "CameraData"), "camera data 'CameraData' changed"),
    (Update("OBJECT", "Ground", "MESH", transform=True), "object 'Ground' moved"),
    (Update("OBJECT", "Ground", "MESH", geometry=True),
     "object 'Ground' changed its geometry"),
    (Update("OBJECT", "Text", "FONT", geometry=True), "object 'Text' changed its geometry"),
    (Update("OBJECT", "Rig", "EMPTY", transform=True), "empty 'Rig' moved"),
    (Update("MESH", "Plane", geometry=True), "mesh 'Plane' changed"),
    (Update("WORLD", "World", shading=True), "world 'World' changed"),
    (Update("IMAGE", "wood.png"), "image 'wood.png' changed"),
    (Update("CURVE", "Path"), "curve 'Path' changed"),
])
def test_what_forces_a_rebake(update: Update, reason: str) -> None:
    """Camera, geometry, world and image changes are re-bake reasons, named."""
    plan = sort_updates([update], camera="Camera")
    assert plan.rebake == [reason] and not plan.lights_changed and not plan.materials


def test_what_does_not_force_a_rebake() -> None:
    """Another camera moving, a selection, a material slot's shading, the scene itself."""
    for u in (Update("OBJECT", "Other", "CAMERA", transform=True),
              Update("OBJECT", "Ground", "MESH"),
              Update("OBJECT", "Ground", "MESH", shading=True),
              Update("MESH", "Ground", shading=True),
              Update("OBJECT", "Rig", "EMPTY", shading=True),
              Update("SCENE", "Scene", transform=True, geometry=True, shading=True),
              Update("COLLECTION", "Props")):
        assert sort_updates([u], camera="Camera").empty, u
    # Without a known scene camera any camera moving counts.
    assert sort_updates([Update("OBJECT", "Other", "CAMERA", transform=True)]).rebake


def test_a_batch_collects_every_reason() -> None:
    plan = sort_updates([Update("OBJECT", "Camera", "CAMERA", transform=True),
                         Update("OBJECT", "Ground", "MESH", geometry=True),
                         Update("WORLD", "World", shading=True),
                         Update("LIGHT", "Key"),
                         Update("NODETREE", "Group")], camera="Camera")
    assert len(plan.rebake) == 3 and plan.all_materials and plan.lights_changed
    assert not plan.empty and Plan().empty


def test_view_reasons_compare_camera_render_and_objects() -> None:
    base = ViewState("c", "r", "o")
    assert view_reasons(None, base) == []  # the first look is not a change
    assert view_reasons(base, ViewState("c", "r", "o")) == []
    assert view_reasons(base, ViewState("c2", "r", "o")) == ["the camera changed"]
    assert view_reasons(base, ViewState("c", "r2", "o")) == ["the render settings changed"]
    assert view_reasons(base, ViewState("c2", "r2", "o2")) == [
        "the camera changed", "the render settings changed",
        "objects were added, removed or hidden"]


# --------------------------------------------------------------------------- lights


def _moved(lt: Light, x: float) -> Light:
    out = Light(lt.name, type=lt.type, energy=lt.energy, color=lt.color)
    out.matrix_world = lt.matrix_world.copy()
    out.matrix_world[0, 3] = x
    return out


def test_light_moved_is_one_set_light_with_the_matrix_only() -> None:
    key = Light("Key", energy=10.0)
    (e,) = diff_lights({"Key": key}, {"Key": _moved(key, 2.0)})
    assert isinstance(e, SetLight) and e.name == "Key" and set(e.props) == {"matrix_world"}
    m = e.props["matrix_world"]
    assert isinstance(m, np.ndarray) and m.shape == (4, 4) and m[0, 3] == 2.0


def test_light_recoloured_or_dimmed_sends_only_what_changed() -> None:
    key = Light("Key", energy=10.0, color=(1.0, 1.0, 1.0))
    red = Light("Key", energy=10.0, color=(1.0, 0.2, 0.2))
    assert diff_lights({"Key": key}, {"Key": red}) == [
        SetLight("Key", {"color": (1.0, 0.2, 0.2)})]
    both = Light("Key", energy=25.0, color=(1.0, 0.2, 0.2), spot_size=0.5)
    (e,) = diff_lights({"Key": key}, {"Key": both})
    assert e.props == {"color": (1.0, 0.2, 0.2), "energy": 25.0, "spot_size": 0.5}
    assert diff_lights({"Key": key}, {"Key": Light("Key", energy=10.0)}) == []


def test_light_added_and_removed() -> None:
    key, fill = Light("Key"), Light("Fill", type="AREA", size=2.0)
    edits = diff_lights({"Key": key}, {"Fill": fill})
    assert edits[0] == RemoveLight("Key")
    assert isinstance(edits[1], AddLight) and edits[1].light.name == "Fill"
    # The edit holds a copy: later changes to the scene's light do not leak into it.
    assert edits[1].light is not fill
    fill.size = 5.0
    assert edits[1].light.size == 2.0


def test_a_change_set_light_cannot_express_is_remove_then_add() -> None:
    """Type, temperature, linking... are not session-editable: the light is replaced."""
    spot = Light("S", type="SPOT")
    for changed in (Light("S", type="POINT"), Light("S", type="SPOT", use_temperature=True),
                    Light("S", type="SPOT", lightgroup="rim")):
        edits = diff_lights({"S": spot}, {"S": changed})
        assert edits[0] == RemoveLight("S") and isinstance(edits[1], AddLight), changed
        assert len(edits) == 2
    assert light_rest(spot) == light_rest(Light("S", type="SPOT", energy=99.0))
    assert light_rest(spot) != light_rest(Light("S", type="POINT"))
    assert light_props(spot)["energy"] == spot.energy


def test_nan_in_an_editable_property_is_not_a_change() -> None:
    a, b = Light("K", energy=float("nan")), Light("K", energy=float("nan"))
    assert diff_lights({"K": a}, {"K": b}) == []


def test_frozen_lights_are_left_alone_until_unfrozen() -> None:
    """A frozen light gets no edits; unfreezing it sends what changed meanwhile."""
    a = {"K": Light("K", energy=10.0), "F": Light("F")}
    b = {"K": Light("K", energy=20.0), "N": Light("N")}
    assert diff_lights(a, b, frozen={"K", "F", "N"}) == []
    old = Target({"K": a["K"]})
    frozen = carry_frozen(old, Target({"K": b["K"]}, frozen=frozenset({"K"})))
    assert frozen.lights["K"].energy == 10.0 and diff_targets(old, frozen) == []
    thawed = Target({"K": b["K"]})
    assert diff_targets(frozen, thawed) == [SetLight("K", {"energy": 20.0})]


def test_carry_frozen_edge_cases() -> None:
    new = Target({"K": Light("K", energy=3.0)}, {"M.N.I": 1.0}, frozenset({"K"}))
    assert carry_frozen(None, new) is new  # nothing to carry from
    plain = Target({"K": Light("K")})
    assert carry_frozen(Target(), plain) is plain  # nothing frozen
    # A frozen light that did not exist before keeps its new state.
    assert carry_frozen(Target(), new).lights["K"].energy == 3.0
    carried = carry_frozen(Target({"K": Light("K", energy=1.0)}), new)
    assert carried.lights["K"].energy == 1.0 and carried.material_values == {"M.N.I": 1.0}
    assert carried.frozen == new.frozen


# --------------------------------------------------------------------------- materials


def _material(name: str, rough: float, color: float, *, linked: bool = False) -> Material:
    node = Node("BSDF", "ShaderNodeBsdfPrincipled",
                inputs=[Socket("Roughness", "Roughness", "VALUE", rough, linked=linked),
                        Socket("Base Color", "Base Color", "RGBA", (color, 0.0, 0.0, 1.0))])
    return Material(name, NodeTree(name, nodes=[node]))


def test_material_values_reads_unlinked_editable_inputs() -> None:
    mats = [_material("M", 0.5, 0.8), _material("L", 0.3, 0.1, linked=True),
            Material("Empty")]
    got = material_values(mats, ["M.BSDF.Roughness", "M.BSDF.Base Color",
                                 "L.BSDF.Roughness", "Empty.X.Y", "M.BSDF.Missing"])
    assert got == {"M.BSDF.Roughness": 0.5, "M.BSDF.Base Color": (0.8, 0.0, 0.0, 1.0)}
    assert material_values(mats, []) == {}


def test_material_input_edited_is_set_material_input() -> None:
    old = {"M.BSDF.Roughness": 0.5, "M.BSDF.Base Color": (0.8, 0.0, 0.0, 1.0)}
    new = {"M.BSDF.Roughness": 0.2, "M.BSDF.Base Color": np.array([0.8, 0.0, 0.0, 1.0])}
    assert diff_material_values(old, new) == [SetMaterialInput("M.BSDF.Roughness", 0.2)]
    assert diff_material_values({}, {"M.A.B": 1.0}) == [SetMaterialInput("M.A.B", 1.0)]
    assert diff_targets(Target(material_values=old), Target(material_values=old)) == []
    rougher = {**old, "M.BSDF.Roughness": 1.0}
    edits = diff_targets(Target({"K": Light("K")}, old),
                         Target({"K": Light("K", energy=1.0)}, rougher))
    assert edits == [SetLight("K", {"energy": 1.0}),
                     SetMaterialInput("M.BSDF.Roughness", 1.0)]


def test_material_digest_ignores_only_editable_values() -> None:
    ed = ["M.BSDF.Roughness"]
    m1, m2 = _material("M", 0.5, 0.8), _material("M", 0.2, 0.8)
    assert material_digest(m1, ed) == material_digest(m2, ed)
    assert material_digest(m1, []) != material_digest(m2, [])
    assert material_digest(m1, ed) != material_digest(_material("M", 0.5, 0.3), ed)
    assert m2.node_tree.nodes[0].inputs[0].default == 0.2  # the material is not changed


def test_material_state_includes_the_node_groups_it_uses() -> None:
    m = _material("M", 0.5, 0.8)
    m.node_tree.nodes.append(Node("Group", "ShaderNodeGroup", group="Wood"))
    groups = {"Wood": NodeTree("Wood", nodes=[Node("Mix", "ShaderNodeMix")])}
    digest, values = material_state(m, groups, ["M.BSDF.Roughness"])
    assert values == {"M.BSDF.Roughness": 0.5}
    other = {"Wood": NodeTree("Wood", nodes=[Node("Noise", "ShaderNodeTexNoise")])}
    assert material_state(m, other, ["M.BSDF.Roughness"])[0] != digest
    # A group the material does not use is not part of its state.
    more = {**groups, "Unused": NodeTree("Unused")}
    assert material_state(m, more, ["M.BSDF.Roughness"])[0] == digest


# --------------------------------------------------------------------------- cache key


def _snap(rough: float = 0.5, color: float = 0.8, energy: float = 10.0) -> SceneSnapshot:
    return SceneSnapshot(materials={"M": _material("M", rough, color)},
                         lights=[Light("K", energy=energy)])


def test_scene_key_ignores_lights_and_editable_values() -> None:
    ed = ["M.BSDF.Roughness"]
    k = scene_key(_snap(), ed)
    assert scene_key(_snap(rough=0.1, energy=99.0), ed) == k
    more = _snap()
    more.lights.append(Light("Added"))
    more.source, more.diagnostics = "/elsewhere/file.blend", ["a note"]
    assert scene_key(more, ed) == k
    assert scene_key(_snap(color=0.3), ed) != k
    assert scene_key(_snap(rough=0.1), []) != scene_key(_snap(), [])
    assert len(_snap().lights) == 1  # the snapshot given is not changed


def test_scene_key_changes_with_what_a_bake_depends_on() -> None:
    ed: list[str] = []
    base = _snap()
    k = scene_key(base, ed)
    cam = _snap()
    cam.camera = Camera(lens=85.0)
    assert scene_key(cam, ed) != k
    geo = _snap()
    geo.meshes["Tri"] = Mesh("Tri", positions=np.eye(3, dtype=np.float32),
                             triangles=np.array([[0, 1, 2]], dtype=np.int32),
                             corner_normals=np.full((1, 3, 3), 0.577, dtype=np.float32),
                             material_index=np.zeros(1, dtype=np.int32))
    geo.instances.append(Instance("Tri", object_name="Tri", mesh="Tri", object_id=1))
    assert scene_key(geo, ed) != k


# --------------------------------------------------------------------------- readers


def test_read_updates_turns_depsgraph_updates_into_records() -> None:
    lamp = NS(id_type="OBJECT", name="Key", type="LIGHT")
    tree = NS(id_type="NODETREE", name="Shader Nodetree", type="SHADER",
              is_embedded_data=True)
    dg = NS(updates=[
        NS(id=lamp, is_updated_transform=True, is_updated_geometry=False,
           is_updated_shading=False),
        NS(id=tree, is_updated_transform=False, is_updated_geometry=False,
           is_updated_shading=1),
    ])
    assert read_updates(dg) == [Update("OBJECT", "Key", "LIGHT", transform=True),
                                Update("NODETREE", "Shader Nodetree", "", shading=True,
                                       embedded=True)]


def _bpy_material(name: str, items: list[tuple[str, str]]) -> NS:
    sock = NS(identifier="Base Color", name="Base Color")
    rough = NS(identifier="Roughness_id", name="Roughness")
    nodes = {"BSDF": NS(name="BSDF", inputs=[sock, rough])}
    tree = NS(nodes=NS(get=nodes.get))
    props = NS(editable=[NS(node=n, socket=s) for n, s in items])
    return NS(name=name, node_tree=tree, lightspeed=props)


def test_editable_paths_from_material_properties() -> None:
    mats = [_bpy_material("M", [("BSDF", "Roughness_id"), ("BSDF", "Base Color"),
                                ("Gone", "Roughness_id"), ("BSDF", "Nope")]),
            _bpy_material("A", [("BSDF", "Base Color")]),
            NS(name="Plain")]  # a material without the add-on's properties
    assert editable_paths(mats) == ["A.BSDF.Base Color", "M.BSDF.Base Color",
                                    "M.BSDF.Roughness"]


def test_frozen_lights_reads_the_freeze_flag() -> None:
    objects = [NS(name="Key", type="LIGHT", data=NS(lightspeed=NS(freeze=True))),
               NS(name="Fill", type="LIGHT", data=NS(lightspeed=NS(freeze=False))),
               NS(name="Bare", type="LIGHT", data=NS()),
               NS(name="Ground", type="MESH", data=NS(lightspeed=NS(freeze=True)))]
    assert frozen_lights(NS(scene=NS(objects=objects))) == frozenset({"Key"})


def _view_depsgraph(lens: float = 50.0, res_x: int = 64,
                    objects: tuple[str, ...] = ("Ground", "Cube")) -> NS:
    dof = NS(use_dof=False, focus_distance=10.0, aperture_fstop=2.8, focus_object=None)
    data = NS(type="PERSP", lens=lens, sensor_width=36.0, sensor_height=24.0,
              sensor_fit="AUTO", ortho_scale=6.0, shift_x=0.0, shift_y=0.0,
              clip_start=0.1, clip_end=100.0, dof=dof)
    cam_eval = NS(name="Camera", matrix_world=[[1.0, 0, 0, 0], [0, 1.0, 0, 0],
                                               [0, 0, 1.0, 5.0], [0, 0, 0, 1.0]], data=data)
    camera = NS(evaluated_get=lambda dg: cam_eval)
    render = NS(resolution_x=res_x, resolution_y=36, resolution_percentage=100,
                pixel_aspect_x=1.0, pixel_aspect_y=1.0, film_transparent=False,
                use_motion_blur=False, motion_blur_shutter=0.5)
    scene = NS(render=render, camera=camera, frame_current=1, world=NS(name="World"),
               cycles=NS(pixel_filter_type="BLACKMAN_HARRIS", filter_width=1.5))
    instances = [NS(object=NS(name=n, type="MESH"), persistent_id=(0,)) for n in objects]
    instances.append(NS(object=NS(name="Key", type="LIGHT"), persistent_id=(0,)))
    return NS(scene_eval=scene, object_instances=instances)


def test_read_view_state_digests_what_a_bake_depends_on() -> None:
    opts = {"spp": 4}
    base = read_view_state(_view_depsgraph(), opts)
    assert read_view_state(_view_depsgraph(), opts) == base
    lens = read_view_state(_view_depsgraph(lens=85.0), opts)
    assert view_reasons(base, lens) == ["the camera changed"]
    res = read_view_state(_view_depsgraph(res_x=128), opts)
    assert view_reasons(base, res) == ["the render settings changed"]
    assert view_reasons(base, read_view_state(_view_depsgraph(), {"spp": 8})) == [
        "the render settings changed"]
    hidden = read_view_state(_view_depsgraph(objects=("Ground",)), opts)
    assert view_reasons(base, hidden) == ["objects were added, removed or hidden"]
    # Instance order is not a change; lights are not part of the object set.
    swapped = read_view_state(_view_depsgraph(objects=("Cube", "Ground")), opts)
    assert swapped == base
    no_cam = _view_depsgraph()
    no_cam.scene_eval.camera = None
    assert read_view_state(no_cam, opts).camera != base.camera
