"""The one blackbody (compiler/blackbody.py) and its users: the Blackbody node (constant and
varying temperatures, through the node library op), light colour temperature and the USD
importer's colorTemperature.  Cycles itself is compared in
tests/fidelity/test_blackbody_cycles.py; the GLSL twin in tests/compiler/test_nodelib_glsl.py.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdLux

from lightspeed.compiler import ir
from lightspeed.compiler.backends.numpy_backend import Env, evaluate
from lightspeed.compiler.blackbody import (BLACKBODY_MAX_K, BLACKBODY_MIN_K, blackbody_rgb,
                                           blackbody_rgb_np, blackbody_rgb_unclamped)
from lightspeed.compiler.closures import lower_surface
from lightspeed.compiler.frontends import blender_nodes as bn
from lightspeed.compiler.lights import emitted_color
from lightspeed.compiler.nodelib import LIBRARY, load_all
from lightspeed.compiler.scene import Light, Link, Material, Node, NodeTree, SceneSnapshot, Socket
from lightspeed.compiler.usd import read_usd

load_all()

KNOTS = (800.0, 965.0, 1167.0, 1449.0, 1902.0, 3315.0, 6365.0, 12000.0)


def _temperatures() -> np.ndarray:
    k = np.float32(KNOTS)
    return np.concatenate([np.geomspace(100.0, 50000.0, 400).astype(np.float32), k,
                           np.nextafter(k, np.float32(0)), np.nextafter(k, np.float32(1e9)),
                           np.float32([0.0, -1.0, np.inf, -np.inf, np.nan])])


def test_scalar_numpy_and_library_op_agree() -> None:
    """float64 scalar, float32 numpy and the IR op: the same function to float32 rounding."""
    t = _temperatures()
    scalar = np.array([blackbody_rgb(float(x)) for x in t])
    vec = blackbody_rgb_np(t)
    (op,) = LIBRARY["blackbody"].numpy(t)
    assert vec.shape == op.shape == (len(t), 3) and vec.dtype == np.float32
    np.testing.assert_allclose(vec, scalar, rtol=2e-6, atol=1e-6)
    np.testing.assert_array_equal(op, vec)
    assert blackbody_rgb_np(t.reshape(-1, 1)).shape == (len(t), 1, 3)


def test_ranges_and_clamp() -> None:
    cold = blackbody_rgb_unclamped(BLACKBODY_MIN_K - 1.0)
    assert cold[0] > 5.0 and cold[1] < 0.0 and cold[2] < 0.0  # outside Rec. 709: clamped
    assert blackbody_rgb(700.0) == blackbody_rgb(0.0) == blackbody_rgb(-50.0) \
        == blackbody_rgb(math.nan) == (cold[0], 0.0, 0.0)
    assert blackbody_rgb(BLACKBODY_MAX_K) == blackbody_rgb(1e7) == blackbody_rgb(math.inf)
    assert blackbody_rgb(BLACKBODY_MAX_K - 1.0) != blackbody_rgb(BLACKBODY_MAX_K)
    for t in _temperatures():
        assert min(blackbody_rgb(float(t))) >= 0.0
    # Continuous across the segments to the fit's accuracy.
    for k in KNOTS[1:-1]:
        below, at = np.array(blackbody_rgb(k - 1e-3)), np.array(blackbody_rgb(k))
        np.testing.assert_allclose(below, at, atol=5e-3)


def test_values_blender_reports() -> None:
    """Blender 5.0.1's Light.temperature_color at 3000 K (bpy); no normalisation to white."""
    assert blackbody_rgb(3000.0) == pytest.approx((1.770841, 0.844285, 0.272223), abs=1e-5)
    white = blackbody_rgb(6500.0)
    assert white == pytest.approx((1.042552, 0.984053, 1.035272), abs=1e-5)
    r, g, b = blackbody_rgb(1500.0)
    assert r > g > b == 0.0


# --------------------------------------------------------------------------- the node


def _s(ident: str, stype: str, default=None, linked: bool = False) -> Socket:
    return Socket(ident, ident, stype, default, True, linked)


