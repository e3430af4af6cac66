"""Every LibFunc's GLSL twin, run as a compute shader, against its numpy definition.

Random inputs are drawn from each LibFunc's ``ranges`` (default [-10, 10]) plus a share of
special values (0, +-1, small integers) that exercise the safe-op branches; every value
of every int setting is run.  Tolerance: rtol 1e-4, atol 1e-5 (GLSL's transcendental
functions are not correctly rounded), with the exceptions listed in ``_LOOSE``.
"""

from __future__ import annotations

import itertools
import zlib

import numpy as np
import pytest

from lightspeed.compiler.nodelib import LIBRARY, LibFunc, glsl_source, load_all
from tests.support.nodelib_examples import register_table_examples

load_all()


register_table_examples()

WIDTH = {"float": 1, "int": 1, "bool": 1, "vec2": 2, "vec3": 3, "color": 3, "vec4": 4}
GLSL_TYPE = {"float": "float", "int": "int", "bool": "bool", "vec2": "vec2", "vec3": "vec3",
             "color": "vec3", "vec4": "vec4"}
SETTING_TYPES = ("int", "bool")
N = 2048
# Rows per LibFunc where numpy is slow (smooth F1 visits 5^4 cells per octave in 4D).
_ROWS = {"tex_voronoi": 384}
RTOL, ATOL = 1e-4, 1e-5

# (LibFunc name, setting name, setting value) -> (rtol, atol, allowed fraction of outliers, why)
_LOOSE: dict[tuple[str, str, int], tuple[float, float, float, str]] = {}
# LibFunc name -> the same, for every setting.  Procedural textures floor() their
# coordinates: where GLSL contracts a*b+c into an FMA and numpy does not, a coordinate
# can land on the other side of a cell boundary (a handful of rows in 10^4).
_LOOSE_FUNC: dict[str, tuple[float, float, float, str]] = {
    "tex_noise": (1e-4, 1e-5, 0.01, "octaves amplify ulps (FMA): coordinates x lac^k"),
    # Magic iterates sin/cos of its own output: an error grows like distortion^depth, and
    # llvmpipe's sin/cos are not correctly rounded.
    "tex_magic": (1e-3, 1e-4, 0.01, "iterated sin/cos amplify ulps"),
}


def _loose(func: str, setting: str, value: int, rtol: float, atol: float, frac: float,
           why: str) -> None:
    _LOOSE[(func, setting, value)] = (rtol, atol, frac, why)


def _math_code(name: str) -> int:
    from lightspeed.compiler.nodelib.math import MATH_OPS
    return MATH_OPS[name]


def _vmath_code(name: str) -> int:
    from lightspeed.compiler.nodelib.vector_math import VECTOR_MATH_OPS
    return VECTOR_MATH_OPS[name]


# tan near its poles is ill-conditioned: 1 ulp of argument is a large relative change.
_loose("math", "op", _math_code("TANGENT"), 1e-3, 1e-4, 0.01, "tan near its poles")
_loose("vector_math", "op", _vmath_code("TANGENT"), 1e-3, 1e-4, 0.01, "tan near its poles")
# MODULO: GLSL has no fmod; a - b*trunc(a/b) can be off by b when a/b rounds to an integer.
_loose("math", "op", _math_code("MODULO"), 1e-4, 1e-4, 0.002, "fmod emulated in GLSL")
_loose("vector_math", "op", _vmath_code("MODULO"), 1e-4, 1e-4, 0.002, "fmod emulated")


def make_kernel(func: LibFunc) -> str:
    """A compute shader that evaluates ``func`` element-wise over packed float buffers."""
    lines = ["#version 430", "layout(local_size_x = 256) in;",
             "layout(std430, binding = 0) readonly buffer Inp { float inp[]; };",
             "layout(std430, binding = 1) writeonly buffer Outp { float outp[]; };",
             "uniform uint n;"]
    for pname, ptype in func.params:
        if ptype in SETTING_TYPES:
            lines.append(f"uniform int s_{pname};")
    lines.append(glsl_source([func.name]))
    body = ["void main() {", "  uint i = gl_GlobalInvocationID.x;", "  if (i >= n) return;"]
    off = 0
    args = []
    for k, (pname, ptype) in enumerate(func.params):
        if ptype in SETTING_TYPES:
            args.append(f"s_{pname}" if ptype == "int" else f"(s_{pname} != 0)")
            continue
        w = WIDTH[ptype]
        comps = ", ".join(f"inp[n * {off}u + {w}u * i + {c}u]" for c in range(w))
        body.append(f"  {GLSL_TYPE[ptype]} p{k} = {GLSL_TYPE[ptype]}({comps});")
        args.append(f"p{k}")
        off += w
    ooff = 0
    stores = []
    for k, (oname, otype) in enumerate(func.outputs):
        w = WIDTH[otype]
        body.append(f"  {GLSL_TYPE[otype]} r{k};")
        args.append(f"r{k}")
        if w == 1:
            val = f"float(r{k})"
            stores.append(f"  outp[n * {ooff}u + i] = {val};")
        else:
            for c in range(w):
                stores.append(f"  outp[n * {ooff}u + {w}u * i + {c}u] = r{k}[{c}];")
        ooff += w
    body.append(f"  {func.name}({', '.join(args)});")
    body += stores
    body.append("}")
    return "\n".join(lines + body)


