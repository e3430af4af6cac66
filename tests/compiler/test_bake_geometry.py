"""Geometry inputs at shading samples: interpolation, transforms and IR names/types."""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler import ir
from lightspeed.compiler.bake.geometry import GeometryError, geometry_inputs
from lightspeed.compiler.scene import (Attribute, Camera, Instance, Mesh, RenderSettings,
                                       SceneSnapshot)


def _scene() -> SceneSnapshot:
    pos = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    uv = ((pos[tris][:, :, :2] + 1) / 2).astype(np.float32)
    col = np.zeros((2, 3, 4), np.float32)
    col[..., 0] = 1.0
    mesh = Mesh("q", pos, tris, np.tile(np.float32([0, 0, 1]), (2, 3, 1)),
                np.zeros(2, np.int32), uv_maps={"UVMap": uv}, render_uv="UVMap",
                color_attributes={"Col": Attribute("Col", "FLOAT_COLOR", "CORNER", col)},
                render_color="Col")
    m = np.eye(4)
    m[:3, :3] *= 2.0
    m[:3, 3] = [5, 0, 0]
    cam = Camera(matrix_world=np.array([[1, 0, 0, 5], [0, 1, 0, 0], [0, 0, 1, 10],
                                        [0, 0, 0, 1.0]]))
    return SceneSnapshot(render=RenderSettings(resolution_x=20, resolution_y=20), camera=cam,
                         meshes={"q": mesh},
                         instances=[Instance("A", "A", "q", 1, matrix_world=m, pass_index=7,
                                             random=0.25)])


def test_values_and_ir_types() -> None:
    s = _scene()
    bary = np.array([[0.25, 0.25], [0.0, 0.0]])
    names = ["P", "N", "Ng", "I", "uv:", "uv:UVMap", "generated", "object", "camera",
             "window", "color_attr:", "object_info:object_index", "object_info:random",
             "object_info:location", "backfacing", "parametric"]
    g = geometry_inputs(s, ("A",), np.array([0, 0]), np.array([0, 1]), bary, names)
    for name in names:
        k = ir.type_size(ir.geom_type(name))
        assert g[name].shape == ((2, k) if k > 1 else (2,)), name
    # Corner 0 of triangle 0 is (-1,-1,0) -> world (3,-2,0).
    np.testing.assert_allclose(g["P"][1], [3, -2, 0])
    np.testing.assert_allclose(g["P"][0], [5, -1, 0])  # weights (0.5, 0.25, 0.25)
    np.testing.assert_allclose(g["uv:"][0], [0.5, 0.25, 0.0], atol=1e-7)
    np.testing.assert_allclose(g["N"], [[0, 0, 1]] * 2, atol=1e-7)
    np.testing.assert_allclose(g["camera"][1], [-2, -2, 10], atol=1e-6)  # +Z forward
    np.testing.assert_allclose(g["color_attr:"], [[1, 0, 0, 0]] * 2)
    assert g["object_info:object_index"].tolist() == [7, 7]
    assert g["backfacing"].tolist() == [0, 0]
    assert 0 < g["window"][0, 0] < 1 and 0 < g["window"][0, 1] < 1


def test_missing_tangents_name_the_object() -> None:
    with pytest.raises(GeometryError, match="object 'A': no tangents for UV map 'UVMap'"):
        geometry_inputs(_scene(), ("A",), np.array([0]), np.array([0]),
                        np.array([[0.1, 0.1]]), ["tangent:"])
