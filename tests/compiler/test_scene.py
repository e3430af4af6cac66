"""SceneSnapshot: validation messages, save/load, hashing, comparison."""

from __future__ import annotations

import math
import zipfile

import numpy as np
import pytest

from lightspeed.compiler.scene import (Camera, Image, Instance, Light, LinkSet, Material,
                                       Mesh, Node, NodeTree, SceneSnapshot, SnapshotError,
                                       Socket, differences)


def _quad() -> Mesh:
    pos = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    normals = np.tile(np.array([0, 0, 1], np.float32), (2, 3, 1))
    return Mesh("Quad", pos, tris, normals, np.zeros(2, np.int32),
                uv_maps={"UVMap": pos[tris][:, :, :2].copy()})


def _scene() -> SceneSnapshot:
    tree = NodeTree("Mat", nodes=[
        Node("Principled BSDF", "ShaderNodeBsdfPrincipled",
             inputs=[Socket("Base Color", "Base Color", "RGBA", (0.8, 0.1, 0.1, 1.0))]),
        Node("Material Output", "ShaderNodeOutputMaterial",
             inputs=[Socket("Surface", "Surface", "SHADER")]),
        Node("Tex", "ShaderNodeTexImage", image="img", settings={"interpolation": "Linear"}),
    ])
    return SceneSnapshot(
        name="t", meshes={"Quad": _quad()},
        instances=[Instance("A", "A", "Quad", 1, materials=["Mat"]),
                   Instance("B", "B", "Quad", 2, materials=["Mat"])],
        materials={"Mat": Material("Mat", tree)},
        images={"img": Image("img", packed_data=b"\x89PNG..", colorspace="Non-Color")},
        lights=[Light("Key", type="SPOT", spot_size=math.radians(30),
                      receivers=LinkSet("Recv", include=["A"]))],
        camera=Camera(dof=__import__("lightspeed.compiler.scene",
                                     fromlist=["DepthOfField"]).DepthOfField(use=True)))


def test_save_load_is_lossless_and_hash_is_stable(tmp_path) -> None:
    s = _scene()
    s.validate()
    s.save(tmp_path / "s.lssnap")
    t = SceneSnapshot.load(tmp_path / "s.lssnap")
    assert differences(s, t) == []
    assert s.content_hash() == t.content_hash()
    assert t.images["img"].packed_data == b"\x89PNG.."
    assert t.meshes["Quad"].positions.dtype == np.float32
    assert isinstance(t.lights[0].receivers, LinkSet)
    t.lights[0].energy += 1.0
    assert s.content_hash() != t.content_hash()
    assert differences(s, t) == ["scene.lights[0].energy: 10.0 vs 11.0"]


def test_link_set_semantics() -> None:
    assert LinkSet("c").contains("x")
    assert not LinkSet("c", include=["a"]).contains("x")
    assert LinkSet("c", include=["a"]).contains("a")
    assert not LinkSet("c", exclude=["a"]).contains("a")


@pytest.mark.parametrize("breakage, message", [
    (lambda s: s.instances.append(Instance("C", "C", "Nope", 3)), "missing mesh 'Nope'"),
    (lambda s: s.instances.append(Instance("C", "C", "Quad", 1)), "object id 1 reused"),
    (lambda s: s.meshes["Quad"].positions.__setitem__((0, 0), np.nan), "mesh 'Quad'.*NaN"),
    (lambda s: s.meshes["Quad"].triangles.__setitem__((0, 0), 9), "index out of range"),
    (lambda s: setattr(s.lights[0], "energy", math.inf), "light 'Key': energy"),
    (lambda s: setattr(s.lights[0], "type", "LASER"), "unknown type 'LASER'"),
    (lambda s: s.materials["Mat"].node_tree.nodes[2].__setattr__("image", "gone"),
     "node 'Tex' uses missing image 'gone'"),
])
def test_validation_names_what_is_wrong(breakage, message) -> None:
    s = _scene()
    breakage(s)
    with pytest.raises(SnapshotError, match=message):
        s.validate()


def test_corrupt_snapshot_file_is_a_clear_error(tmp_path) -> None:
    p = tmp_path / "bad.lssnap"
    p.write_bytes(b"not a zip")
    with pytest.raises(SnapshotError, match="corrupt snapshot"):
        SceneSnapshot.load(p)
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("snapshot.json", '{"format": "lightspeed-snapshot", "version": 999}')
    with pytest.raises(SnapshotError, match="format 999"):
        SceneSnapshot.load(p)


def test_camera_view_plane_follows_sensor_fit() -> None:
    c = Camera(lens=50.0, sensor_width=36.0, sensor_height=24.0)
    w, h = c.view_plane_size(16 / 9)
    assert w == pytest.approx(36 / 50) and h == pytest.approx(36 / 50 * 9 / 16)
    w, h = c.view_plane_size(0.5)  # AUTO fits the larger side: vertical here
    assert h == pytest.approx(36 / 50) and w == pytest.approx(18 / 50)
    c.sensor_fit = "VERTICAL"
    assert c.view_plane_size(2.0)[1] == pytest.approx(24 / 50)
    assert c.shutter_interval(True) == (-0.25, 0.25)
    assert c.shutter_interval(False) == (0.0, 0.0)


def test_summary_counts() -> None:
    s = _scene().summary()
    assert s["triangles"] == 4 and s["instances"] == 2 and s["light_types"] == {"SPOT": 1}
    assert s["light_linking"] == 1 and s["camera"]["dof"] is True
