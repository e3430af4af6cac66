"""Light programs: Blender/Cycles falloff conventions for point, spot, area and sun."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lightspeed.compiler import ir, lights
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.scene import Light

P = np.array([[0.0, 0.0, 0.0], [1.0, -0.5, 0.2]], np.float32)
#: The points' geometric normals: up-facing patches (area lights warp toward them).
UP = np.array([[0.0, 0.0, 1.0]] * len(P), np.float32)


def sample(program: ir.Program, params: dict, j: int = 0) -> dict[str, np.ndarray]:
    return nb.evaluate_light(nb.LightInstance(program, params), P, j, None, UP)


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
    # Sample 0 is where the warp puts the square's centre, not the light's centre: for
    # this 0.1 x 0.2 light 5 m away it is within 1.5e-5 of the point formula.
    np.testing.assert_allclose(s["radiance"][:, 0], 40.0 / math.pi * cos_l / d2, rtol=3e-5)
    unnorm = sample(lights.area_light(), {**params, "normalize": 0.0})
    np.testing.assert_allclose(unnorm["radiance"], s["radiance"] * 0.02, rtol=1e-5)
    disk = average(lights.area_light(), {**params, "ellipse": 1.0}, 64)
    rect = average(lights.area_light(), params, 64)
    np.testing.assert_allclose(disk, rect, rtol=1e-3)  # normalized: same power
    back = sample(lights.area_light(), {**params, "direction": (0.0, 0.0, 1.0)})
    assert np.all(back["radiance"] == 0)  # one-sided


def _rect_irradiance(points: np.ndarray, corners: np.ndarray,
                     normal: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Closed-form irradiance per unit radiance on patches facing ``normal`` from a
    polygon wholly in front of them (Lambert's formula, in float64): the oracle for the
    sampled estimate."""
    v = corners[None] - points[:, None]
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    total = np.zeros(len(points))
    for i in range(len(corners)):
        a, b = v[:, i], v[:, (i + 1) % len(corners)]
        c = np.cross(a, b)
        angle = np.arctan2(np.linalg.norm(c, axis=-1), (a * b).sum(-1))
        total += angle * (c @ np.asarray(normal)) / np.linalg.norm(c, axis=-1)
    return np.abs(total) / 2


