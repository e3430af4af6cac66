"""The node library's numpy definitions against real Cycles renders.

Each test renders the Blender node with Cycles over per-pixel inputs (see
cycles_harness.py: exact float32 inputs from face attributes, exact outputs from the
Combined pass) and compares with the LibFunc's numpy function on the same inputs.
Tolerances are per node and stated where used; they are a few float32 ulps for
arithmetic nodes (Cycles' CPU kernels use fused multiply-add and their own sinf/powf,
numpy does not) and wider where a comment explains why.
"""

from __future__ import annotations

import math
import os

import bpy  # noqa: F401  (CI must have bpy: this file never skips)
import numpy as np
import pytest

from tests.support.cycles_harness import Graph, render_cases, render_values  # noqa: E402

from lightspeed.compiler.nodelib import LIBRARY, load_all  # noqa: E402

load_all()

pytestmark = [pytest.mark.blender, pytest.mark.cycles]

MEASURED: dict[str, float] = {}


@pytest.fixture(scope="module", autouse=True)
def _report_measured():
    """Write the largest error seen per node to $LIGHTSPEED_NODELIB_REPORT (JSON), if set."""
    yield
    path = os.environ.get("LIGHTSPEED_NODELIB_REPORT")
    if path:
        import json
        with open(path, "w") as fh:
            json.dump(dict(sorted(MEASURED.items())), fh, indent=1)


def check(label: str, got: np.ndarray, ref: np.ndarray, *, rtol: float, atol: float,
          frac: float = 0.0, hard: float | None = None) -> float:
    """Assert |got - ref| <= atol + rtol |ref| (all but ``frac`` of the elements), and
    |got - ref| <= hard * max(1, |ref|) for every element when ``hard`` is given.

    Returns and records the largest error relative to max(1, |ref|)."""
    got = np.asarray(got, dtype=np.float64)
    ref = np.broadcast_to(np.asarray(ref, dtype=np.float64), got.shape)
    err = np.abs(got - ref)
    ok = err <= atol + rtol * np.abs(ref)
    if ok.ndim > 1:
        ok = ok.all(axis=tuple(range(1, ok.ndim)))
    rel = err / np.maximum(1.0, np.abs(ref))
    worst = float(np.nanmax(rel)) if rel.size else 0.0
    MEASURED[label] = max(MEASURED.get(label, 0.0), worst)
    if hard is not None:
        assert worst <= hard, f"{label}: error {worst} beyond the hard bound {hard}"
    bad = np.flatnonzero(~ok)
    assert bad.size <= frac * ok.size, (
        f"{label}: {bad.size}/{ok.size} beyond rtol={rtol} atol={atol}; first at {bad[0]}: "
        f"cycles {got[bad[0]]} numpy {ref[bad[0]]}")
    return worst


def lib(name: str):
    """The numpy function of LibFunc ``name``."""
    return LIBRARY[name].numpy


def ci(v: int) -> np.ndarray:
    """A constant int setting."""
    return np.array([v], dtype=np.int32)


def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


# --------------------------------------------------------------------------- math
def test_math_all_operations() -> None:
    """Every Math operation, with and without clamp.  Tolerance rtol 2e-6 (measured 2.4e-7:
    Cycles' sinf/expf/powf and FMA against numpy's float32 functions)."""
    from lightspeed.compiler.nodelib.math import MATH_OPS
    r = rng(1)
    n = 512
    a = r.uniform(-4, 4, n).astype(np.float32)
    b = r.uniform(-4, 4, n).astype(np.float32)
    c = r.uniform(-2, 2, n).astype(np.float32)
    a[:32] = np.round(a[:32])          # integer bases and exponents for POWER
    b[:64:2] = np.round(b[:64:2])
    b[100:110] = 0                     # safe division, modulo, snap, pingpong, log
    a[110:120] = 0
    b[120:130] = a[120:130]            # COMPARE equal, WRAP with an empty range
    c[130:140] = 0                     # SMOOTH_MIN with k = 0
    a[140:150] = r.uniform(-1.5, 1.5, 10)  # arcsin/arccos around the clamp
    cases, keys = [], []
    for op in MATH_OPS:
        for cl in (False, True):
            keys.append((op, cl))
            cases.append(lambda g, op=op, cl=cl: g.out(g.node(
                "ShaderNodeMath", operation=op, use_clamp=cl,
                inputs={0: g.inp("a"), 1: g.inp("b"), 2: g.inp("c")})))
    px = render_values({"a": a, "b": b, "c": c}, cases)
    for k, (op, cl) in enumerate(keys):
        ref = lib("math")(a, b, c, ci(MATH_OPS[op]), ci(int(cl)))[0]
        check("math", px[k, :, 0], ref, rtol=2e-6, atol=1e-6)


def test_clamp_and_map_range() -> None:
    """Clamp (MINMAX, RANGE) and Map Range (float and vector, every interpolation, clamp).
    Tolerance rtol 2e-6, atol 1e-6 (arithmetic only)."""
    from lightspeed.compiler.nodelib.math import CLAMP_TYPES, MAP_RANGE_TYPES
    r = rng(2)
    n = 256
    x = r.uniform(-3, 3, n).astype(np.float32)
    p = r.uniform(-2, 2, (n, 4)).astype(np.float32)
    p[:20, 1] = p[:20, 0]              # from_min == from_max
    p[20:40, 0], p[20:40, 1] = 1.5, -0.5   # reversed ranges
    steps = r.uniform(-1, 6, n).astype(np.float32)
    steps[:30] = np.round(steps[:30])
    vx = r.uniform(-3, 3, (n, 3)).astype(np.float32)
    vp = r.uniform(-2, 2, (n, 4, 3)).astype(np.float32)
    vp[:20, 1] = vp[:20, 0]
    inputs = {"x": x, "fmn": p[:, 0], "fmx": p[:, 1], "tmn": p[:, 2], "tmx": p[:, 3],
              "st": steps, "vx": vx, "vfmn": vp[:, 0], "vfmx": vp[:, 1], "vtmn": vp[:, 2],
              "vtmx": vp[:, 3], "vst": np.repeat(steps[:, None], 3, 1) + [0, 1, 2]}
    cases, keys = [], []
    for ct in CLAMP_TYPES:
        keys.append(("clamp", ct, 0))
        cases.append(lambda g, ct=ct: g.out(g.node(
            "ShaderNodeClamp", clamp_type=ct,
            inputs={"Value": g.inp("x"), "Min": g.inp("fmn"), "Max": g.inp("fmx")})))
    for it in MAP_RANGE_TYPES:
        for cl in (False, True):
            keys.append(("float", it, cl))
            cases.append(lambda g, it=it, cl=cl: g.out(g.node(
                "ShaderNodeMapRange", data_type="FLOAT", interpolation_type=it, clamp=cl,
                inputs={"Value": g.inp("x"), "From Min": g.inp("fmn"), "From Max": g.inp("fmx"),
                        "To Min": g.inp("tmn"), "To Max": g.inp("tmx"), "Steps": g.inp("st")}),
                "Result"))
            keys.append(("vector", it, cl))
            cases.append(lambda g, it=it, cl=cl: g.out(g.node(
                "ShaderNodeMapRange", data_type="FLOAT_VECTOR", interpolation_type=it, clamp=cl,
                inputs={"Vector": g.inp("vx"), "From_Min_FLOAT3": g.inp("vfmn"),
                        "From_Max_FLOAT3": g.inp("vfmx"), "To_Min_FLOAT3": g.inp("vtmn"),
                        "To_Max_FLOAT3": g.inp("vtmx"), "Steps_FLOAT3": g.inp("vst")}),
                "Vector"))
    px = render_values(inputs, cases)
    for k, (kind, mode, cl) in enumerate(keys):
        if kind == "clamp":
            ref = lib("clamp_float")(x, p[:, 0], p[:, 1], ci(CLAMP_TYPES[mode]))[0]
            check("clamp_float", px[k, :, 0], ref, rtol=0, atol=0)
        elif kind == "float":
            ref = lib("map_range")(x, p[:, 0], p[:, 1], p[:, 2], p[:, 3], steps,
                                   ci(MAP_RANGE_TYPES[mode]), ci(int(cl)))[0]
            check("map_range", px[k, :, 0], ref, rtol=2e-6, atol=1e-6)
        else:
            ref = lib("map_range_vector")(vx, vp[:, 0], vp[:, 1], vp[:, 2], vp[:, 3],
                                          inputs["vst"], ci(MAP_RANGE_TYPES[mode]),
                                          ci(int(cl)))[0]
            check("map_range_vector", px[k], ref, rtol=2e-6, atol=1e-6)


