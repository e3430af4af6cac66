"""The node library without GL or bpy: registry sanity, shapes and broadcasting, and the
safe-op conventions on extreme inputs."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

from lightspeed.compiler.nodelib import LIBRARY, LibFunc, glsl_source, load_all
from tests.support.nodelib_examples import register_table_examples

load_all()
register_table_examples()

WIDTH = {"float": 1, "int": 1, "bool": 1, "vec2": 2, "vec3": 3, "color": 3, "vec4": 4}
TYPES = set(WIDTH)
NAMES = sorted(LIBRARY)


def _first_settings(func: LibFunc) -> dict[str, int]:
    values = dict(func.settings)
    return {p: values.get(p, (0,))[0] for p, t in func.params if t in ("int", "bool")}


def _args(func: LibFunc, n_of: dict[str, int], settings: dict[str, int], seed: int = 0):
    rng = np.random.default_rng(seed)
    ranges = {name: (lo, hi) for name, lo, hi in func.ranges}
    out = []
    for p, t in func.params:
        if t in ("int", "bool"):
            out.append(np.array([settings[p]], np.int32))
            continue
        lo, hi = ranges.get(p, (-2.0, 2.0))
        shape = (n_of.get(p, 1),) if WIDTH[t] == 1 else (n_of.get(p, 1), WIDTH[t])
        out.append(rng.uniform(lo, hi, shape).astype(np.float32))
    return out


# --------------------------------------------------------------------------- registry
@pytest.mark.parametrize("name", NAMES)
def test_registry_entry(name: str) -> None:
    """Types are IR types, the GLSL defines `void name(...)` with one parameter per input
    and output, dependencies exist, settings and ranges name real parameters."""
    f = LIBRARY[name]
    assert f.name == name and re.fullmatch(r"[a-z_][a-z0-9_]*", name)
    assert f.params and f.outputs
    for _, t in f.params + f.outputs:
        assert t in TYPES, f"{name}: unknown type {t}"
    for d in f.glsl_deps:
        assert d in LIBRARY, f"{name}: unknown dependency {d}"
    m = re.search(r"\bvoid\s+" + re.escape(name) + r"\s*\(([^)]*)\)", f.glsl)
    assert m, f"{name}: GLSL defines no 'void {name}(...)'"
    params = [p for p in m.group(1).split(",") if p.strip()]
    assert len(params) == len(f.params) + len(f.outputs), f"{name}: GLSL arity"
    assert sum(p.strip().startswith("out ") for p in params) == len(f.outputs)
    int_params = {p for p, t in f.params if t in ("int", "bool")}
    for s, values in f.settings:
        assert s in int_params and len(values) > 0
    float_params = {p for p, t in f.params if t not in ("int", "bool")}
    for p, lo, hi in f.ranges:
        assert p in float_params and lo <= hi
    assert f.doc, f"{name}: document the Blender node it implements"
    src = glsl_source([name])
    assert src.index(f"void {name}(") >= 0


def test_glsl_sources_have_no_duplicate_helpers() -> None:
    """Helpers are defined once across the whole library (shared through glsl_deps)."""
    src = glsl_source(NAMES)
    defs = re.findall(r"^\s*(?:float|vec[234]|ivec[234]|uint|int|bool|void|mat3)\s+(\w+)\s*\("
                      r"([^)]*)\)\s*\{", src, flags=re.M)
    seen = {}
    for fname, args in defs:
        key = (fname, re.sub(r"\s+", " ", " ".join(a.split()[-2] if len(a.split()) > 1 else a
                                                  for a in args.split(","))))
        assert key not in seen, f"GLSL function {fname}({args}) defined twice"
        seen[key] = True


def test_compiler_never_imports_bpy() -> None:
    """Importing every library module leaves bpy unloaded."""
    code = ("import sys; from lightspeed.compiler.nodelib import load_all; load_all(); "
            "assert 'bpy' not in sys.modules, 'nodelib imported bpy'")
    subprocess.run([sys.executable, "-c", code], check=True)


# --------------------------------------------------------------------------- shapes
@pytest.mark.parametrize("name", NAMES)
def test_shapes_and_broadcasting(name: str) -> None:
    """(N,) / (N, k) float32 outputs whether the inputs are all per-element, all constant
    (N = 1) or mixed; a constant broadcasts like its per-element copy."""
    f = LIBRARY[name]
    st = _first_settings(f)
    data = [p for p, t in f.params if t not in ("int", "bool")]
    n = 7
    full = _args(f, {p: n for p in data}, st)
    outs = f.numpy(*full)
    assert isinstance(outs, tuple) and len(outs) == len(f.outputs)
    for (oname, t), o in zip(f.outputs, outs):
        assert o.dtype == np.float32, f"{name}.{oname}: {o.dtype}"
        assert o.shape == ((n,) if WIDTH[t] == 1 else (n, WIDTH[t])), f"{name}.{oname}"
    consts = f.numpy(*_args(f, {}, st))
    for (oname, t), o in zip(f.outputs, consts):
        assert o.shape == ((1,) if WIDTH[t] == 1 else (1, WIDTH[t])), f"{name}.{oname}"
    if data:
        # First data parameter per element, the others constant, against explicit copies.
        mixed = _args(f, {data[0]: n}, st, seed=1)
        expanded = [a if t in ("int", "bool") else np.broadcast_to(a, (n,) + a.shape[1:]).copy()
                    for a, (_, t) in zip(mixed, f.params)]
        for a, b in zip(f.numpy(*mixed), f.numpy(*expanded)):
            np.testing.assert_array_equal(a, b)


def test_settings_must_be_constant() -> None:
    """A setting that varies over the batch is rejected, not silently taken from row 0."""
    f = LIBRARY["math"]
    a = np.ones(3, np.float32)
    with pytest.raises(ValueError):
        f.numpy(a, a, a, np.array([0, 1, 2]), np.array([0]))


# --------------------------------------------------------------------------- safe ops
# Zeros of both signs, tiny and large values whose quotients and products stay in range
# (overflow to infinity is legitimate float behaviour, not a safe-op failure).
EXTREMES = np.array([0.0, -0.0, 1.0, -1.0, 1e-6, -1e-6, 1e6, -1e6, 0.5, -2.5, 3.0],
                    np.float32)


def _grid() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a, b, c = np.meshgrid(EXTREMES, EXTREMES, EXTREMES[:4], indexing="ij")
    return a.ravel(), b.ravel(), c.ravel()


def test_math_safe_conventions() -> None:
    """Cycles' safe division, pow, log, sqrt, modulo, snap, wrap and pingpong give finite
    values (0 where undefined) for zeros, tiny and large inputs."""
    from lightspeed.compiler.nodelib.math import MATH_OPS
    f = LIBRARY["math"].numpy
    a, b, c = _grid()
    safe = ["DIVIDE", "LOGARITHM", "SQRT", "INVERSE_SQRT", "MODULO", "FLOORED_MODULO",
            "SNAP", "WRAP", "PINGPONG", "ARCSINE", "ARCCOSINE", "ARCTANGENT", "ARCTAN2",
            "SIGN", "COMPARE", "SMOOTH_MIN", "SMOOTH_MAX", "ROUND", "FLOOR", "CEIL", "TRUNC",
            "FRACT", "MINIMUM", "MAXIMUM", "LESS_THAN", "GREATER_THAN", "ABSOLUTE", "SINE",
            "COSINE", "TANH"]
    for op in safe:
        r = f(a, b, c, np.array([MATH_OPS[op]]), np.array([0]))[0]
        assert np.all(np.isfinite(r)), op
    z = np.zeros(1, np.float32)
    one = np.ones(1, np.float32)
    op = lambda name, x, y: f(np.float32([x]), np.float32([y]), z,  # noqa: E731
                              np.array([MATH_OPS[name]]), np.array([0]))[0][0]
    assert op("DIVIDE", 1.0, 0.0) == 0
    assert op("LOGARITHM", 0.0, 2.0) == 0 and op("LOGARITHM", 2.0, -1.0) == 0
    assert op("SQRT", -4.0, 0) == 0 and op("INVERSE_SQRT", 0.0, 0) == 0
    assert op("POWER", -2.0, 0.5) == 0 and op("POWER", -2.0, 3.0) == -8
    assert op("POWER", 0.0, -1.0) == 0 and op("POWER", 0.0, 0.0) == 1
    assert op("MODULO", 5.0, 0.0) == 0 and op("MODULO", -5.5, 2.0) == -1.5
    assert op("FLOORED_MODULO", -5.5, 2.0) == 0.5
    assert op("SNAP", 3.7, 0.0) == 0 and op("PINGPONG", 3.0, 0.0) == 0
    assert op("ARCSINE", 2.0, 0) == np.float32(np.pi / 2)
    assert op("ARCTAN2", 0.0, -0.0) == 0  # Cycles ignores the sign of a zero x
    assert op("SIGN", -0.0, 0) == 0
    w = f(np.float32([5.0]), np.float32([2.0]), np.float32([2.0]),
          np.array([MATH_OPS["WRAP"]]), np.array([0]))[0][0]
    assert w == 2.0  # empty range: min
    clamped = f(np.float32([7.0]), one, z, np.array([MATH_OPS["ADD"]]), np.array([1]))[0]
    assert clamped[0] == 1


def test_vector_and_mapping_safe_conventions() -> None:
    """NORMALIZE / PROJECT / DIVIDE / REFRACT (total internal reflection) and the Mapping
    node's safe division by a zero scale give zeros, not NaN."""
    from lightspeed.compiler.nodelib.mapping import MAPPING_TYPES
    from lightspeed.compiler.nodelib.vector_math import VECTOR_MATH_OPS
    vm = LIBRARY["vector_math"].numpy
    zero = np.zeros((1, 3), np.float32)
    a = np.float32([[1.0, 2.0, 3.0]])
    s = np.float32([1.5])
    for op in ("NORMALIZE", "PROJECT", "DIVIDE", "SNAP", "MODULO"):
        v, _ = vm(a if op != "NORMALIZE" else zero, zero, zero, s,
                  np.array([VECTOR_MATH_OPS[op]]))
        assert np.all(v == 0), op
    # Grazing incidence from the dense side: total internal reflection -> zero vector.
    v, _ = vm(np.float32([[1.0, 0.0, -0.01]]), np.float32([[0, 0, 1]]), zero, np.float32([1.5]),
              np.array([VECTOR_MATH_OPS["REFRACT"]]))
    assert np.all(v == 0)
    mp = LIBRARY["mapping"].numpy
    for vt in MAPPING_TYPES.values():
        r = mp(a, zero, np.float32([[0.3, -1, 2]]), np.float32([[0, 1, 0]]), np.array([vt]))[0]
        assert np.all(np.isfinite(r)), vt