def run_glsl(ctx, func: LibFunc, args: list[np.ndarray], program=None) -> tuple[np.ndarray, ...]:
    """Evaluate ``func`` on the GPU.  ``args`` as for ``func.numpy`` (full N rows)."""
    prog = program or ctx.compute_shader(make_kernel(func))
    n = None
    packed = []
    for (pname, ptype), a in zip(func.params, args):
        if ptype in SETTING_TYPES:
            prog[f"s_{pname}"].value = int(np.asarray(a).reshape(-1)[0])
            continue
        a = np.asarray(a, dtype=np.float32)
        n = a.shape[0] if n is None else n
        packed.append(a.reshape(-1))
    n = n or 1
    data = np.concatenate(packed) if packed else np.zeros(1, np.float32)
    out_w = sum(WIDTH[t] for _, t in func.outputs)
    bin_ = ctx.buffer(data.astype(np.float32).tobytes())
    bout = ctx.buffer(reserve=max(4, 4 * n * out_w))
    bin_.bind_to_storage_buffer(0)
    bout.bind_to_storage_buffer(1)
    prog["n"].value = n
    prog.run(group_x=(n + 255) // 256)
    raw = np.frombuffer(bout.read(), dtype=np.float32)
    bin_.release()
    bout.release()
    outs = []
    off = 0
    for _, otype in func.outputs:
        w = WIDTH[otype]
        chunk = raw[n * off: n * (off + w)]
        outs.append(chunk.copy() if w == 1 else chunk.reshape(n, w).copy())
        off += w
    if program is None:
        prog.release()
    return tuple(outs)


def random_inputs(func: LibFunc, n: int, seed: int) -> dict[str, np.ndarray]:
    """Random non-setting inputs, drawn from ``func.ranges`` with special values mixed in."""
    rng = np.random.default_rng(seed)
    ranges = {name: (lo, hi) for name, lo, hi in func.ranges}
    out = {}
    for pname, ptype in func.params:
        if ptype in SETTING_TYPES:
            continue
        w = WIDTH[ptype]
        lo, hi = ranges.get(pname, (-10.0, 10.0))
        a = rng.uniform(lo, hi, size=(n, w))
        # One element in eight is a special value inside the range.
        specials = np.array([0.0, 1.0, -1.0, 2.0, 0.5, lo, hi, np.round((lo + hi) / 2)])
        specials = specials[(specials >= lo) & (specials <= hi)]
        mask = rng.random((n, w)) < 0.125
        a[mask] = rng.choice(specials, size=mask.sum())
        a = a.astype(np.float32)
        out[pname] = a[:, 0] if w == 1 else a
    return out


def setting_combinations(func: LibFunc) -> list[dict[str, int]]:
    """Every combination of the LibFunc's setting values."""
    names = [p for p, t in func.params if t in SETTING_TYPES]
    values = dict(func.settings)
    for p in names:
        values.setdefault(p, (0, 1))
    return [dict(zip(names, combo)) for combo in itertools.product(*(values[p] for p in names))]


def _funcs() -> list[str]:
    # CPU-only (cache-required) functions have no GLSL twin to compare.
    return sorted(n for n, f in LIBRARY.items() if f.gpu)


def compare(func: LibFunc, got: tuple, ref: tuple, settings: dict[str, int]) -> list[str]:
    """Mismatch descriptions (empty when GLSL agrees with numpy)."""
    rtol, atol, frac = RTOL, ATOL, 0.0
    if func.name in _LOOSE_FUNC:
        rtol, atol, frac, _ = _LOOSE_FUNC[func.name]
    for s, v in settings.items():
        if (func.name, s, v) in _LOOSE:
            rtol, atol, frac, _ = _LOOSE[(func.name, s, v)]
    problems = []
    for (oname, _), g, r in zip(func.outputs, got, ref):
        r = np.broadcast_to(np.asarray(r, dtype=np.float32), g.shape)
        both_nan = np.isnan(g) & np.isnan(r)
        same_inf = np.isinf(g) & np.isinf(r) & (np.sign(g) == np.sign(r))
        with np.errstate(all="ignore"):
            ok = both_nan | same_inf | (np.abs(g - r) <= atol + rtol * np.abs(r))
        if ok.ndim > 1:
            ok = ok.all(axis=-1)
        bad = np.flatnonzero(~ok)
        if bad.size > frac * ok.size:
            i = bad[0]
            problems.append(f"{func.name}{settings} output {oname}: {bad.size}/{ok.size} differ,"
                            f" e.g. row {i}: glsl {g[i]} numpy {r[i]}")
    return problems


@pytest.mark.gl
@pytest.mark.parametrize("name", _funcs())
def test_glsl_matches_numpy(gl_ctx, name: str) -> None:
    """The GLSL twin agrees with the numpy definition on random inputs, every setting."""
    func = LIBRARY[name]
    prog = gl_ctx.compute_shader(make_kernel(func))
    inputs = random_inputs(func, _ROWS.get(name, N), seed=zlib.crc32(name.encode()))
    problems: list[str] = []
    try:
        for settings in setting_combinations(func):
            args = [np.array([settings[p]], dtype=np.int32) if t in SETTING_TYPES
                    else inputs[p] for p, t in func.params]
            ref = func.numpy(*args)
            got = run_glsl(gl_ctx, func, args, program=prog)
            problems += compare(func, got, ref, settings)
    finally:
        prog.release()
    assert not problems, "\n".join(problems[:20])