# --------------------------------------------------------------------------- vector math
def test_vector_math_all_operations() -> None:
    """Every Vector Math operation.  Tolerance rtol 2e-6, atol 2e-6 (measured below 5e-7)."""
    from lightspeed.compiler.nodelib.vector_math import VECTOR_MATH_OPS
    r = rng(3)
    n = 256
    a = r.uniform(-3, 3, (n, 3)).astype(np.float32)
    b = r.uniform(-3, 3, (n, 3)).astype(np.float32)
    c = r.uniform(-3, 3, (n, 3)).astype(np.float32)
    s = r.uniform(0.2, 2.5, n).astype(np.float32)  # also the IOR of REFRACT
    a[:20] = np.round(a[:20])
    b[:40:2] = np.round(b[:40:2])
    b[40:50] = 0
    a[50:55] = 0
    b[60:70] = a[60:70]
    cases, keys = [], []
    for op in VECTOR_MATH_OPS:
        out = "Value" if op in ("DOT_PRODUCT", "DISTANCE", "LENGTH") else "Vector"
        keys.append((op, out))
        cases.append(lambda g, op=op, out=out: g.out(g.node(
            "ShaderNodeVectorMath", operation=op,
            inputs={0: g.inp("a"), 1: g.inp("b"), 2: g.inp("c"), 3: g.inp("s")}), out))
    px = render_values({"a": a, "b": b, "c": c, "s": s}, cases)
    for k, (op, out) in enumerate(keys):
        vector, value = lib("vector_math")(a, b, c, s, ci(VECTOR_MATH_OPS[op]))
        if out == "Value":
            check("vector_math", px[k, :, 0], value, rtol=2e-6, atol=2e-6)
        else:
            check("vector_math", px[k], vector, rtol=2e-6, atol=2e-6)


# --------------------------------------------------------------------------- mix
def test_mix_all_modes() -> None:
    """Mix: float, vector (uniform, non-uniform) and colour with every blend mode, clamp
    factor and clamp result.  Factors range over [-0.5, 1.5] so that clamping matters.
    Tolerance rtol 1e-5, atol 2e-6 (HSV round trips in HUE/SATURATION/VALUE/COLOR lose a
    few ulps; measured below 1e-6)."""
    from lightspeed.compiler.nodelib.mix import BLEND_TYPES
    r = rng(4)
    n = 256
    t = r.uniform(-0.5, 1.5, n).astype(np.float32)
    tv = r.uniform(-0.5, 1.5, (n, 3)).astype(np.float32)
    a = r.uniform(-0.3, 1.5, (n, 3)).astype(np.float32)
    b = r.uniform(-0.3, 1.5, (n, 3)).astype(np.float32)
    a[:20] = a[:20, :1]                 # grey colours: zero saturation branches
    b[20:40] = b[20:40, :1]
    b[40:50, 1] = 0                     # DIVIDE by zero, DODGE/BURN edges
    a[50:60, 0] = 0
    inputs = {"t": t, "tv": tv, "a": a, "b": b, "af": a[:, 0], "bf": b[:, 0]}
    cases, keys = [], []
    for cf in (False, True):
        keys.append(("float", None, cf, False))
        cases.append(lambda g, cf=cf: g.out(g.node(
            "ShaderNodeMix", data_type="FLOAT", clamp_factor=cf,
            inputs={"Factor_Float": g.inp("t"), "A_Float": g.inp("af"),
                    "B_Float": g.inp("bf")}), "Result_Float"))
        for fm in ("UNIFORM", "NON_UNIFORM"):
            keys.append(("vector", fm, cf, False))
            cases.append(lambda g, cf=cf, fm=fm: g.out(g.node(
                "ShaderNodeMix", data_type="VECTOR", factor_mode=fm, clamp_factor=cf,
                inputs={("Factor_Float" if fm == "UNIFORM" else "Factor_Vector"):
                        g.inp("t" if fm == "UNIFORM" else "tv"),
                        "A_Vector": g.inp("a"), "B_Vector": g.inp("b")}), "Result_Vector"))
        for blend in BLEND_TYPES:
            for cr in (False, True):
                keys.append(("color", blend, cf, cr))
                cases.append(lambda g, cf=cf, cr=cr, blend=blend: g.out(g.node(
                    "ShaderNodeMix", data_type="RGBA", blend_type=blend, clamp_factor=cf,
                    clamp_result=cr, inputs={"Factor_Float": g.inp("t"),
                                             "A_Color": g.inp("a"), "B_Color": g.inp("b")}),
                    "Result_Color"))
    px = render_values(inputs, cases)
    for k, (kind, mode, cf, cr) in enumerate(keys):
        if kind == "float":
            ref = lib("mix_float")(t, a[:, 0], b[:, 0], ci(int(cf)))[0]
            check("mix_float", px[k, :, 0], ref, rtol=1e-5, atol=2e-6)
        elif kind == "vector":
            if mode == "UNIFORM":
                ref = lib("mix_vector")(t, a, b, ci(int(cf)))[0]
            else:
                ref = lib("mix_vector_non_uniform")(tv, a, b, ci(int(cf)))[0]
            check("mix_vector", px[k], ref, rtol=1e-5, atol=2e-6)
        else:
            ref = lib("mix_color")(t, a, b, ci(BLEND_TYPES[mode]), ci(int(cf)), ci(int(cr)))[0]
            check("mix_color", px[k], ref, rtol=1e-5, atol=2e-6)