def _irradiance_samples(params: dict, points: np.ndarray, n: int,
                        normal: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``n`` samples per point of radiance/pdf times cos toward ``normal`` (the points'
    geometric normal), ``(n, points)``: one evaluation over ``n`` copies of the points,
    each copy's light numbers rotated by its own shading-sample index."""
    li = nb.LightInstance(lights.area_light(), params, 1)
    many = np.tile(points.astype(np.float32), (n, 1))
    ng = np.tile(np.array([normal], np.float32), (len(many), 1))
    s = nb.evaluate_light(li, many, 0, np.arange(len(many)), ng)
    cos = np.maximum(s["L"] @ np.asarray(normal, np.float32), 0.0)
    return (s["radiance"][:, 0] * cos).reshape(n, len(points))


def _warped_and_uniform(params: dict, points: np.ndarray, monkeypatch, n: int = 65536
                        ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_irradiance_samples` with the warp, and with uniform sampling (the warp
    with equal weights: a uniform part far above the corners'); independent rotations, so the
    standard errors are <= 0.5 % (warped <= 0.25 %) at the default ``n``."""
    warped = _irradiance_samples(params, points, n)
    monkeypatch.setattr(lights, "WARP_UNIFORM", 1e6)
    lights.area_light.cache_clear()
    try:
        uniform = _irradiance_samples(params, points, n)
    finally:
        monkeypatch.undo()
        lights.area_light.cache_clear()
    return warped, uniform


def test_rectangles_are_sampled_without_bias_and_with_less_noise(monkeypatch) -> None:
    """The bilinear warp toward the corners' cos / t^2 converges to Lambert's closed
    form, and near a big light its samples vary several times less than uniform ones."""
    params = {"location": (0.2, -0.1, 1.0), "direction": (0.0, 0.0, -1.0),
              "axis_u": (1.0, 0.0, 0.0), "axis_v": (0.0, 1.0, 0.0), "size": 2.0,
              "size_y": 1.0, "energy": 100.0}
    points = np.array([[0.0, 0.0, 0.0], [1.5, 0.3, 0.2], [-3.0, 2.0, 0.0], [5.0, 5.0, 0.0]])
    loc = np.array(params["location"])
    corners = np.array([loc + (sx, sy * 0.5, 0.0) for sx, sy in
                        ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    exact = 100.0 / (math.pi * 2.0) * _rect_irradiance(points, corners)
    warped, uniform = _warped_and_uniform(params, points, monkeypatch)
    np.testing.assert_allclose(warped.mean(axis=0), exact, rtol=1e-2)
    np.testing.assert_allclose(uniform.mean(axis=0), exact, rtol=2e-2)
    ratio = warped.std(axis=0) / uniform.std(axis=0)
    # Measured 0.852 / 0.483 / 0.275 / 0.267 (the corners' light cosine alone, before
    # the receiver's: 0.876 / 0.509 / 0.355 / 0.305).
    assert np.all(ratio[:3] < 0.9) and ratio[2] < 0.3 and ratio[3] < 0.3, ratio


def test_rectangles_are_sampled_without_bias_for_a_receiver_facing_sideways() -> None:
    """The warp's weights include the receiver's cosine toward each corner (its
    geometric normal): on a wall beside the light the estimate still converges to
    Lambert's closed form for that wall (a pdf that follows the normal must be the one
    radiance is divided by)."""
    params = {"location": (0.0, 0.0, 1.0), "direction": (0.0, 0.0, -1.0),
              "axis_u": (1.0, 0.0, 0.0), "axis_v": (0.0, 1.0, 0.0), "size": 2.0,
              "size_y": 1.0, "energy": 100.0}
    wall = (-1.0, 0.0, 0.0)
    points = np.array([[1.2, 0.0, 0.5], [1.05, 0.2, 0.9], [1.5, -0.4, 0.2]])
    corners = np.array([(sx, sy * 0.5, 1.0) for sx, sy in
                        ((-1, -1), (1, -1), (1, 1), (-1, 1))], float)
    exact = 100.0 / (math.pi * 2.0) * _rect_irradiance(points, corners, wall)
    got = _irradiance_samples(params, points, 65536, wall)
    # Relative standard errors 0.2 % / 1 % / 0.1 % (the second point is 5 cm from the
    # light's edge, where its light peaks).
    np.testing.assert_allclose(got.mean(axis=0), exact, rtol=4e-3)
    up = _irradiance_samples(params, points, 4096)  # the same points, facing up
    assert not np.allclose(up.mean(axis=0), got.mean(axis=0), rtol=0.1)


def _disk_irradiance(points: np.ndarray, centre: np.ndarray, r: float) -> np.ndarray:
    """Closed-form irradiance per unit radiance on up-facing patches below a parallel
    disk: pi times the form factor 1/2 (1 - (h^2 + a^2 - r^2) / sqrt((h^2 + a^2 + r^2)^2
    - 4 a^2 r^2)), ``a`` the horizontal offset."""
    h = centre[2] - points[:, 2]
    a2 = ((points[:, :2] - centre[:2]) ** 2).sum(-1)
    f = 0.5 * (1 - (h * h + a2 - r * r) / np.sqrt((h * h + a2 + r * r) ** 2 - 4 * a2 * r * r))
    return math.pi * f


def test_disks_are_warped_without_bias_and_with_less_noise(monkeypatch) -> None:
    """Ellipses: the warp on the concentric map's square, weighted at the disk points
    its corners map to, against the disk's closed form."""
    params = {"location": (0.0, 0.0, 1.0), "direction": (0.0, 0.0, -1.0), "size": 2.0,
              "size_y": 2.0, "energy": 100.0, "ellipse": 1.0}
    points = np.array([[0.0, 0.0, 0.0], [1.5, 0.3, 0.0], [-3.0, 2.0, 0.0], [0.3, 0.1, 0.8]])
    exact = 100.0 / (math.pi * math.pi) * _disk_irradiance(points, np.array([0, 0, 1.0]), 1.0)
    warped, uniform = _warped_and_uniform(params, points, monkeypatch)
    np.testing.assert_allclose(warped.mean(axis=0), exact, rtol=1e-2)
    np.testing.assert_allclose(uniform.mean(axis=0), exact, rtol=2e-2)
    ratio = warped.std(axis=0) / uniform.std(axis=0)
    # Right below the centre the corners weigh the same: the warp is the identity.
    assert ratio[0] <= 1.0 + 1e-6 and np.all(ratio[1:] < 0.9) and ratio[2] < 0.5, ratio


def test_linear_and_bilinear_warps() -> None:
    """``sample_linear`` inverts the CDF of ``a (1 - x) + b x`` (and is the identity for
    a = b); ``bilinear_warp``'s pdf is its density, normalised over the square."""
    u = np.linspace(0.0, 1.0, 11, dtype=np.float32)
    for a, b in ((1.0, 1.0), (1.0, 3.0), (0.0, 2.0), (5.0, 0.02)):
        prog = ir.Program("lin", (("x", lights.sample_linear(
            ir.const(a), ir.const(b), ir.param("u", ir.FLOAT, 0.0))),), "generic")
        x = np.array([float(np.ravel(nb.evaluate(prog, nb.Env(n=1, params={"u": float(v)}))
                                     ["x"])[0]) for v in u])
        cdf = (a * x + (b - a) * x * x / 2) / ((a + b) / 2)
        np.testing.assert_allclose(cdf, u, atol=2e-6)
    w = tuple(ir.const(v) for v in (1.0, 2.0, 0.5, 3.0))
    uv = ir.param("uv", ir.VEC2, (0.0, 0.0))
    x, y, pdf = lights.bilinear_warp(w, uv)  # type: ignore[arg-type]
    prog = ir.Program("bil", (("x", x), ("y", y), ("pdf", pdf)), "generic")
    rng = np.random.default_rng(3)
    for uu in rng.random((20, 2)):
        out = nb.evaluate(prog, nb.Env(n=1, params={"uv": tuple(float(c) for c in uu)}))
        xs, ys, p = (float(np.ravel(out[k])[0]) for k in ("x", "y", "pdf"))
        dens = (1 - xs) * (1 - ys) * 1.0 + xs * (1 - ys) * 2.0 + (1 - xs) * ys * 0.5 \
            + xs * ys * 3.0
        assert abs(p - dens / 1.625) < 1e-5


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


def _world_estimates(normals: np.ndarray, samples: int, points: int) -> np.ndarray:
    """Per normal, the 16-sample (``samples``) estimate of a white Lambertian's world
    term ``mean(radiance * max(cos, 0)) / pi`` at ``points`` shading samples (each its
    own rotation), (len(normals), points): exactly the world's colour without noise."""
    li = nb.LightInstance(lights.world_light(), {"color": (1.0, 1.0, 1.0)}, samples)
    index = np.arange(points)
    out = np.zeros((len(normals), points))
    for k, n in enumerate(normals):
        Ng = np.tile(np.asarray(n, np.float32), (points, 1))
        P = np.zeros((points, 3), np.float32)
        acc = np.zeros(points)
        for j in range(samples):
            s = nb.evaluate_light(li, P, j, index, Ng)
            cos = np.maximum(np.einsum("ij,ij->i", s["L"], Ng), 0.0)
            acc += s["radiance"][:, 0] * cos / math.pi
        out[k] = acc / samples
    return out


WORLD_NORMALS = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [0.6, 0, 0.8],
                          [0.2672612419124244, 0.5345224838248488, 0.8017837257372732]])


def test_world_light_samples_about_the_normal_without_bias() -> None:
    """The world's directions: a cosine-distributed share about ``Ng`` plus a uniform
    share.  A white Lambertian under a white world gets exactly 1 on average for every
    normal (ceilings, walls, and the frame's own axis included), and its 16-sample
    estimate varies several times less than uniform sampling over the sphere's does
    (what the world light did before)."""
    est = _world_estimates(WORLD_NORMALS, 16, 4096)
    np.testing.assert_allclose(est.mean(axis=1), 1.0, rtol=1e-2)
    # Standard deviations, measured: 0.088 / 0.092 / 0.054 / 0.074 / 0.074 of the mean;
    # uniform over the sphere 0.207 / 0.207 / 0.068 / 0.171 / 0.170.
    assert np.all(est.std(axis=1) < 0.11), est.std(axis=1)
    with pytest.raises(nb.EvaluationError, match="pass Ng"):
        nb.evaluate_light(nb.LightInstance(lights.world_light(), {}), P, 0)


def test_a_lights_shared_part_evaluated_once_gives_every_sample_exactly() -> None:
    """:class:`LightSamples` evaluates what the samples share once; each sample equals
    evaluating the whole light program for it, bit for bit."""
    rng = np.random.default_rng(3)
    P = rng.uniform(-2.0, 2.0, (257, 3)).astype(np.float32)
    Ng = rng.normal(size=(257, 3)).astype(np.float32)
    Ng /= np.linalg.norm(Ng, axis=1, keepdims=True)
    index = rng.integers(0, 10**6, 257)
    cases = [(lights.area_light(), {"size": 1.5, "size_y": 0.5, "location": (0.0, 0.0, 3.0)}),
             (lights.area_light(), {"ellipse": 1.0, "location": (0.3, 0.0, 2.0)}),
             (lights.point_light(), {"radius": 0.3, "location": (0.0, 1.0, 3.0)}),
             (lights.spot_light(), {"radius": 0.2, "location": (0.0, 0.0, 4.0)}),
             (lights.sun_light(), {"angle": 0.2}), (lights.world_light(), {})]
    for prog, params in cases:
        li = nb.LightInstance(prog, params, 8)
        samples = nb.LightSamples(li, P, index, Ng)
        for j in (0, 3, 7):
            env = nb.Env(n=len(P), geom={"P": P, "Ng": Ng}, params=params,
                         light_sample=nb.light_sample_uv(j, index))
            names = tuple(ir.LIGHT_OUTPUTS) + (("pdf",) if nb.has_mis(prog) else ())
            whole = nb.evaluate(prog, env, outputs=names)
            got = samples.at(j)
            assert got.keys() == whole.keys()
            for k in whole:
                np.testing.assert_array_equal(got[k], nb.full(whole[k], len(P)), err_msg=k)

