"""Light programs: Blender/Cycles falloff conventions for point, spot, area and sun."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lightspeed.compiler import ir, lights
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.scene import Light

P = np.array([[0.0, 0.0, 0.0], [1.0, -0.5, 0.2]], np.float32)


def sample(program: ir.Program, params: dict, j: int = 0) -> dict[str, np.ndarray]:
    return nb.evaluate_light(nb.LightInstance(program, params), P, j)


def average(program: ir.Program, params: dict, n: int) -> np.ndarray:
    """Mean over samples of radiance * cos(L, +Z): irradiance on an up-facing patch."""
    acc = np.zeros((len(P), 3))
    for j in range(n):
        s = sample(program, params, j)
        acc += s["radiance"] * np.maximum(s["L"][:, 2], 0)[:, None]
    return acc / n


def test_first_sample_is_the_light_centre() -> None:
    np.testing.assert_array_equal(nb.light_sample_uv(0), [[0.5, 0.5]])
    assert np.all((nb.light_sample_uv(7) >= 0) & (nb.light_sample_uv(7) < 1))


def test_light_samples_are_rotated_per_shading_sample() -> None:
    idx = np.arange(4096)
    for j in (0, 1, 5):
        u = nb.light_sample_uv(j, idx)
        assert u.shape == (4096, 2) and u.dtype == np.float32
        assert np.all((u >= 0) & (u < 1))
        # Neighbouring samples see different numbers, spread over the square ...
        assert len(np.unique(u[:, 0])) > 4000
        hist = np.histogram2d(u[:, 0], u[:, 1], bins=4, range=[[0, 1], [0, 1]])[0]
        assert hist.min() > 4096 / 16 * 0.7
        # ... and each sample's numbers are the R2 pattern shifted by its own offset.
        d = (nb.light_sample_uv(j + 1, idx) - u) % 1.0
        np.testing.assert_allclose(np.minimum(d, 1 - d).std(axis=0), 0, atol=5e-5)  # float32
    # A sample's numbers depend on its index only, not on where it sits in an array.
    np.testing.assert_array_equal(nb.light_sample_uv(3, idx[100:200]),
                                  nb.light_sample_uv(3, idx)[100:200])


def test_point_light_inverse_square() -> None:
    loc = np.array([0.5, 1.0, 3.0])
    s = sample(lights.point_light(), {"location": tuple(loc), "energy": 100.0,
                                      "color": (1.0, 0.5, 0.25), "exposure": 1.0})
    d = loc - P
    d2 = (d * d).sum(-1)
    np.testing.assert_allclose(s["L"], d / np.sqrt(d2)[:, None], rtol=1e-6)
    expected = 200.0 / (4 * math.pi * d2)[:, None] * [1.0, 0.5, 0.25]
    np.testing.assert_allclose(s["radiance"], expected, rtol=1e-6)
    np.testing.assert_allclose(s["distance"], np.sqrt(d2), rtol=1e-6)


def test_sphere_light_converges_to_the_point_light() -> None:
    params = {"location": (0.0, 0.0, 4.0), "energy": 50.0, "radius": 0.2}
    centre = sample(lights.point_light(), params)
    point = sample(lights.point_light(), {**params, "radius": 0.0})
    np.testing.assert_allclose(centre["L"], point["L"], atol=1e-6)
    np.testing.assert_allclose(centre["radiance"], point["radiance"], rtol=5e-3)
    e_sphere = average(lights.point_light(), params, 256)
    e_point = average(lights.point_light(), {**params, "radius": 0.0}, 1)
    np.testing.assert_allclose(e_sphere, e_point, rtol=5e-3)


def test_spot_cone_and_blend() -> None:
    base = {"location": (0.0, 0.0, 2.0), "direction": (0.0, 0.0, -1.0), "energy": 10.0,
            "spot_size": math.radians(60.0), "spot_blend": 0.2}
    pts = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0 * math.tan(math.radians(28)), 0, 0]],
                   np.float32)
    out = nb.evaluate_light(nb.LightInstance(lights.spot_light(), base), pts, 0)
    pt = nb.evaluate_light(nb.LightInstance(lights.point_light(), base), pts, 0)
    assert out["radiance"][0, 0] == pytest.approx(pt["radiance"][0, 0], rel=1e-6)  # axis
    assert out["radiance"][1, 0] == 0.0  # 45 degrees off axis: outside the 30 degree cone
    assert 0 < out["radiance"][2, 0] < pt["radiance"][2, 0]  # inside the blend band


def test_sun_irradiance_is_its_strength() -> None:
    s = sample(lights.sun_light(), {"direction": (0.0, 0.0, -1.0), "energy": 3.0,
                                    "angle": 0.0})
    np.testing.assert_allclose(s["radiance"], 3.0)
    np.testing.assert_allclose(s["L"], [[0, 0, 1]] * 2, atol=1e-7)
    wide = average(lights.sun_light(), {"direction": (0.0, 0.0, -1.0), "energy": 3.0,
                                        "angle": math.radians(20.0)}, 256)
    np.testing.assert_allclose(wide, 3.0, rtol=2e-3)


def test_area_light_far_field() -> None:
    params = {"location": (0.0, 0.0, 5.0), "direction": (0.0, 0.0, -1.0), "energy": 40.0,
              "size": 0.1, "size_y": 0.2}
    s = sample(lights.area_light(), params)
    d = np.array([0.0, 0.0, 5.0]) - P
    d2 = (d * d).sum(-1)
    cos_l = d[:, 2] / np.sqrt(d2)
    np.testing.assert_allclose(s["radiance"][:, 0], 40.0 / math.pi * cos_l / d2, rtol=1e-5)
    unnorm = sample(lights.area_light(), {**params, "normalize": 0.0})
    np.testing.assert_allclose(unnorm["radiance"], s["radiance"] * 0.02, rtol=1e-5)
    disk = average(lights.area_light(), {**params, "ellipse": 1.0}, 64)
    rect = average(lights.area_light(), params, 64)
    np.testing.assert_allclose(disk, rect, rtol=1e-3)  # normalized: same power
    back = sample(lights.area_light(), {**params, "direction": (0.0, 0.0, 1.0)})
    assert np.all(back["radiance"] == 0)  # one-sided


def test_light_params_from_snapshot_lights() -> None:
    m = np.eye(4)
    m[:3, 3] = (1, 2, 3)
    m[:3, 0] *= 2.0  # scaled area light: size follows the object's scale
    area = Light("Key", type="AREA", matrix_world=m, energy=20.0, shape="RECTANGLE",
                 size=0.5, size_y=0.25)
    inst = lights.light_instance(area)
    assert inst.samples == 16 and inst.program == lights.area_light()
    assert inst.params["size"] == pytest.approx(1.0) and inst.params["size_y"] == 0.25
    assert inst.params["location"] == (1, 2, 3) and inst.params["direction"] == (0, 0, -1)
    for t in ("POINT", "SPOT", "SUN"):
        inst = lights.light_instance(Light("L", type=t))
        assert set(inst.params) <= set(inst.program.params())
    with pytest.raises(ir.IRError):
        lights.light_program_for("MESH")


def test_colour_temperature_tints_the_emitted_colour() -> None:
    warm = Light("Warm", type="POINT", color=(1.0, 0.5, 0.25), use_temperature=True,
                 temperature=3000.0, temperature_color=(1.6, 0.9, 0.4))
    np.testing.assert_allclose(lights.light_params(warm)["color"], (1.6, 0.45, 0.1))
    off = Light("Off", type="POINT", color=(1.0, 0.5, 0.25), temperature_color=(1.6, 0.9, 0.4))
    assert lights.light_params(off)["color"] == (1.0, 0.5, 0.25)