# --------------------------------------------------------------------------- colour
def test_color_nodes() -> None:
    """Separate/Combine Color (RGB, HSV, HSL), Hue/Saturation/Value, Invert, Gamma,
    Bright/Contrast, RGB to BW.  Tolerance rtol 1e-5, atol 2e-6 (powf in Gamma)."""
    from lightspeed.compiler.nodelib.color import COLOR_MODES, REC709_LUMINANCE
    r = rng(5)
    n = 256
    c = r.uniform(-0.2, 1.5, (n, 3)).astype(np.float32)
    c[:20] = c[:20, :1]
    c[20:25] = 0
    c[25:30, 2] = c[25:30, 0]           # ties between max components
    h = r.uniform(-0.2, 1.2, (n, 3)).astype(np.float32)
    h[:10, 0] = 1.0
    f = r.uniform(-0.3, 1.3, n).astype(np.float32)
    hue = r.uniform(-1.0, 1.5, n).astype(np.float32)
    sat = r.uniform(0.0, 2.0, n).astype(np.float32)
    val = r.uniform(0.0, 2.0, n).astype(np.float32)
    gam = r.uniform(0.0, 3.0, n).astype(np.float32)
    gam[:10] = 0
    inputs = {"c": c, "h": h, "h0": h[:, 0], "h1": h[:, 1], "h2": h[:, 2], "f": f,
              "hue": hue, "sat": sat, "val": val, "gam": gam}
    cases, keys = [], []
    for mode in COLOR_MODES:
        for comp in ("Red", "Green", "Blue"):
            keys.append(("separate", mode, comp))
            cases.append(lambda g, mode=mode, comp=comp: g.out(g.node(
                "ShaderNodeSeparateColor", mode=mode, inputs={"Color": g.inp("c")}), comp))
        keys.append(("combine", mode, None))
        cases.append(lambda g, mode=mode: g.out(g.node(
            "ShaderNodeCombineColor", mode=mode,
            inputs={"Red": g.inp("h0"), "Green": g.inp("h1"), "Blue": g.inp("h2")})))
    keys.append(("hsv", None, None))
    cases.append(lambda g: g.out(g.node(
        "ShaderNodeHueSaturation", inputs={"Hue": g.inp("hue"), "Saturation": g.inp("sat"),
                                           "Value": g.inp("val"), "Fac": g.inp("f"),
                                           "Color": g.inp("c")})))
    keys.append(("invert", None, None))
    cases.append(lambda g: g.out(g.node(
        "ShaderNodeInvert", inputs={"Fac": g.inp("f"), "Color": g.inp("c")})))
    keys.append(("gamma", None, None))
    cases.append(lambda g: g.out(g.node(
        "ShaderNodeGamma", inputs={"Color": g.inp("c"), "Gamma": g.inp("gam")})))
    keys.append(("bright", None, None))
    cases.append(lambda g: g.out(g.node(
        "ShaderNodeBrightContrast", inputs={"Color": g.inp("c"), "Bright": g.inp("hue"),
                                            "Contrast": g.inp("f")})))
    keys.append(("bw", None, None))
    cases.append(lambda g: g.out(g.node("ShaderNodeRGBToBW", inputs={"Color": g.inp("c")})))
    px = render_values(inputs, cases)
    for k, (kind, mode, comp) in enumerate(keys):
        if kind == "separate":
            outs = lib("separate_color")(c, ci(COLOR_MODES[mode]))
            ref = outs[["Red", "Green", "Blue"].index(comp)]
            check("separate_color", px[k, :, 0], ref, rtol=1e-5, atol=2e-6)
        elif kind == "combine":
            ref = lib("combine_color")(h[:, 0], h[:, 1], h[:, 2], ci(COLOR_MODES[mode]))[0]
            check("combine_color", px[k], ref, rtol=1e-5, atol=2e-6)
        elif kind == "hsv":
            ref = lib("hue_saturation")(hue, sat, val, f, c)[0]
            check("hue_saturation", px[k], ref, rtol=1e-5, atol=2e-6)
        elif kind == "invert":
            check("invert", px[k], lib("invert")(f, c)[0], rtol=1e-5, atol=2e-6)
        elif kind == "gamma":
            check("gamma", px[k], lib("gamma")(c, gam)[0], rtol=1e-5, atol=2e-6)
        elif kind == "bright":
            check("bright_contrast", px[k], lib("bright_contrast")(c, hue, f)[0],
                  rtol=1e-5, atol=2e-6)
        else:
            ref = lib("rgb_to_bw")(c, np.array([REC709_LUMINANCE], np.float32))[0]
            check("rgb_to_bw", px[k, :, 0], ref, rtol=1e-5, atol=2e-6)


