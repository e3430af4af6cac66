"""The GLSL backend on llvmpipe against the numpy backend (rtol 1e-4).

* every op of the GLSL table, in one kernel: each sample computes all ops and keeps the
  one its op id names, with inputs placed away from each op's discontinuities;
* random material graphs (continuous ops, hypothesis) with random lights;
* fixed materials with every light type, light samples, shadows, both storage orders,
  editable inputs as uniforms, and a library op with several outputs.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lightspeed.compiler import ir, lights
from lightspeed.compiler.backends import glsl, glsl_kernel, glsl_runner
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.ir import BOOL, COLOR, FLOAT, INT, STRING, VEC3, Node
from lightspeed.compiler.nodelib import LIBRARY, LibFunc
from lightspeed.compiler.passes.split import ChannelLayout
from lightspeed.compiler.program import compile_material
from tests.support import random_graphs as diff


ALL_LIGHTS = [lights.point_light(), lights.spot_light(), lights.sun_light(),
              lights.area_light(), lights.world_light()]


def run_kernel(ctx, dynamic: ir.Program, layout: ChannelLayout, values: dict[str, Any], n: int,
               light_list=(), params=None, storage=glsl_kernel.DEFAULT_STORAGE, visibility=None,
               light_programs=None, normals=None) -> np.ndarray:
    """Generate, compile and run the kernel for a dynamic program; RGB (n, 3)."""
    surface = glsl.generate_glsl(dynamic, layout, "t")
    progs = light_programs or sorted({id(l.program): l.program for l in light_list}.values(),
                                     key=lambda p: p.name)
    kernel = glsl_kernel.build_kernel(surface, [glsl.generate_light_glsl(p) for p in progs],
                                      storage=storage, shadows=visibility is not None)
    with glsl_runner.GlslRunner(ctx, kernel) as runner:
        return runner.run(kernel.pack_channels(values, n), n, list(light_list), params,
                          visibility, normals=normals)


# --------------------------------------------------------------------------- every op

A, B, C = (ir.channel(k, FLOAT) for k in "abc")
U, V, W = (ir.channel(k, VEC3) for k in "uvw")
I, J = (ir.channel(k, INT) for k in "ij")
PB, QB = (ir.channel(k, BOOL) for k in "pq")
S = ir.channel("s", STRING)
CHANNELS = [("a", FLOAT), ("b", FLOAT), ("c", FLOAT), ("u", VEC3), ("v", VEC3), ("w", VEC3),
            ("i", INT), ("j", INT), ("p", BOOL), ("q", BOOL), ("s", STRING), ("op", INT)]

Gen = Callable[[np.random.Generator, int], dict[str, np.ndarray]]


def _off_integer(rng, m, lo=-3, hi=3):
    """Values k + f with f well inside (0, 1): away from integer discontinuities."""
    f = rng.choice([rng.uniform(0.1, 0.4), rng.uniform(0.6, 0.9)], size=m)
    return rng.integers(lo, hi, m) + f


def _signed(rng, m, lo, hi):
    return rng.uniform(lo, hi, m) * rng.choice([-1.0, 1.0], m)


def _gen(**fields: Callable[[np.random.Generator, int], np.ndarray]) -> Gen:
    return lambda rng, m: {k: f(rng, m) for k, f in fields.items()}


def _mod_inputs(rng, m):
    b = rng.uniform(0.5, 2.0, m)
    return {"a": b * _off_integer(rng, m), "b": b}


def _pow_inputs(rng, m):
    a = rng.uniform(0.1, 3.0, m)
    b = rng.uniform(-3.0, 3.0, m)
    neg = np.arange(m) % 4 == 0  # negative base, integral exponent
    a[neg] = -a[neg]
    b[neg] = rng.integers(-3, 4, neg.sum())
    a[1], b[1] = 0.0, 2.0
    a[2], b[2] = 5.0, 0.0
    return {"a": a, "b": b}


def _equalish(rng, m):
    a = rng.uniform(-2, 2, m)
    b = a + _signed(rng, m, 0.1, 1.0)
    b[::3] = a[::3]  # exact ties
    return {"a": a, "b": b, "i": rng.integers(-4, 4, m), "j": rng.integers(-4, 4, m)}


def _refract_inputs(rng, m):
    n = np.tile([0.0, 0.0, 1.0], (m, 1))
    d = np.stack([rng.uniform(-0.4, 0.4, m), rng.uniform(-0.4, 0.4, m), -np.ones(m)], 1)
    return {"u": d / np.linalg.norm(d, axis=1, keepdims=True), "v": n,
            "a": rng.uniform(0.6, 1.0, m)}


def _face_inputs(rng, m):
    v = rng.normal(size=(m, 3))
    w = rng.normal(size=(m, 3))
    dots = (v * w).sum(1)
    w[np.abs(dots) < 0.2] += v[np.abs(dots) < 0.2]  # keep dot(w, v) clearly non-zero
    return {"u": rng.normal(size=(m, 3)), "v": v, "w": w}


def _step_inputs(rng, m):
    a = rng.uniform(-2, 2, m)
    return {"a": a, "b": a + _signed(rng, m, 0.1, 1.5)}


def _smooth_inputs(rng, m):
    a = rng.uniform(-1, 0, m)
    return {"a": a, "b": a + rng.uniform(0.5, 2, m), "c": rng.uniform(-1.5, 2.5, m)}


OFF = _gen(a=_off_integer)
POS = _gen(a=lambda r, m: r.uniform(0.05, 4.0, m))
UNIT = _gen(a=lambda r, m: r.uniform(-0.95, 0.95, m))
SIGN = _gen(a=lambda r, m: r.choice([-1.5, 0.0, 0.7], m) * r.uniform(0.5, 2, m))

OP_CASES: dict[str, tuple[Callable[[], Node], Gen | None]] = {
    "neg": (lambda: -A, None), "abs": (lambda: ir.abs_(A), None),
    "floor": (lambda: ir.floor(A), OFF), "ceil": (lambda: ir.ceil(A), OFF),
    "fract": (lambda: ir.fract(A), OFF), "trunc": (lambda: ir.trunc(A), OFF),
    "round": (lambda: ir.round_(A), OFF), "sign": (lambda: ir.sign(A), SIGN),
    "sqrt": (lambda: ir.sqrt(A), POS), "inversesqrt": (lambda: ir.inversesqrt(A), POS),
    "exp": (lambda: ir.exp(A), None), "exp2": (lambda: ir.exp2(A), None),
    "log": (lambda: ir.log(A), POS), "log2": (lambda: ir.log2(A), POS),
    "sin": (lambda: ir.sin(A * 3.0), None), "cos": (lambda: ir.cos(A * 3.0), None),
    "tan": (lambda: ir.tan(A * 0.6), None), "asin": (lambda: ir.asin(A), UNIT),
    "acos": (lambda: ir.acos(A), UNIT), "atan": (lambda: ir.atan(A * 3.0), None),
    "sinh": (lambda: ir.sinh(A), None), "cosh": (lambda: ir.cosh(A), None),
    "tanh": (lambda: ir.tanh(A * 2.0), None),
    "add": (lambda: A + B, None), "sub": (lambda: A - B, None), "mul": (lambda: A * B, None),
    "div": (lambda: A / B, _gen(a=lambda r, m: r.uniform(-2, 2, m),
                                b=lambda r, m: _signed(r, m, 0.3, 2.0))),
    "mod": (lambda: ir.mod(A, B), _mod_inputs),
    "fmod": (lambda: ir.fmod(A, B), _mod_inputs),
    "pow": (lambda: ir.pow_(A, B), _pow_inputs),
    "min": (lambda: ir.minimum(A, B), None), "max": (lambda: ir.maximum(A, B), None),
    "atan2": (lambda: ir.atan2(A, B), _gen(a=lambda r, m: r.uniform(-2, 2, m),
                                           b=lambda r, m: _signed(r, m, 0.2, 2.0))),
    "atan2_zeros": (lambda: ir.atan2(A, B),  # undefined in GLSL, defined in C
                    _gen(a=lambda r, m: r.choice([0.0, -0.0, 1.0], m),
                         b=lambda r, m: r.choice([0.0, -0.0, -1.0], m))),
    "vec_atan2": (lambda: ir.cast(ir.atan2(U, V), COLOR), None),
    "step": (lambda: ir.step(A, B), _step_inputs),
    "clamp": (lambda: ir.clamp(C, A, B), None),  # lo > hi included: min(max(x, lo), hi)
    "mix": (lambda: ir.mix(A, B, C), None),
    "smoothstep": (lambda: ir.smoothstep(A, B, C), _smooth_inputs),
    "vec_sin": (lambda: ir.cast(ir.sin(U * 2.0), COLOR), None),
    "vec_pow": (lambda: ir.cast(ir.pow_(ir.abs_(U) + 0.1, V), COLOR), None),
    "vec_mix": (lambda: ir.cast(ir.mix(U, V, A), COLOR), None),
    "vec_clamp": (lambda: ir.cast(ir.clamp(U, -0.5, B), COLOR), None),
    "vec_smoothstep": (lambda: ir.cast(ir.smoothstep(-1.0, 1.5, U), COLOR), None),
    "vec_step": (lambda: ir.cast(ir.step(0.0, U * 1.0), COLOR),
                 _gen(u=lambda r, m: r.choice([-1, 1], (m, 3)) * r.uniform(0.2, 1, (m, 3)))),
    "int_add": (lambda: ir.cast(I + J, FLOAT), None),
    "int_sub": (lambda: ir.cast(I - J, FLOAT), None),
    "int_mul": (lambda: ir.cast(I * J, FLOAT), None),
    "int_neg": (lambda: ir.cast(-I, FLOAT), None),
    "int_abs": (lambda: ir.cast(ir.abs_(I), FLOAT), None),
    "int_min": (lambda: ir.cast(ir.minimum(I, J), FLOAT), None),
    "int_max": (lambda: ir.cast(ir.maximum(I, J), FLOAT), None),
    "int_clamp": (lambda: ir.cast(ir.clamp(I, -2, J), FLOAT), None),
    "int_sign": (lambda: ir.cast(ir.sign(I), FLOAT), None),
    **{f"cmp_{o}": (lambda o=o: ir.cast(ir.op(o, A, B), FLOAT), _equalish)
       for o in ("lt", "le", "gt", "ge", "eq", "ne")},
    **{f"icmp_{o}": (lambda o=o: ir.cast(ir.op(o, I, J), FLOAT), _equalish)
       for o in ("lt", "le", "gt", "ge", "eq", "ne")},
    "beq": (lambda: ir.cast(ir.eq(PB, QB), FLOAT), None),
    "seq": (lambda: ir.cast(ir.eq(S, ir.const("foo")), FLOAT),
            _gen(s=lambda r, m: r.choice([ir.string_id("foo"), ir.string_id("bar")], m))),
    **{f"logic_{o}": (lambda o=o: ir.cast(ir.op(o, PB, QB), FLOAT), None)
       for o in ("and", "or", "xor")},
    "logic_not": (lambda: ir.cast(ir.not_(PB), FLOAT), None),
    "select": (lambda: ir.select(PB, A, B), None),
    "select_vec": (lambda: ir.cast(ir.select(PB, U, V), COLOR), None),
    "construct": (lambda: ir.vec3(A, B, C), None),
    "construct_color": (lambda: ir.color(A, B, C), None),
    "construct_vec2": (lambda: ir.length(ir.vec2(A, B)), None),
    "construct_vec4": (lambda: ir.dot(ir.vec4(A, B, C, A), ir.vec4(C, B, A, 1.0)), None),
    "component": (lambda: ir.component(U, 2), None),
    "swizzle": (lambda: ir.cast(ir.swizzle(U, "zxy"), COLOR), None),
    "swizzle_color": (lambda: ir.swizzle(ir.cast(U, COLOR), "zyx"), None),
    "cast_float_int": (lambda: ir.cast(ir.cast(A, INT), FLOAT), OFF),
    "cast_float_bool": (lambda: ir.cast(ir.cast(A, BOOL), FLOAT), SIGN),
    "cast_int_bool": (lambda: ir.cast(ir.cast(I, BOOL), FLOAT), None),
    "cast_bool_int": (lambda: ir.cast(ir.cast(PB, INT), FLOAT), None),
    "cast_splat": (lambda: ir.cast(A, COLOR), None),
    "cast_splat_vec3": (lambda: ir.cast(ir.cast(A, VEC3), COLOR), None),
    "dot": (lambda: ir.dot(U, V), None), "cross": (lambda: ir.cross(U, V), None),
    "length": (lambda: ir.length(U), None), "normalize": (lambda: ir.normalize(U), None),
    "distance": (lambda: ir.distance(U, V), None),
    "reflect": (lambda: ir.reflect(U, ir.normalize(V)), None),
    "refract": (lambda: ir.refract(U, V, A), _refract_inputs),
    "faceforward": (lambda: ir.faceforward(U, V, W), _face_inputs),
}


def _as_color(x: Node) -> Node:
    if x.type == COLOR:
        return x
    if x.type == VEC3:
        return ir.cast(x, COLOR)
    return ir.cast(ir.cast(x, FLOAT), COLOR)


def test_glsl_table_covers_every_gpu_op() -> None:
    gpu_ops = {n for n, s in ir.OPS.items() if not s.leaf and s.category != "closure"}
    assert gpu_ops - set(glsl.GLSL_OPS) == {"tex2d"}  # images are not bound: cached
    covered = {n.op for b, _ in OP_CASES.values() for n in ir.topo_order([b()])}
    assert gpu_ops - covered == {"tex2d", "lib", "extract"}  # lib: the next test


def test_every_op_matches_numpy(gl_ctx) -> None:
    rng = np.random.default_rng(11)
    names = list(OP_CASES)
    m = 16
    n = m * len(names)
    values: dict[str, np.ndarray] = {
        "a": rng.uniform(-2, 2, n), "b": rng.uniform(-2, 2, n), "c": rng.uniform(-2, 2, n),
        "u": rng.normal(size=(n, 3)), "v": rng.normal(size=(n, 3)),
        "w": rng.normal(size=(n, 3)), "i": rng.integers(-5, 6, n),
        "j": rng.integers(-5, 6, n), "p": rng.random(n) < 0.5, "q": rng.random(n) < 0.5,
        "s": np.full(n, ir.string_id("bar")), "op": np.repeat(np.arange(len(names)), m),
    }
    out: Node = ir.const((0.0, 0.0, 0.0), COLOR)
    op_id = ir.channel("op", INT)
    for k, name in enumerate(names):
        build, gen = OP_CASES[name]
        if gen is not None:
            for key, arr in gen(rng, m).items():
                values[key][k * m:(k + 1) * m] = arr
        out = ir.select(ir.eq(op_id, ir.const(k)), _as_color(build()), out)
    layout = ChannelLayout.of((name, t, "") for name, t in CHANNELS)
    values = {c.name: values[c.name].astype(nb.DTYPES[c.type]) for c in layout.channels}
    # Inputs as the cache holds them (float32), for both backends.
    values = layout.unpack(layout.pack(values, n))
    dyn = ir.Program("ops", (("emission", out),), ir.DYNAMIC)
    ir.validate(dyn)
    ref = nb.shade(dyn, nb.Env(n=n, channels=values), [])
    got = run_kernel(gl_ctx, dyn, layout, values, n)
    assert np.all(np.isfinite(ref))
    failures = []
    for k, name in enumerate(names):
        r, g = ref[k * m:(k + 1) * m], got[k * m:(k + 1) * m]
        if not np.allclose(g, r, rtol=1e-4, atol=1e-6 * max(1.0, float(np.abs(r).max()))):
            failures.append(f"{name}: max |diff| {np.abs(g - r).max():.3g}")
    assert not failures, failures


@pytest.fixture()
def two_output_lib():
    """A LibFunc with an int setting and two outputs, numpy and GLSL twins."""

    def np_impl(x, v, mode):
        x = np.asarray(x, np.float32)
        v = np.asarray(v, np.float32)
        s = x * 2.0 if int(np.asarray(mode).reshape(-1)[0]) == 1 else x
        return (v * s[..., None] if v.ndim == 2 else v * s), np.sin(s)

    src = """void test_two_out(in float x, in vec3 v, in int mode, out vec3 r, out float w) {
    float s = mode == 1 ? x * 2.0 : x;
    r = v * s;
    w = sin(s);
}"""
    f = LibFunc("test_two_out", (("x", FLOAT), ("v", VEC3), ("mode", INT)),
                (("r", VEC3), ("w", FLOAT)), numpy=np_impl, glsl=src)
    LIBRARY[f.name] = f
    yield f
    del LIBRARY[f.name]


def test_library_op_codegen(gl_ctx, two_output_lib) -> None:
    r, w = ir.lib_call("test_two_out", A, U, 1)
    dyn = ir.Program("lib", (("emission", ir.cast(r, COLOR) + ir.cast(w, COLOR)),), ir.DYNAMIC)
    layout = ChannelLayout.of([("a", FLOAT, ""), ("u", VEC3, "")])
    rng = np.random.default_rng(2)
    values = {"a": rng.uniform(-1, 1, 64).astype(np.float32),
              "u": rng.normal(size=(64, 3)).astype(np.float32)}
    ref = nb.shade(dyn, nb.Env(n=64, channels=values), [])
    np.testing.assert_allclose(run_kernel(gl_ctx, dyn, layout, values, 64), ref,
                               rtol=1e-4, atol=1e-6)


# --------------------------------------------------------------------------- materials


def _geom(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    geom, _ = diff.inputs(n, seed)
    rng = np.random.default_rng(seed)
    t = rng.normal(size=(n, 3))
    geom["tangent:"] = (t / np.linalg.norm(t, axis=1, keepdims=True)).astype(np.float32)
    return geom


def _principled_like() -> ir.Program:
    with ir.origin_scope("Mat", "BSDF"):
        base = ir.param("Mat.BSDF.Base Color", COLOR, (0.8, 0.4, 0.2))
        rough = ir.param("Mat.BSDF.Roughness", FLOAT, 0.4)
        metal = ir.param("Mat.BSDF.Metallic", FLOAT, 0.3)
        n = ir.geom("N")
        alpha = rough * rough
        diffuse = ir.bsdf_oren_nayar(base, n, rough)
        spec = ir.bsdf_ggx(ir.color(1, 1, 1), n, alpha, fresnel="generalized_schlick",
                           f0=ir.color(0.04, 0.04, 0.04), f90=ir.color(1, 1, 1),
                           exponent=-1.0, ior=1.5)
        aniso = ir.bsdf_ggx(ir.color(1, 1, 1), n, alpha * 1.5 + 0.05, ir.geom("tangent:"),
                            alpha * 0.5 + 0.02, aniso=True, fresnel="f82_tint", f0=base,
                            f82_tint=ir.color(0.9, 0.9, 1.0))
        sheen = ir.bsdf_sheen(ir.color(0.2, 0.2, 0.2), n, 0.5)
        back = ir.bsdf_translucent(ir.color(0.1, 0.3, 0.1), n)
        dielectric = ir.closure_add(ir.closure_add(diffuse, spec), ir.closure_add(sheen, back))
        surf = ir.closure_mix(dielectric, aniso, metal)
        surf = ir.closure_add(surf, ir.emission(base * 0.1))
    return ir.surface_program("Mat", surf)


def _all_light_instances() -> list[nb.LightInstance]:
    return [
        nb.LightInstance(lights.point_light(), {"location": (1.0, 2.0, 4.0), "energy": 300.0,
                                                "radius": 0.3}, 4, "Key"),
        nb.LightInstance(lights.spot_light(), {"location": (-2.0, 0.5, 3.0),
                                               "direction": (0.5, -0.1, -0.86),
                                               "energy": 400.0, "spot_size": 1.2,
                                               "spot_blend": 0.3}, 1, "Spot"),
        nb.LightInstance(lights.sun_light(), {"direction": (0.3, 0.2, -0.93), "energy": 2.0,
                                              "angle": 0.1}, 2, "Sun"),
        nb.LightInstance(lights.area_light(), {"location": (0.0, -2.0, 3.0),
                                               "direction": (0.0, 0.55, -0.83), "size": 1.5,
                                               "size_y": 0.5, "energy": 200.0,
                                               "diffuse_factor": 0.5}, 5, "Fill"),
        nb.LightInstance(lights.world_light(), {"color": (0.3, 0.4, 0.6)}, 16, "World"),
    ]


@pytest.mark.parametrize("storage", glsl_kernel.STORAGES)
def test_material_with_every_light_type(gl_ctx, storage: str) -> None:
    cm = compile_material(_principled_like(), ["Mat.BSDF.Roughness", "Mat.BSDF.Base Color"])
    n = 700  # not a multiple of the local size
    geom = _geom(n)
    lts = _all_light_instances()
    params = {"Mat.BSDF.Roughness": 0.25, "Mat.BSDF.Base Color": (0.2, 0.6, 0.9)}
    ref = nb.shade(cm.lowered, nb.Env(n=n, geom=geom, params=params), lts,
                   normals=geom["N"])
    chans = cm.bake(nb.Env(n=n, geom=geom))
    got = run_kernel(gl_ctx, cm.dynamic, cm.layout, chans, n, lts, params, storage,
                     light_programs=ALL_LIGHTS, normals=geom["N"])
    scale = float(np.abs(ref).max())
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4 * scale)
    assert scale > 0.1


def test_shadows_and_light_factors(gl_ctx) -> None:
    cm = compile_material(_principled_like())
    n = 300
    geom = _geom(n, 4)
    lts = _all_light_instances()[:2]
    rng = np.random.default_rng(0)
    vis = [rng.random(n).astype(np.float32), None]
    ref = nb.shade(cm.lowered, nb.Env(n=n, geom=geom), lts, vis)
    got = run_kernel(gl_ctx, cm.dynamic, cm.layout, cm.bake(nb.Env(n=n, geom=geom)), n, lts,
                     visibility=vis)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4 * float(np.abs(ref).max()))
    unshadowed = nb.shade(cm.lowered, nb.Env(n=n, geom=geom), lts)
    assert np.all(ref <= unshadowed + 1e-6) and not np.allclose(ref, unshadowed)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data(), seed=st.integers(0, 2**31 - 1))
def test_random_materials_match_numpy(gl_ctx, data, seed) -> None:
    case = diff.build_case(diff.Chooser(data), gl_safe=True, dynamic_fraction=0.8)
    cm = compile_material(case.program, case.dynamic)
    values = {k: v for k, v in case.values.items() if k in cm.dynamic_params}
    n = 96
    geom, images = diff.inputs(n, seed)
    ref = diff.reference(case, geom, images, values)
    chans = cm.bake(nb.Env(n=n, geom=geom, images=images))
    got = run_kernel(gl_ctx, cm.dynamic, cm.layout, chans, n, case.lights, values,
                     light_programs=ALL_LIGHTS, normals=geom["N"])
    scale = max(float(np.abs(ref).max()), 1e-3)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4 * scale)


def test_glsl_literals_round_trip() -> None:
    for v in (0.1, -2.5, 1e-30, 3.4e38, 16777217.0, -0.0, 1.0):
        lit = glsl.float_literal(v)
        assert np.float32(float(lit.strip("()"))) == np.float32(v)
    assert "uintBitsToFloat" in glsl.float_literal(float("inf"))
    assert glsl.literal(-3, INT) == "(-3)" and glsl.literal(True, BOOL) == "true"
    assert glsl.identifier("Mat.Principled BSDF.Base Color") == "Mat_Principled_BSDF_Base_Color"


def test_module_interface_and_uniforms() -> None:
    cm = compile_material(_principled_like(), ["Mat.BSDF.Roughness"])
    mod = glsl.generate_glsl(cm.dynamic, cm.layout, "Mat")
    assert [u.param for u in mod.uniforms] == ["Mat.BSDF.Roughness"]
    assert f"uniform float {mod.uniforms[0].glsl};" in mod.source
    for fn in (mod.prepare, mod.shade, mod.emission):
        assert fn in mod.source
    lm = glsl.generate_light_glsl(lights.spot_light())
    assert lm.function == "light_spot" and lm.size == sum(ir.type_size(p.type)
                                                           for p in lm.params)
    packed = lm.pack({"energy": 7.0})
    energy = next(p for p in lm.params if p.name == "energy")
    assert packed[energy.offset] == 7.0
    kernel = glsl_kernel.build_kernel(mod, [lm])
    assert "local_size_x = 256" in kernel.source and kernel.record_size % 4 == 0


def test_light_modules_prepare_what_their_samples_share() -> None:
    """Each light function is split by dependence on the sample's numbers: the prepared
    part reads every parameter, the per-sample part none, and the kernel makes the
    prepared part once per point and light, not once per sample."""
    for prog in ALL_LIGHTS:
        lm = glsl.generate_light_glsl(prog)
        prep = lm.source.split(f"{lm.prep_function}(")[1].split(f"{lm.sample_function}(")[0]
        sample = lm.source.split(f"LightSample {lm.sample_function}(")[1].split("\n}\n")[0]
        assert "ls_light(" in prep and "ls_light(" not in sample, prog.name
        assert "u[" in sample and "u[" not in prep, prog.name
    area = glsl.generate_light_glsl(lights.area_light())
    sample = area.source.split(f"LightSample {area.sample_function}(")[1].split("\n}\n")[0]
    # The four corners' weights (a square root each) are shared by the samples; what is
    # left per sample is the two warps' roots and the direction's.
    # (The irradiance function, after the sample functions, is not part of the split.)
    light_fns = area.source.split(f"vec4 {area.irradiance_function}(")[0]
    assert light_fns.count("sqrt(") - sample.count("sqrt(") == 4
    cm = compile_material(_principled_like())
    kernel = glsl_kernel.build_kernel(glsl.generate_glsl(cm.dynamic, cm.layout, "m"), [area])
    loop = kernel.source.split("for (int j = 0; j < ns; ++j)")[1]
    assert loop.count(f"{area.prep_function}(") == 1 and "if (!prepped)" in loop
    assert f"{area.function}(" not in loop.replace(area.prep_function, "").replace(
        area.sample_function, "")


def test_light_subsets_sum_to_the_whole(gl_ctx) -> None:
    """Shading lights separately (a light cache) and adding emission once is exact."""
    cm = compile_material(_principled_like())
    n = 256
    geom = _geom(n, 9)
    lts = _all_light_instances()
    chans = cm.bake(nb.Env(n=n, geom=geom))
    surface = glsl.generate_glsl(cm.dynamic, cm.layout, "m")
    kernel = glsl_kernel.build_kernel(surface, [glsl.generate_light_glsl(p) for p in ALL_LIGHTS])
    packed = kernel.pack_channels(chans, n)
    ng = geom["N"]
    with glsl_runner.GlslRunner(gl_ctx, kernel) as runner:
        whole = runner.run(packed, n, lts, normals=ng)
        parts = runner.run(packed, n, lts, light_range=(0, 1), normals=ng)
        parts += runner.run(packed, n, lts, light_range=(1, len(lts) - 1),
                            include_emission=False, normals=ng)
        emission = runner.run(packed, n, lts, light_range=(0, 0), normals=ng)
        with pytest.raises(glsl.GlslError, match="pass normals"):
            runner.run(packed, n, lts)
    np.testing.assert_allclose(parts, whole, rtol=1e-5, atol=1e-6 * float(whole.max()))
    ref_em = nb.shade(cm.lowered, nb.Env(n=n, geom=geom), [])
    np.testing.assert_allclose(emission, ref_em, rtol=1e-5, atol=1e-7)


def test_rotated_light_sample_numbers_equal_numpy_bit_for_bit(gl_ctx) -> None:
    # Shading, shadow rays and shadow maps all take their numbers from ls_sample_u.
    src = ("#version 430\nlayout(local_size_x = 64) in;\n"
           "layout(std430, binding = 0) writeonly buffer Out { vec2 out_u[]; };\n"
           "uniform uint u_n;\n" + glsl.HELPERS +
           "void main() { uint g = gl_GlobalInvocationID.x; if (g >= u_n) return;\n"
           "  uint i = g / 7u; int j = int(g - i * 7u);\n"
           "  out_u[g] = ls_sample_u(j, i * 7919u + 3u); }\n")
    n_idx, n_j = 4000, 7
    prog = gl_ctx.compute_shader(src)
    buf = gl_ctx.buffer(reserve=n_idx * n_j * 8)
    try:
        prog["u_n"].value = n_idx * n_j
        buf.bind_to_storage_buffer(0)
        prog.run(group_x=(n_idx * n_j + 63) // 64)
        got = np.frombuffer(buf.read(), np.float32).reshape(n_idx, n_j, 2)
    finally:
        buf.release()
        prog.release()
    idx = np.arange(n_idx) * 7919 + 3
    for j in range(n_j):
        np.testing.assert_array_equal(got[:, j], nb.light_sample_uv(j, idx))