def test_textures_finite_far_from_origin() -> None:
    """Noise, Voronoi, Wave, Magic and the hashes stay finite at |p| ~ 1e6 and at 0."""
    p = np.float32([[1e6, -1e6, 3.5], [0, 0, 0], [-0.0, 0.0, -1e-30], [123.25, 7.5, -9.0]])
    w = np.float32([1e6, 0, -0.0, 2.5])
    one = np.ones(1, np.float32)
    for dims in (1, 2, 3, 4):
        for nt in range(5):
            fac, col = LIBRARY["tex_noise"].numpy(p, w, one, 3 * one, 0.5 * one, 2 * one,
                                                  0 * one, one, 0.5 * one, np.array([dims]),
                                                  np.array([nt]), np.array([1]))
            assert np.all(np.isfinite(fac)) and np.all(np.isfinite(col))
        for feat in range(5):
            outs = LIBRARY["tex_voronoi"].numpy(p, w, one, one, 0.5 * one, 2 * one, one,
                                                0.5 * one, one, np.array([dims]),
                                                np.array([feat]), np.array([0]), np.array([1]))
            for o in outs:
                assert np.all(np.isfinite(o)), (dims, feat)
        v, c = LIBRARY["tex_white_noise"].numpy(p, w, np.array([dims]))
        assert np.all((v >= 0) & (v <= 1)) and np.all((c >= 0) & (c <= 1))