# --------------------------------------------------------------------------- noise
def _noise_inputs(n: int, seed: int) -> dict[str, np.ndarray]:
    r = rng(seed)
    d = {
        "v": r.uniform(-3, 3, (n, 3)), "w": r.uniform(-3, 3, n), "scale": r.uniform(0.5, 4, n),
        "detail": r.uniform(0, 8, n), "rough": r.uniform(0, 1, n), "lac": r.uniform(1.2, 3, n),
        "offset": r.uniform(-0.5, 1.5, n), "gain": r.uniform(0, 2, n),
        "dist": np.where(r.random(n) < 0.5, 0.0, r.uniform(-2, 2, n)),
    }
    d["detail"][:n // 4] = np.round(d["detail"][:n // 4])   # integer detail: no remainder
    return {k: np.asarray(v, dtype=np.float32) for k, v in d.items()}


_NOISE_SOCKETS = {"Vector": "v", "W": "w", "Scale": "scale", "Detail": "detail",
                  "Roughness": "rough", "Lacunarity": "lac", "Offset": "offset",
                  "Gain": "gain", "Distortion": "dist"}


def test_noise_texture() -> None:
    """Noise texture: 1D-4D, every type, normalize on/off (FBM), Fac and Color, with
    per-pixel detail (integer and fractional), roughness, lacunarity, offset, gain and
    distortion.  Tolerance rtol 1e-5, atol 1e-5 for all but 2% of the values and 3e-3
    for every value: the arithmetic is Cycles' own, with its fused multiply-adds, and
    most pixels are bit-identical; but where octave k scales coordinates by
    lacunarity^k ~ 1e4 (the Color output adds offsets of 100-200 first), a one-ulp
    difference from a contraction the compiler chose differently moves the sample
    point visibly (measured: 8 of 12288 values beyond 1e-5, the worst 1.3e-3)."""
    from lightspeed.compiler.nodelib.textures_noise import NOISE_TYPES
    n = 256
    inp = _noise_inputs(n, 6)
    cases, keys = [], []
    for dims in (1, 2, 3, 4):
        for nt in NOISE_TYPES:
            for norm in ((False, True) if nt == "FBM" else (False,)):
                for out in ("Fac", "Color"):
                    keys.append((dims, nt, norm, out))
                    cases.append(lambda g, dims=dims, nt=nt, norm=norm, out=out: g.out(g.node(
                        "ShaderNodeTexNoise", noise_dimensions=f"{dims}D", noise_type=nt,
                        normalize=norm,
                        inputs={s: g.inp(a) for s, a in _NOISE_SOCKETS.items()}), out))
    px = render_values(inp, cases)
    args = [inp[a] for a in _NOISE_SOCKETS.values()]
    for k, (dims, nt, norm, out) in enumerate(keys):
        fac, color = lib("tex_noise")(*args, ci(dims), ci(NOISE_TYPES[nt]), ci(int(norm)))
        got, ref = (px[k, :, 0], fac) if out == "Fac" else (px[k], color)
        check("tex_noise", got, ref, rtol=1e-5, atol=1e-5, frac=0.02, hard=3e-3)


def test_noise_large_coordinates_and_white_noise() -> None:
    """Perlin noise far from the origin (Cycles wraps coordinates every 1e5) and White
    Noise 1D-4D (pure hashes of the float bits: exact).  Large coordinates lose float
    precision in the fractional part identically, so the tolerance stays 1e-5."""
    r = rng(7)
    n = 256
    v = r.uniform(-3e5, 3e5, (n, 3)).astype(np.float32)
    v[:64] = np.round(v[:64] * 4) / 4
    w = r.uniform(-3e5, 3e5, n).astype(np.float32)
    vs = r.uniform(-5, 5, (n, 3)).astype(np.float32)
    vs[:32] = np.round(vs[:32])
    vs[32:40] = 0
    ws = r.uniform(-5, 5, n).astype(np.float32)
    inputs = {"v": v, "w": w, "vs": vs, "ws": ws}
    cases, keys = [], []
    for dims in (1, 2, 3, 4):
        keys.append(("noise", dims, "Fac"))
        cases.append(lambda g, dims=dims: g.out(g.node(
            "ShaderNodeTexNoise", noise_dimensions=f"{dims}D", noise_type="FBM",
            inputs={"Vector": g.inp("v"), "W": g.inp("w"), "Scale": 1.0, "Detail": 0.0}),
            "Fac"))
        for out in ("Value", "Color"):
            keys.append(("white", dims, out))
            cases.append(lambda g, dims=dims, out=out: g.out(g.node(
                "ShaderNodeTexWhiteNoise", noise_dimensions=f"{dims}D",
                inputs={"Vector": g.inp("vs"), "W": g.inp("ws")}), out))
    px = render_values(inputs, cases)
    one = np.ones(1, np.float32)
    for k, (kind, dims, out) in enumerate(keys):
        if kind == "noise":
            fac, _ = lib("tex_noise")(v, w, one, 0 * one, 0.5 * one, 2 * one, 0 * one, one,
                                      0 * one, ci(dims), ci(3), ci(1))
            check("tex_noise (large coordinates)", px[k, :, 0], fac, rtol=1e-5, atol=1e-5)
        else:
            value, color = lib("tex_white_noise")(vs, ws, ci(dims))
            if out == "Value":
                check("tex_white_noise", px[k, :, 0], value, rtol=0, atol=0)
            else:
                check("tex_white_noise", px[k], color, rtol=0, atol=0)


# --------------------------------------------------------------------------- basic textures
def test_checker_gradient_magic_wave() -> None:
    """Checker, Gradient (every type), Magic (depth 0-10) and Wave (bands/rings, every
    direction and profile, with distortion).  Tolerances: checker and gradient exact up to
    2 ulps (rtol 1e-6, atol 1e-6); magic rtol 1e-4 (iterated sin/cos: an ulp of sinf
    grows like distortion^depth, measured below); wave rtol 1e-5 (its fBm distortion is
    the Noise texture's, see test_noise_texture)."""
    from lightspeed.compiler.nodelib.textures_basic import (GRADIENT_TYPES, WAVE_BANDS_DIRECTIONS,
                                                            WAVE_PROFILES, WAVE_RINGS_DIRECTIONS,
                                                            WAVE_TYPES)
    r = rng(8)
    n = 256
    v = r.uniform(-1.5, 1.5, (n, 3)).astype(np.float32)
    v[:24] = np.round(v[:24] * 4) / 4        # cell boundaries of the checker
    v[24:32] = v[24:32] / np.linalg.norm(v[24:32], axis=1, keepdims=True)  # unit sphere
    c1 = r.uniform(0, 1, (n, 3)).astype(np.float32)
    c2 = r.uniform(0, 1, (n, 3)).astype(np.float32)
    s = r.uniform(0.5, 5, n).astype(np.float32)
    s[:24] = np.round(s[:24])
    dist = r.uniform(-2, 2, n).astype(np.float32)
    dist[:16] = 0
    det = r.uniform(0, 6, n).astype(np.float32)
    dsc = r.uniform(0.2, 3, n).astype(np.float32)
    drough = r.uniform(0, 1, n).astype(np.float32)
    phase = r.uniform(-3, 3, n).astype(np.float32)
    inputs = {"v": v, "c1": c1, "c2": c2, "s": s, "dist": dist, "det": det, "dsc": dsc,
              "drough": drough, "phase": phase, "sm": s / 3}
    cases, keys = [], []
    for out in ("Color", "Fac"):
        keys.append(("checker", None, out))
        cases.append(lambda g, out=out: g.out(g.node(
            "ShaderNodeTexChecker", inputs={"Vector": g.inp("v"), "Color1": g.inp("c1"),
                                            "Color2": g.inp("c2"), "Scale": g.inp("s")}), out))
    for gt in GRADIENT_TYPES:
        keys.append(("gradient", gt, "Fac"))
        cases.append(lambda g, gt=gt: g.out(g.node(
            "ShaderNodeTexGradient", gradient_type=gt, inputs={"Vector": g.inp("v")}), "Fac"))
    for depth in range(11):
        for out in ("Color", "Fac"):
            keys.append(("magic", depth, out))
            cases.append(lambda g, depth=depth, out=out: g.out(g.node(
                "ShaderNodeTexMagic", turbulence_depth=depth,
                inputs={"Vector": g.inp("v"), "Scale": g.inp("sm"),
                        "Distortion": g.inp("dist")}), out))
    for wt in WAVE_TYPES:
        dirs = WAVE_BANDS_DIRECTIONS if wt == "BANDS" else WAVE_RINGS_DIRECTIONS
        for dn in dirs:
            for prof in WAVE_PROFILES:
                keys.append(("wave", (wt, dn, prof), "Fac"))
                props = {"wave_type": wt, "wave_profile": prof,
                         ("bands_direction" if wt == "BANDS" else "rings_direction"): dn}
                cases.append(lambda g, props=props: g.out(g.node(
                    "ShaderNodeTexWave", inputs={
                        "Vector": g.inp("v"), "Scale": g.inp("s"), "Distortion": g.inp("dist"),
                        "Detail": g.inp("det"), "Detail Scale": g.inp("dsc"),
                        "Detail Roughness": g.inp("drough"), "Phase Offset": g.inp("phase")},
                    **props), "Fac"))
    px = render_values(inputs, cases)
    for k, (kind, mode, out) in enumerate(keys):
        if kind == "checker":
            color, fac = lib("tex_checker")(v, c1, c2, s)
            got, ref = (px[k], color) if out == "Color" else (px[k, :, 0], fac)
            check("tex_checker", got, ref, rtol=1e-6, atol=1e-6)
        elif kind == "gradient":
            _, fac = lib("tex_gradient")(v, ci(GRADIENT_TYPES[mode]))
            check("tex_gradient", px[k, :, 0], fac, rtol=1e-6, atol=1e-6)
        elif kind == "magic":
            color, fac = lib("tex_magic")(v, s / 3, dist, ci(mode))
            got, ref = (px[k], color) if out == "Color" else (px[k, :, 0], fac)
            check("tex_magic", got, ref, rtol=1e-4, atol=1e-4)
        else:
            wt, dn, prof = mode
            dirs = WAVE_BANDS_DIRECTIONS if wt == "BANDS" else WAVE_RINGS_DIRECTIONS
            _, fac = lib("tex_wave")(v, s, dist, det, dsc, drough, phase, ci(WAVE_TYPES[wt]),
                                     ci(dirs[dn]), ci(WAVE_PROFILES[prof]))
            check("tex_wave", px[k, :, 0], fac, rtol=1e-5, atol=1e-5)


# --------------------------------------------------------------------------- voronoi
_VORONOI_SOCKETS = {"Vector": "v", "W": "w", "Scale": "scale", "Detail": "detail",
                    "Roughness": "rough", "Lacunarity": "lac", "Smoothness": "smooth",
                    "Exponent": "expo", "Randomness": "rnd"}


def test_voronoi_texture() -> None:
    """Voronoi: 1D-4D, every feature (F1, F2, Smooth F1, Distance to Edge, N-Sphere Radius),
    every metric, normalize on/off, fractal detail 0-2.5, every output.  Cells and colours
    come from exact hashes; distances agree to float32 rounding.  Tolerance rtol 1e-5,
    atol 1e-5 for all but 1% of values (a pixel whose two nearest points are within an
    ulp of each other can pick the other cell), every value within 2e-3 of Cycles except
    in that 1%."""
    from lightspeed.compiler.nodelib.voronoi import VORONOI_FEATURES, VORONOI_METRICS
    r = rng(9)
    n = 128
    inp = {"v": r.uniform(-2, 2, (n, 3)), "w": r.uniform(-2, 2, n),
           "scale": r.uniform(0.5, 4, n), "detail": r.uniform(0, 2.5, n),
           "rough": r.uniform(0, 1, n), "lac": r.uniform(1.2, 3, n),
           "smooth": r.uniform(0, 1, n), "expo": r.uniform(0.3, 3, n),
           "rnd": r.uniform(0, 1, n)}
    inp = {k: np.asarray(v, dtype=np.float32) for k, v in inp.items()}
    inp["detail"][:32] = 0              # single octave
    inp["detail"][32:48] = np.round(inp["detail"][32:48])
    inp["smooth"][:8] = 0               # smooth F1 falls back to F1
    inp["rnd"][8:16] = 1
    combos = []
    for dims in (1, 2, 3, 4):
        for feat in VORONOI_FEATURES:
            metrics = (VORONOI_METRICS if feat in ("F1", "F2", "SMOOTH_F1") and dims > 1
                       else ["EUCLIDEAN"])
            for met in metrics:
                for norm in ((False, True) if feat != "N_SPHERE_RADIUS" else (False,)):
                    if feat == "DISTANCE_TO_EDGE":
                        outs = ["Distance"]
                    elif feat == "N_SPHERE_RADIUS":
                        outs = ["Radius"]
                    else:
                        outs = ["Distance", "Color"] + (["Position"] if dims > 1 else []) + (
                            ["W"] if dims in (1, 4) else [])
                    combos.append((dims, feat, met, norm, outs))
    cases, keys = [], []
    for dims, feat, met, norm, outs in combos:
        for out in outs:
            keys.append((dims, feat, met, norm, out))
            cases.append(lambda g, dims=dims, feat=feat, met=met, norm=norm, out=out: g.out(
                g.node("ShaderNodeTexVoronoi", voronoi_dimensions=f"{dims}D", feature=feat,
                       distance=met, normalize=norm,
                       inputs={s: g.inp(a) for s, a in _VORONOI_SOCKETS.items()}), out))
    px = render_values(inp, cases)
    args = [inp[a] for a in _VORONOI_SOCKETS.values()]
    cache = {}
    names = ["Distance", "Color", "Position", "W", "Radius"]
    for k, (dims, feat, met, norm, out) in enumerate(keys):
        key = (dims, feat, met, norm)
        if key not in cache:
            cache[key] = lib("tex_voronoi")(*args, ci(dims), ci(VORONOI_FEATURES[feat]),
                                            ci(VORONOI_METRICS[met]), ci(int(norm)))
        ref = cache[key][names.index(out)]
        got = px[k] if ref.ndim == 2 else px[k, :, 0]
        check("tex_voronoi", got, ref, rtol=1e-5, atol=1e-5, frac=0.01)


# --------------------------------------------------------------------------- ramp and curves
def _fill_ramp(ramp, r: np.random.Generator, k: int) -> None:
    pos = np.sort(r.uniform(0.05, 0.95, k))
    pos[2] = pos[1]                      # two stops at the same position
    while len(ramp.elements) < k:
        ramp.elements.new(0.5)
    for e, p in zip(ramp.elements, pos):
        e.position = float(p)
    for e in ramp.elements:
        e.color = tuple(float(c) for c in r.uniform(0, 1, 4))


def _ramp_data(ramp) -> tuple[np.ndarray, np.ndarray]:
    """What the frontend reads from a ColorRamp: sorted positions and RGBA colours."""
    els = list(ramp.elements)
    return (np.array([e.position for e in els], np.float32),
            np.array([tuple(e.color) for e in els], np.float32))


def test_color_ramp() -> None:
    """Color Ramp: RGB with CONSTANT/LINEAR/EASE/B_SPLINE/CARDINAL, HSV and HSL with every
    hue interpolation; Color and Alpha.  The colour band is evaluated by our port of
    Blender's BKE_colorband_evaluate (bit-identical to ColorRamp.evaluate, also checked
    here) into Cycles' 257-entry table.  Tolerance rtol 1e-6, atol 1e-6."""
    from lightspeed.compiler.nodelib.ramp import (COLOR_MODES, HUE_INTERPOLATIONS,
                                                  INTERPOLATIONS, colorband_evaluate,
                                                  colorband_table, rgb_ramp)
    r = rng(10)
    n = 256
    fac = r.uniform(-0.2, 1.2, n).astype(np.float32)
    fac[:16] = np.linspace(0, 1, 16)
    modes = [("RGB", ip, "NEAR") for ip in INTERPOLATIONS] + [
        (cm, "LINEAR", hue) for cm in COLOR_MODES[1:] for hue in HUE_INTERPOLATIONS]
    cases, keys, funcs = [], [], {}
    for cm, ip, hue in modes:
        for out in ("Color", "Alpha"):
            keys.append(((cm, ip, hue), out))

            def build(g, cm=cm, ip=ip, hue=hue, out=out):
                nd = g.node("ShaderNodeValToRGB", inputs={"Fac": g.inp("fac")})
                ramp = nd.color_ramp
                _fill_ramp(ramp, np.random.default_rng(11), 5)
                ramp.color_mode, ramp.interpolation, ramp.hue_interpolation = cm, ip, hue
                p, c = _ramp_data(ramp)
                xs = np.linspace(-0.1, 1.1, 121, dtype=np.float32)
                ref = np.array([ramp.evaluate(float(x)) for x in xs], np.float32)
                check("colorband_evaluate vs ColorRamp.evaluate",
                      colorband_evaluate(p, c, xs, ip, cm, hue), ref, rtol=1e-6, atol=1e-6)
                funcs[(cm, ip, hue)] = rgb_ramp(colorband_table(p, c, ip, cm, hue),
                                                interpolate=(ip != "CONSTANT"))
                return g.out(nd, out)
            cases.append(build)
    px = render_values({"fac": fac}, cases)
    for k, (mode, out) in enumerate(keys):
        color, alpha = funcs[mode].numpy(fac)
        got, ref = (px[k], color) if out == "Color" else (px[k, :, 0], alpha)
        check("rgb_ramp", got, ref, rtol=1e-6, atol=1e-6)


def _fill_curve(curve, r: np.random.Generator, lo: float, hi: float) -> None:
    k = int(r.integers(3, 6))
    xs = np.sort(r.uniform(lo, hi, k))
    ys = r.uniform(lo, hi, k)
    while len(curve.points) < k:
        curve.points.new(0.5, 0.5)
    for p, x, y, h in zip(curve.points, xs, ys, r.choice(["AUTO", "AUTO_CLAMPED", "VECTOR"], k)):
        p.location = (float(x), float(y))
        p.handle_type = str(h)


def mapping_data(mapping):
    """What the frontend exports from a CurveMapping."""
    from lightspeed.compiler.nodelib.curves import CurveData, CurveMappingData
    curves = tuple(CurveData(tuple(tuple(p.location) for p in c.points),
                             tuple(p.handle_type for p in c.points)) for c in mapping.curves)
    return CurveMappingData(curves, mapping.clip_min_x, mapping.clip_max_x, mapping.extend)


def test_curves() -> None:
    """RGB Curves, Vector Curves and Float Curve with random points and mixed AUTO /
    AUTO_CLAMPED / VECTOR handles, both extend modes, inputs beyond the curves' range.
    Our port of Blender's curve table agrees with CurveMapping.evaluate to 5e-7 (checked
    in test_curve_evaluation_matches_blender); through Cycles' table the tolerance is
    rtol 1e-5, atol 1e-5 (extrapolated slopes multiply the float32 error of the table)."""
    from lightspeed.compiler.nodelib.curves import float_curve, rgb_curves, vector_curves
    r = rng(12)
    n = 256
    col = r.uniform(-0.3, 1.3, (n, 3)).astype(np.float32)
    vv = r.uniform(-1.3, 1.3, (n, 3)).astype(np.float32)
    fac = r.uniform(0, 1, n).astype(np.float32)
    fac[:64] = 1
    cases, keys, funcs = [], [], {}
    for kind in ("rgb", "vector", "float"):
        for extend in ("HORIZONTAL", "EXTRAPOLATED"):
            keys.append((kind, extend))

            def build(g, kind=kind, extend=extend):
                cr = np.random.default_rng(13)
                if kind == "rgb":
                    nd = g.node("ShaderNodeRGBCurve", inputs={"Fac": g.inp("fac"),
                                                              "Color": g.inp("col")})
                    lo, hi = 0.0, 1.0
                elif kind == "vector":
                    nd = g.node("ShaderNodeVectorCurve", inputs={"Fac": g.inp("fac"),
                                                                 "Vector": g.inp("vv")})
                    lo, hi = -1.0, 1.0
                else:
                    nd = g.node("ShaderNodeFloatCurve", inputs={"Factor": g.inp("fac"),
                                                                "Value": g.inp("x")})
                    lo, hi = 0.0, 1.0
                m = nd.mapping
                m.use_clip = False
                for c in m.curves:
                    _fill_curve(c, cr, lo, hi)
                m.extend = extend
                m.update()
                make = {"rgb": rgb_curves, "vector": vector_curves, "float": float_curve}[kind]
                funcs[(kind, extend)] = make(mapping_data(m))
                return g.out(nd, 0)
            cases.append(build)
    px = render_values({"fac": fac, "col": col, "vv": vv, "x": col[:, 0]}, cases)
    for k, (kind, extend) in enumerate(keys):
        f = funcs[(kind, extend)]
        if kind == "float":
            check("float_curve", px[k, :, 0], f.numpy(fac, col[:, 0])[0], rtol=1e-5, atol=1e-5)
        else:
            ref = f.numpy(fac, col if kind == "rgb" else vv)[0]
            check(f"{kind}_curves", px[k], ref, rtol=1e-5, atol=1e-5)


def test_curve_evaluation_matches_blender() -> None:
    """Our curve table against CurveMapping.evaluate itself (no render): random curves,
    every handle type, both extend modes, two clip ranges.  Tolerance 1e-6 (measured
    4.8e-7: Blender's forward differencing in float32 reproduced step by step)."""
    from lightspeed.compiler.nodelib.curves import CurveData, curvemap_evaluate, curvemap_table
    nt = bpy.data.node_groups.new("curve_check", "ShaderNodeTree")
    m = nt.nodes.new("ShaderNodeFloatCurve").mapping
    cu = m.curves[0]
    r = rng(14)
    xq = np.linspace(-1, 2, 301).astype(np.float32)
    for trial in range(24):
        k = int(r.integers(2, 7))
        xs = np.sort(r.uniform(-0.3, 1.3, k))
        ys = r.uniform(-0.5, 1.5, k)
        hs = r.choice(["AUTO", "AUTO_CLAMPED", "VECTOR"], k) if trial >= 6 else ["AUTO"] * k
        while len(cu.points) > 2:
            cu.points.remove(cu.points[1])
        while len(cu.points) < k:
            cu.points.new(0.5, 0.5)
        m.use_clip = False
        for p, x, y, h in zip(cu.points, xs, ys, hs):
            p.location = (float(x), float(y))
            p.handle_type = str(h)
        m.extend = "EXTRAPOLATED" if trial % 2 else "HORIZONTAL"
        m.clip_min_x, m.clip_max_x = (0.0, 1.0) if trial % 3 else (-0.5, 1.2)
        m.update()
        table = curvemap_table(CurveData(tuple(tuple(p.location) for p in cu.points),
                                         tuple(p.handle_type for p in cu.points)),
                               m.clip_min_x, m.clip_max_x, m.extend)
        ref = np.array([m.evaluate(cu, float(x)) for x in xq], np.float32)
        check("curvemap_evaluate vs CurveMapping.evaluate", curvemap_evaluate(table, xq), ref,
              rtol=1e-6, atol=1e-6)
    bpy.data.node_groups.remove(nt)


# --------------------------------------------------------------------------- vectors
def test_mapping_and_xyz() -> None:
    """Mapping (POINT, TEXTURE, VECTOR, NORMAL) with per-pixel location, Euler rotation
    and scale (zeros included: safe division), Separate/Combine XYZ.  Tolerance rtol 1e-5,
    atol 1e-5: sums of products of sinf/cosf of the Euler angles cancel (measured 7e-6
    on one of 1024 values, 1e-7 typically)."""
    from lightspeed.compiler.nodelib.mapping import MAPPING_TYPES
    r = rng(15)
    n = 256
    v = r.uniform(-3, 3, (n, 3)).astype(np.float32)
    loc = r.uniform(-2, 2, (n, 3)).astype(np.float32)
    rot = r.uniform(-4, 4, (n, 3)).astype(np.float32)
    sc = r.uniform(-2, 2, (n, 3)).astype(np.float32)
    sc[:16, 1] = 0
    inputs = {"v": v, "loc": loc, "rot": rot, "sc": sc, "x": v[:, 0], "y": v[:, 1],
              "z": v[:, 2]}
    cases, keys = [], []
    for vt in MAPPING_TYPES:
        keys.append(("mapping", vt))
        cases.append(lambda g, vt=vt: g.out(g.node(
            "ShaderNodeMapping", vector_type=vt,
            inputs={"Vector": g.inp("v"), "Location": g.inp("loc"), "Rotation": g.inp("rot"),
                    "Scale": g.inp("sc")})))
    for comp in ("X", "Y", "Z"):
        keys.append(("separate", comp))
        cases.append(lambda g, comp=comp: g.out(g.node(
            "ShaderNodeSeparateXYZ", inputs={"Vector": g.inp("v")}), comp))
    keys.append(("combine", None))
    cases.append(lambda g: g.out(g.node(
        "ShaderNodeCombineXYZ", inputs={"X": g.inp("x"), "Y": g.inp("y"), "Z": g.inp("z")})))
    px = render_values(inputs, cases)
    for k, (kind, mode) in enumerate(keys):
        if kind == "mapping":
            ref = lib("mapping")(v, loc, rot, sc, ci(MAPPING_TYPES[mode]))[0]
            check("mapping", px[k], ref, rtol=1e-5, atol=1e-5)
        elif kind == "separate":
            ref = lib("separate_xyz")(v)["XYZ".index(mode)]
            check("separate_xyz", px[k, :, 0], ref, rtol=0, atol=0)
        else:
            check("combine_xyz", px[k], lib("combine_xyz")(v[:, 0], v[:, 1], v[:, 2])[0],
                  rtol=0, atol=0)


def _hemisphere(r: np.random.Generator, n: int, min_z: float) -> np.ndarray:
    d = r.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 2] = np.abs(d[:, 2])
    d = d[d[:, 2] >= min_z]
    while d.shape[0] < n:
        d = np.concatenate([d, _hemisphere(r, n, min_z)])
    return d[:n].astype(np.float32)