def _material(extra: list[Node], links: list[Link]) -> SceneSnapshot:
    nodes = [Node("Material Output", "ShaderNodeOutputMaterial",
                  inputs=[_s("Surface", "SHADER", linked=True), _s("Volume", "SHADER"),
                          _s("Displacement", "VECTOR", (0.0, 0.0, 0.0))],
                  settings={"is_active_output": True, "target": "ALL"}),
             Node("Emission", "ShaderNodeEmission",
                  inputs=[_s("Color", "RGBA", (1.0, 1.0, 1.0, 1.0), linked=True),
                          _s("Strength", "VALUE", 1.0)],
                  outputs=[_s("Emission", "SHADER", linked=True)])] + extra
    links = [Link("Emission", "Emission", "Material Output", "Surface"),
             Link("Blackbody", "Color", "Emission", "Color")] + links
    return SceneSnapshot(materials={"M": Material("M", node_tree=NodeTree("M", nodes, links))})


def _blackbody_node(temperature: float, linked: bool = False) -> Node:
    return Node("Blackbody", "ShaderNodeBlackbody",
                inputs=[_s("Temperature", "VALUE", temperature, linked)],
                outputs=[_s("Color", "RGBA", linked=True)])


def _emission(snap: SceneSnapshot, n: int, geom: dict) -> tuple[np.ndarray, ir.Program, list]:
    prog, diags = bn.lower_material(snap, "M", set())
    ir.validate(prog)
    out = evaluate(lower_surface(prog), Env(n=n, geom=geom), ["emission"])["emission"]
    return np.broadcast_to(out, (n, 3)), prog, diags


@pytest.mark.parametrize("kelvin", [700.0, 1000.0, 2500.0, 6500.0, 15000.0])
def test_node_with_a_constant_temperature(kelvin: float) -> None:
    out, _, diags = _emission(_material([_blackbody_node(kelvin)], []), 1, {})
    assert diags == []
    np.testing.assert_allclose(out[0], blackbody_rgb(kelvin), rtol=2e-6, atol=1e-6)


def test_node_with_a_varying_temperature_runs_the_library_op() -> None:
    """Once unsupported: a linked temperature now becomes the ``blackbody`` IR op."""
    geo = Node("Geo", "ShaderNodeNewGeometry", outputs=[_s("Position", "VECTOR", linked=True)])
    sep = Node("Sep", "ShaderNodeSeparateXYZ", inputs=[_s("Vector", "VECTOR", linked=True)],
               outputs=[_s("X", "VALUE", linked=True), _s("Y", "VALUE"), _s("Z", "VALUE")])
    snap = _material([geo, sep, _blackbody_node(1500.0, linked=True)],
                     [Link("Geo", "Position", "Sep", "Vector"),
                      Link("Sep", "X", "Blackbody", "Temperature")])
    temps = np.float32([700.0, 1000.0, 1902.0, 4000.0, 6500.0, 10000.0, 15000.0])
    pos = np.zeros((len(temps), 3), np.float32)
    pos[:, 0] = temps
    out, prog, diags = _emission(snap, len(temps), {"P": pos})
    assert diags == []
    assert any(nd.op == "lib" and nd.attr("func") == "blackbody" for nd in prog.nodes)
    np.testing.assert_allclose(out, [blackbody_rgb(float(t)) for t in temps],
                               rtol=2e-6, atol=1e-6)


# --------------------------------------------------------------------------- lights, USD


def test_light_colour_temperature() -> None:
    warm = Light("Warm", type="POINT", color=(1.0, 0.5, 0.25), use_temperature=True,
                 temperature=2000.0, temperature_color=blackbody_rgb(2000.0))
    assert emitted_color(warm) == pytest.approx(
        np.multiply((1.0, 0.5, 0.25), blackbody_rgb(2000.0)))
    # Without a temperature_color (not from Blender): the same function of the temperature.
    bare = SimpleNamespace(color=(1.0, 1.0, 1.0), use_temperature=True, temperature=2000.0)
    assert emitted_color(bare) == pytest.approx(blackbody_rgb(2000.0))
    off = SimpleNamespace(color=(0.2, 0.3, 0.4), use_temperature=False, temperature=2000.0)
    assert emitted_color(off) == pytest.approx((0.2, 0.3, 0.4))


def test_usd_color_temperature_reads_as_the_blackbody(tmp_path) -> None:
    path = str(tmp_path / "lamp.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    lamp = UsdLux.SphereLight.Define(stage, "/Lamp")
    lamp.CreateEnableColorTemperatureAttr(True)
    lamp.CreateColorTemperatureAttr(1850.0)
    stage.GetRootLayer().Save()
    light = read_usd(path).light("Lamp")
    assert light.use_temperature and light.temperature == 1850.0
    assert light.temperature_color == blackbody_rgb(1850.0)