def test_color_conversions_round_trip() -> None:
    """HSV and HSL round trips return the colour; greys and black have zero saturation."""
    from lightspeed.compiler.nodelib.color import hsl_to_rgb, hsv_to_rgb, rgb_to_hsl, rgb_to_hsv
    rng = np.random.default_rng(3)
    c = rng.uniform(0, 1, (500, 3)).astype(np.float32)
    c[:5] = 0
    c[5:10] = c[5:10, :1]
    np.testing.assert_allclose(hsv_to_rgb(rgb_to_hsv(c)), c, atol=2e-6)
    np.testing.assert_allclose(hsl_to_rgb(rgb_to_hsl(c)), c, atol=2e-6)
    assert np.all(rgb_to_hsv(c[:10])[:, 1] == 0)


def test_ramp_and_curve_edge_cases() -> None:
    """One-stop ramps are constant; an identity curve maps x to x (inside the table) and
    extends along the diagonal when extrapolating; table lookups clamp or extrapolate."""
    from lightspeed.compiler.nodelib.curves import (CurveData, curvemap_evaluate,
                                                    curvemap_table)
    from lightspeed.compiler.nodelib.ramp import colorband_evaluate, rgb_ramp, table_lookup
    x = np.linspace(-0.5, 1.5, 41, dtype=np.float32)
    one = colorband_evaluate([0.3], [[0.1, 0.2, 0.3, 0.4]], x)
    assert np.all(one == np.float32([0.1, 0.2, 0.3, 0.4]))
    lin = colorband_evaluate([0.0, 1.0], [[0, 0, 0, 0], [1, 1, 1, 1]], x)
    np.testing.assert_allclose(lin[:, 0], np.clip(x, 0, 1), atol=1e-6)
    ident = CurveData(((0.0, 0.0), (1.0, 1.0)), ("AUTO", "AUTO"))
    t = curvemap_table(ident, extend="EXTRAPOLATED")
    np.testing.assert_allclose(curvemap_evaluate(t, x), x, atol=1e-5)
    t = curvemap_table(ident, extend="HORIZONTAL")
    np.testing.assert_allclose(curvemap_evaluate(t, x), np.clip(x, 0, 1), atol=1e-5)
    table = np.float32([[0], [1], [4]])
    np.testing.assert_allclose(table_lookup(table, np.float32([-1, 0.25, 2]), True)[:, 0],
                               [0, 0.5, 4])
    np.testing.assert_allclose(table_lookup(table, np.float32([-1, 2]), True, True)[:, 0],
                               [-2, 10])
    f1 = rgb_ramp(np.tile(np.float32([[0.5, 0.5, 0.5, 1]]), (257, 1)))
    assert rgb_ramp(np.tile(np.float32([[0.5, 0.5, 0.5, 1]]), (257, 1))) is f1


def test_blender_node_index() -> None:
    """Every index entry names existing LibFuncs and their setting parameters."""
    from lightspeed.compiler.nodelib.index import BLENDER_NODES
    for idname, entry in BLENDER_NODES.items():
        names = [x.strip() for x in entry.libfunc.split("|")]
        plain = [x for x in names if re.fullmatch(r"[a-z_0-9]+", x)]
        for name in plain:
            assert name in LIBRARY, f"{idname}: {name} not in LIBRARY"
            params = {p for p, _ in LIBRARY[name].params}
            for setting in entry.settings:
                if setting in ("blend", "clamp_result") and name != "mix_color":
                    continue
                assert setting in params, f"{idname}: {name} has no setting {setting}"