@pytest.mark.parametrize("back", [False, True])
def test_fresnel_and_layer_weight(back: bool) -> None:
    """Fresnel and Layer Weight (Fresnel, Facing) for per-pixel IOR / blend and normals.
    The camera is orthographic along -z, so I = (0, 0, 1) at every pixel; the plane shows
    its front, or its back (Cycles' backfacing flag inverts the IOR).  Tolerance rtol 1e-5,
    atol 1e-6 (powf in Facing)."""
    r = rng(16)
    n = 256
    nrm = _hemisphere(r, n, 0.02)
    ior = r.uniform(0.5, 3, n).astype(np.float32)
    ior[:8] = 1.0
    blend = r.uniform(0, 1, n).astype(np.float32)
    blend[:8] = 0.5
    blend[8:16] = 0.0
    inputs = {"nrm": nrm, "ior": ior, "blend": blend}
    cases = [
        lambda g: g.out(g.node("ShaderNodeFresnel", inputs={"IOR": g.inp("ior"),
                                                            "Normal": g.inp("nrm")})),
        lambda g: g.out(g.node("ShaderNodeLayerWeight", inputs={"Blend": g.inp("blend"),
                                                                "Normal": g.inp("nrm")}),
                        "Fresnel"),
        lambda g: g.out(g.node("ShaderNodeLayerWeight", inputs={"Blend": g.inp("blend"),
                                                                "Normal": g.inp("nrm")}),
                        "Facing"),
    ]
    px = render_values(inputs, cases, back_faces=back)
    I = np.array([[0, 0, 1]], np.float32)
    bf = np.float32([1.0 if back else 0.0])
    check("fresnel", px[0, :, 0], lib("fresnel")(ior, nrm, I, bf)[0], rtol=1e-5, atol=1e-6)
    fres, facing = lib("layer_weight")(blend, nrm, I, bf)
    check("layer_weight", px[1, :, 0], fres, rtol=1e-5, atol=1e-6)
    check("layer_weight", px[2, :, 0], facing, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("back", [False, True])
def test_normal_map(back: bool) -> None:
    """Normal Map in every space.  The plane (z = 0, flat shaded, identity transform) has
    its UV map rotated by 0.6 rad, so the tangent is (cos, sin, 0); seen from the front
    the geometric normal is +z and the tangent sign +1; seen from the back (clockwise
    quads) the un-flipped geometric normal is -z, the sign -1, and Cycles flips the result
    to face the viewer.  Colours are random: many perturbed normals tilt far from the view direction
    (Cycles 5.0 does not apply its reflection fix here).  Tolerance rtol 1e-5, atol
    2e-6."""
    from lightspeed.compiler.nodelib.normal import NORMAL_MAP_SPACES
    r = rng(17)
    n = 256
    col = r.uniform(0, 1, (n, 3)).astype(np.float32)
    col[:32, 2] = r.uniform(0.8, 1, 32)   # mild perturbations: no reflection fix
    st = r.uniform(0, 1.5, n).astype(np.float32)
    st[:16] = 1.0
    ang = 0.6
    inputs = {"col": col, "st": st}
    cases = []
    for space in NORMAL_MAP_SPACES:
        cases.append(lambda g, space=space: g.out(g.node(
            "ShaderNodeNormalMap", space=space, uv_map="UVMap",
            inputs={"Color": g.inp("col"), "Strength": g.inp("st")})))
    px = render_values(inputs, cases, uv_angle=ang, back_faces=back)
    z = np.array([[0, 0, 1]], np.float32)     # sd->N: faces the viewer either way
    ng = -z if back else z                    # un-flipped geometric normal
    T = np.array([[math.cos(ang), math.sin(ang), 0]], np.float32)
    eye = np.eye(3, dtype=np.float32)
    sign = np.float32([-1.0 if back else 1.0])
    bf = np.float32([1.0 if back else 0.0])
    for k, space in enumerate(NORMAL_MAP_SPACES):
        ref = lib("normal_map")(col, st, T, sign, ng, z, bf, eye[0:1], eye[1:2], eye[2:3],
                                ci(NORMAL_MAP_SPACES[space]))[0]
        check("normal_map", px[k], ref, rtol=1e-5, atol=2e-6)


def _bump_height(g: Graph):
    """h(P) = sin(3x) cos(2y) + 0.5 x y from the Geometry node's Position."""
    geo = g.node("ShaderNodeNewGeometry")
    sep = g.node("ShaderNodeSeparateXYZ", inputs={"Vector": g.out(geo, "Position")})
    x, y = g.out(sep, "X"), g.out(sep, "Y")
    m = lambda op, a, b: g.out(g.node("ShaderNodeMath", operation=op,  # noqa: E731
                                      inputs={0: a, 1: b}), 0)
    sa = g.out(g.node("ShaderNodeMath", operation="SINE", inputs={0: m("MULTIPLY", x, 3.0)}), 0)
    cb = g.out(g.node("ShaderNodeMath", operation="COSINE", inputs={0: m("MULTIPLY", y, 2.0)}), 0)
    return m("ADD", m("MULTIPLY", sa, cb), m("MULTIPLY", m("MULTIPLY", x, y), 0.5))


def _bump_height_np(p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    f = np.float32
    return (np.sin(x * f(3)) * np.cos(y * f(2)) + (x * y) * f(0.5)).astype(np.float32)


def test_bump() -> None:
    """Bump with a procedural height of the position, per-pixel strength and distance,
    invert on/off, Filter Width 0.1 and 0.5.  The reference evaluates the height at P and
    at P + bump_offsets(Ng, dP, filter_width) (dP = the pixel size for the orthographic
    camera), as the frontend must.  Filter Width is a constant in Cycles (a linked
    socket is ignored).  Tolerance atol 2e-4: each pixel's sample lies within 0.005 pixel
    of its centre (the Box filter's smallest width), which moves P (measured ~5e-5)."""
    r = rng(19)
    n = 256
    s = 0.02
    dist = r.uniform(-1, 1, n).astype(np.float32)
    st = r.uniform(0, 1.2, n).astype(np.float32)
    st[:64] = 1
    cases, keys = [], []
    for fw in (0.1, 0.5):
        for inv in (False, True):
            keys.append((fw, inv))
            cases.append(lambda g, fw=fw, inv=inv: g.out(g.node(
                "ShaderNodeBump", invert=inv,
                inputs={"Strength": g.inp("st"), "Distance": g.inp("dist"), "Filter Width": fw,
                        "Height": _bump_height(g)})))
    res = render_cases({"dist": dist, "st": st}, cases, pixel_size=s)
    z = np.array([[0, 0, 1]], np.float32)
    for k, (fw, inv) in enumerate(keys):
        p = res.positions[k].astype(np.float32)
        dx, dy = lib("bump_offsets")(z, np.float32([s]), np.float32([fw]))
        ref = lib("bump")(st, dist, _bump_height_np(p), _bump_height_np(p + dx),
                          _bump_height_np(p + dy), dx, dy, z, ci(int(inv)))[0]
        check("bump", res.pixels[k], ref, rtol=0, atol=2e-4)


# --------------------------------------------------------------------------- frontend index
def test_index_enums_cover_blender() -> None:
    """The enum maps of nodelib.index list exactly the identifiers bpy 5.0 offers, so the
    frontend can translate every setting (no render)."""
    from lightspeed.compiler.nodelib.index import BLENDER_NODES
    nt = bpy.data.node_groups.new("enum_check", "ShaderNodeTree")
    try:
        for idname, entry in BLENDER_NODES.items():
            node = nt.nodes.new(idname)
            for prop, enum in entry.settings.values():
                if enum is None or prop.startswith("bands_direction"):
                    continue
                rna = node.bl_rna.properties[prop]
                if rna.type == "BOOLEAN":
                    continue
                have = {e.identifier for e in rna.enum_items}
                assert have == set(enum), f"{idname}.{prop}: {sorted(have ^ set(enum))}"
        wave = nt.nodes.new("ShaderNodeTexWave")
        entry = BLENDER_NODES["ShaderNodeTexWave"].settings["direction"][1]
        for prop, key in (("bands_direction", "BANDS"), ("rings_direction", "RINGS")):
            have = {e.identifier for e in wave.bl_rna.properties[prop].enum_items}
            assert have == set(entry[key])
    finally:
        bpy.data.node_groups.remove(nt)
