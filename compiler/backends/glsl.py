"""GLSL backend: dynamic programs and light programs as GLSL 4.30 compute code.

The backend is a table, :data:`GLSL_OPS`, of op templates (format strings over the
argument expressions, ``{T}`` the result type and the node's attributes; a few entries
are callables); it must compute what :data:`numpy_backend.NUMPY_OPS` computes (the
tests hold it to rtol 1e-4 on llvmpipe).  Constants are inlined as float32 literals so
the GLSL compiler folds them.

Surface and light code are generated separately and combined at load time:

* :func:`generate_glsl` (one material's dynamic program + its channel layout) ->
  :class:`GlslModule` with ``S_<m> prepare_<m>(uint i)`` (everything that does not
  depend on the light, reading cached channels through ``ls_ch(i, k)``),
  ``vec3 shade_<m>(S_<m> s, LightSample ls)`` (one light sample) and
  ``vec3 emission_<m>(S_<m> s)``; material parameters are uniforms
  (:class:`UniformInfo`).
* :func:`generate_light_glsl` (one light program) -> :class:`GlslLightModule` with
  ``LightSample light_<type>(vec3 P, vec3 Ng, vec2 u, int base)`` reading its parameters
  from the light record at ``base`` through ``ls_light(k)``, split as a material is:
  ``light_<type>_prep`` (what does not depend on the sample's numbers ``u``, once per
  point and light) and ``light_<type>_sample`` (the rest, once per light sample).
* :mod:`.glsl_kernel` combines one surface with light modules into the compute kernel
  that loops over lights and light samples; :mod:`.glsl_runner` runs one through
  moderngl (tests and the CPU-side reference; the runtime builds its own pipeline).

This module is the op table and the emitter (:class:`_Emitter`, shared with the kernel's
glossy sampler), the literals and identifiers, and the modules' descriptions.
"""

from __future__ import annotations

import re
from functools import lru_cache
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .. import ir
from ..ir import BOOL, COLOR, FLOAT, INT, STRING, VEC2, VEC3, VEC4, Node, Program
from ..nodelib import LIBRARY
from ..closures import (GLOSSY_ALPHA, GLOSSY_N, GLOSSY_OUTPUTS, GLOSSY_V, LAMBERT, LAMBERT_N,
                        LAMBERT_SHADOW)
from .numpy_backend import (R2_STEP, ROTATION_SALT, has_irradiance, has_mis, light_dependent,
                            light_reads_normal, sample_dependent)

if TYPE_CHECKING:
    from ..passes.split import ChannelLayout

#: GLSL type of each IR type.
GLSL_TYPES: dict[str, str] = {
    FLOAT: "float", INT: "int", BOOL: "bool", STRING: "int",
    VEC2: "vec2", VEC3: "vec3", VEC4: "vec4", COLOR: "vec3",
}

class GlslError(ir.IRError):
    """A program cannot be translated (an op without a GLSL template, a bad output)."""


#: Conversions by (from, to) for the ``cast`` op.
GLSL_CASTS: dict[tuple[str, str], str] = {
    (FLOAT, INT): "int({0})",
    (FLOAT, BOOL): "({0} != 0.0)",
    (INT, FLOAT): "float({0})",
    (INT, BOOL): "({0} != 0)",
    (BOOL, FLOAT): "float({0})",
    (BOOL, INT): "int({0})",
    (FLOAT, FLOAT): "{0}",
    (INT, INT): "{0}",
    (BOOL, BOOL): "{0}",
    (VEC3, COLOR): "{0}",
    (COLOR, VEC3): "{0}",
    **{(FLOAT, t): GLSL_TYPES[t] + "({0})" for t in ir.VECTOR_TYPES},
}

Template = str | Callable[[Node, Sequence[str]], str]

GLSL_OPS: dict[str, Template] = {
    "add": "({0} + {1})",
    "sub": "({0} - {1})",
    "mul": "({0} * {1})",
    "div": "({0} / {1})",
    "neg": "(-{0})",
    "mod": "({0} - {1} * floor({0} / {1}))",
    "fmod": "({0} - {1} * trunc({0} / {1}))",
    "pow": "ls_pow({0}, {1})",
    "min": "min({0}, {1})",
    "max": "max({0}, {1})",
    "abs": "abs({0})",
    "floor": "floor({0})",
    "ceil": "ceil({0})",
    "fract": "({0} - floor({0}))",
    "trunc": "trunc({0})",
    "round": "floor({0} + 0.5)",
    "sign": "sign({0})",
    "sqrt": "sqrt({0})",
    "inversesqrt": "(1.0 / sqrt({0}))",
    "exp": "exp({0})",
    "exp2": "exp2({0})",
    "log": "log({0})",
    "log2": "log2({0})",
    "sin": "sin({0})",
    "cos": "cos({0})",
    "tan": "tan({0})",
    # Mesa lowers asin/acos to a polynomial good to ~2e-4; atan is accurate (measured).
    "asin": "atan({0}, sqrt((1.0 - {0}) * (1.0 + {0})))",
    "acos": "atan(sqrt((1.0 - {0}) * (1.0 + {0})), {0})",
    "atan": "atan({0})",
    "atan2": "ls_atan2({0}, {1})",
    "sinh": "sinh({0})",
    "cosh": "cosh({0})",
    "tanh": "tanh({0})",
    "clamp": "min(max({0}, {1}), {2})",
    "mix": "({0} * (1.0 - {2}) + {1} * {2})",
    "smoothstep": "ls_smoothstep({0}, {1}, {2})",
    "step": "step({0}, {1})",
    "lt": "({0} < {1})",
    "le": "({0} <= {1})",
    "gt": "({0} > {1})",
    "ge": "({0} >= {1})",
    "eq": "({0} == {1})",
    "ne": "({0} != {1})",
    "and": "({0} && {1})",
    "or": "({0} || {1})",
    "xor": "({0} ^^ {1})",
    "not": "(!{0})",
    "select": "({0} ? {1} : {2})",
    "construct": "{T}({args})",
    "component": "{0}[{index}]",
    "swizzle": "{0}.{mask}",
    "cast": lambda n, a: GLSL_CASTS[(n.args[0].type, n.type)].format(*a),
    "dot": "dot({0}, {1})",
    "cross": "cross({0}, {1})",
    # As numpy computes them (v / sqrt(dot(v, v))): GLSL's normalize is v * inversesqrt,
    # an ulp or two off numpy's, which a sharp lobe or a grazing shadow ray amplifies
    # (measured on the demo: the world's GL-vs-numpy gap 5e-6 -> 4e-8 of the image max).
    "length": "sqrt(dot({0}, {0}))",
    "normalize": "({0} / sqrt(dot({0}, {0})))",
    "distance": "distance({0}, {1})",
    "reflect": "reflect({0}, {1})",
    "refract": "refract({0}, {1}, {2})",
    "faceforward": "faceforward({0}, {1}, {2})",
    "extract": "{0}_{index}",  # the lib call's output variables (see _Emitter)
    "lib": "",  # a statement, emitted by _Emitter
    # No "tex2d": the kernel binds no images, so texture lookups are cache-required.
}

# Helpers with the numpy semantics (C powf; GLSL's own pow and smoothstep are undefined
# for x < 0 and for e0 >= e1).
_HELPERS_SCALAR = """
float ls_pow(float x, float y) {
    if (y == 0.0) return 1.0;
    if (x == 0.0) return y > 0.0 ? 0.0 : uintBitsToFloat(0x7f800000u);
    float r = pow(abs(x), y);
    if (x < 0.0) {
        if (y != floor(y)) return uintBitsToFloat(0x7fc00000u);
        if (mod(y, 2.0) == 1.0) r = -r;
    }
    return r;
}
float ls_atan2(float y, float x) {
    // GLSL leaves atan(0, 0) undefined; C gives +-0 or +-pi by the zeros' signs.
    if (x == 0.0 && y == 0.0) {
        float r = (floatBitsToUint(x) >> 31) != 0u ? 3.14159274 : 0.0;
        return (floatBitsToUint(y) >> 31) != 0u ? -r : r;
    }
    return atan(y, x);
}
float ls_smoothstep(float e0, float e1, float x) {
    float t = min(max((x - e0) / (e1 - e0), 0.0), 1.0);
    return t * t * (3.0 - 2.0 * t);
}
"""


def _vector_helpers() -> str:
    out = []
    for n in (2, 3, 4):
        t = f"vec{n}"
        comps = "xyzw"[:n]
        powc = ", ".join(f"ls_pow(x.{c}, y.{c})" for c in comps)
        out.append(f"{t} ls_pow({t} x, {t} y) {{ return {t}({powc}); }}")
        atanc = ", ".join(f"ls_atan2(y.{c}, x.{c})" for c in comps)
        out.append(f"{t} ls_atan2({t} y, {t} x) {{ return {t}({atanc}); }}")
        out.append(f"{t} ls_smoothstep({t} e0, {t} e1, {t} x) {{\n"
                   f"    {t} t = min(max((x - e0) / (e1 - e0), 0.0), 1.0);\n"
                   f"    return t * t * (3.0 - 2.0 * t);\n}}")
    return "\n".join(out)


def _sample_helpers() -> str:
    # numpy_backend.light_sample_uv(j, index): the R2 pattern rotated per shading sample.
    # precise: no contraction into FMAs, so the numbers equal numpy's bit for bit.
    r2 = f"vec2({R2_STEP[0]!r}, {R2_STEP[1]!r})"
    return f"""uint ls_hash(uint x) {{
    x ^= x >> 16u; x *= 0x7feb352du; x ^= x >> 15u; x *= 0x846ca68bu; x ^= x >> 16u;
    return x;
}}
vec2 ls_sample_u(int j, uint index) {{
    precise vec2 u = vec2(0.5) + float(j) * {r2};
    u = u - floor(u);
    uint h1 = ls_hash(index);
    uint h2 = ls_hash(h1 ^ {ROTATION_SALT:#x}u);
    precise vec2 s = u + vec2(float(h1 >> 8u), float(h2 >> 8u)) * (1.0 / 16777216.0);
    return s - floor(s);
}}
"""


HELPERS = _HELPERS_SCALAR + _vector_helpers() + "\n" + _sample_helpers()


def supports(node: Node) -> bool:
    """True if ``node`` can run in generated GLSL (else it is cache-required)."""
    if node.op == "lib":
        func = LIBRARY.get(node.attr("func"))
        return func is not None and func.gpu and bool(func.glsl.strip())
    spec = ir.OPS.get(node.op)
    return spec is not None and (spec.leaf or node.op in GLSL_OPS)


# --------------------------------------------------------------------------- literals


def float_literal(v: float) -> str:
    """A GLSL literal that parses to exactly the float32 ``v``."""
    f = np.float32(v)
    if np.isnan(f):
        return "uintBitsToFloat(0x7fc00000u)"
    if np.isinf(f):
        return "uintBitsToFloat(0x7f800000u)" if f > 0 else "uintBitsToFloat(0xff800000u)"
    s = "%.9g" % float(f)
    if not any(c in s for c in ".e"):
        s += ".0"
    return f"({s})" if s.startswith("-") else s


def literal(value: Any, t: str) -> str:
    """GLSL source of a constant of IR type ``t``."""
    if t == FLOAT:
        return float_literal(value)
    if t == INT:
        return f"({value})" if value < 0 else str(value)
    if t == BOOL:
        return "true" if value else "false"
    if t == STRING:
        return str(ir.string_id(value))
    if ir.is_vector(t):
        return f"{GLSL_TYPES[t]}({', '.join(float_literal(x) for x in value)})"
    raise GlslError(f"no GLSL literal for type {t}")


def identifier(name: str) -> str:
    """A GLSL identifier made from an arbitrary name (letters, digits, underscores)."""
    s = re.sub(r"[^A-Za-z0-9_]", "_", name)
    s = re.sub(r"__+", "_", s)  # double underscores are reserved in GLSL
    return s if s and not s[0].isdigit() else f"n{s}"


def _read(reader: Callable[[str], str], base: str, t: str) -> str:
    """Expression reading a value of type ``t`` from consecutive floats at ``base``."""
    size = ir.type_size(t)
    parts = [reader(f"{base} + {k}" if k else base) for k in range(size)]
    if ir.is_vector(t):
        return f"{GLSL_TYPES[t]}({', '.join(parts)})"
    conv = {FLOAT: "{0}", INT: "int({0})", STRING: "int({0})", BOOL: "({0} != 0.0)"}
    return conv[t].format(parts[0])


# --------------------------------------------------------------------------- emitter


class _Emitter:
    """SSA emission of nodes in topological order: one temporary per op node."""

    def __init__(self, leaf: Callable[[Node], tuple[str, bool]], prefix: str):
        self.leaf = leaf
        self.prefix = prefix
        self.lines: list[str] = []
        self.expr: dict[Node, str] = {}
        self.count = 0
        self.libs: set[str] = set()

    def _temp(self, t: str, e: str) -> str:
        name = f"{self.prefix}{self.count}"
        self.count += 1
        self.lines.append(f"    {GLSL_TYPES[t]} {name} = {e};")
        return name

    def emit(self, nodes: Iterable[Node]) -> None:
        for n in nodes:
            if n in self.expr:
                continue
            spec = ir.OPS[n.op]
            if n.op == "const":
                self.expr[n] = literal(n.attr("value"), n.type)
            elif spec.leaf:
                e, bind = self.leaf(n)
                self.expr[n] = self._temp(n.type, e) if bind else e
            elif n.op == "lib":
                self.expr[n] = self._lib(n)
            else:
                self.expr[n] = self._temp(n.type, self.apply(n))

    def _lib(self, n: Node) -> str:
        func = LIBRARY[n.attr("func")]
        if not supports(n):
            raise GlslError(f"library op '{func.name}' has no GPU implementation"
                            f"{_where(n)}")
        self.libs.add(func.name)
        name = f"{self.prefix}{self.count}"
        self.count += 1
        outs = []
        for k, (_, t) in enumerate(func.outputs):
            self.lines.append(f"    {GLSL_TYPES[t]} {name}_{k};")
            outs.append(f"{name}_{k}")
        args = [self.expr[a] for a in n.args] + outs
        self.lines.append(f"    {func.name}({', '.join(args)});")
        return name

    def apply(self, n: Node) -> str:
        tmpl = GLSL_OPS.get(n.op)
        if tmpl is None or n.op == "lib":
            raise GlslError(f"GLSL backend has no op '{n.op}'{_where(n)} "
                            f"(closures must be lowered; cache-required ops must be static)")
        args = [self.expr[a] for a in n.args]
        if ir.OPS[n.op].elementwise and ir.is_vector(n.type):
            args = [f"{GLSL_TYPES[n.type]}({e})" if not ir.is_vector(a.type) else e
                    for e, a in zip(args, n.args)]
        if callable(tmpl):
            return tmpl(n, args)
        return tmpl.format(*args, T=GLSL_TYPES[n.type], args=", ".join(args), **dict(n.attrs))


def _where(n: Node) -> str:
    return f" (at {n.origin.label()})" if n.origin and n.origin.label() else ""


# --------------------------------------------------------------------------- modules


@dataclass(frozen=True)
class UniformInfo:
    """One material parameter of a surface module, as a GLSL uniform."""

    param: str  # the IR parameter name ("Material.Node.Input")
    glsl: str  # the uniform's name in the source
    type: str  # IR type
    default: Any


@dataclass(frozen=True)
class GlslModule:
    """The GLSL of one material's dynamic program (see the module doc for its functions)."""

    name: str
    source: str
    uniforms: tuple[UniformInfo, ...]
    layout: "ChannelLayout"
    lib_funcs: tuple[str, ...]
    struct: str
    prepare: str
    shade: str
    emission: str
    #: Whether the program has the ``lambert`` outputs (``lambert_<m>(s)`` and
    #: ``lambert_normal_<m>(s)``), which the kernel integrates per light itself.
    lambert: bool = False
    #: Whether they are bumped: ``float lambert_shadow_<m>(s, ls)`` per light sample.
    lambert_shadow: bool = False
    #: Whether a glossy lobe samples directions itself (``closures.GLOSSY_OUTPUTS``:
    #: ``glossy_alpha_<m>(s)``, ``glossy_normal_<m>(s)``, ``glossy_view_<m>(s)``).
    glossy: bool = False

    @property
    def lines(self) -> int:
        """Number of source lines."""
        return self.source.count("\n") + 1


@dataclass(frozen=True)
class LightParamInfo:
    """Where one light parameter lives in a light record (offset after the header)."""

    name: str
    type: str
    offset: int
    default: Any


@dataclass(frozen=True)
class GlslLightModule:
    """The GLSL of one light program (:func:`generate_light_glsl`):
    ``LightSample light_<type>(vec3 P, vec3 Ng, vec2 u, int base)``, and its two halves
    :attr:`prep_function` and :attr:`sample_function` (``Ng``: the shading sample's
    geometric normal facing the viewer, read by lights that sample about it:
    ``reads_normal``)."""

    light_type: str
    function: str
    source: str
    params: tuple[LightParamInfo, ...]
    size: int  # floats of parameters
    program: Program
    lib_funcs: tuple[str, ...]
    reads_normal: bool = False
    irradiance: bool = False  # has :attr:`irradiance_function` (ir.IRRADIANCE_OUTPUTS)
    mis: bool = False  # has :attr:`eval_function` and :attr:`mis_function` (ir.MIS_OUTPUTS)

    @property
    def prep_struct(self) -> str:
        """The struct of what a light's samples at one point share."""
        return f"LP_{self.light_type}"

    @property
    def prep_function(self) -> str:
        """``prep_struct <name>(vec3 P, vec3 Ng, int base)``: the part of the light
        program that does not depend on the sample's numbers."""
        return f"{self.function}_prep"

    @property
    def sample_function(self) -> str:
        """``LightSample <name>(prep_struct p, vec3 P, vec3 Ng, vec2 u)``: the rest."""
        return f"{self.function}_sample"

    @property
    def irradiance_function(self) -> str:
        """``vec4 <name>(vec3 P, vec3 N, int base)``: the light's closed-form Lambertian
        irradiance about ``N`` (rgb) and whether it is exact there (w: 1 or 0)."""
        return f"{self.function}_irradiance"

    @property
    def eval_function(self) -> str:
        """``vec4 <name>(vec3 P, vec3 Ng, vec3 Wi, int base)``: the radiance the light
        sends toward ``P`` along ``-Wi`` (rgb, 0 where ``Wi`` misses it) and the pdf of
        its sampling there (w)."""
        return f"{self.function}_eval"

    @property
    def mis_function(self) -> str:
        """``float <name>(vec3 P, vec3 Ng, int base)``: 1 where :attr:`eval_function`
        describes the light, else 0 (its samples are then used alone)."""
        return f"{self.function}_mis"

    def pack(self, values: Mapping[str, Any]) -> np.ndarray:
        """This light's parameter floats, defaults where ``values`` lacks a name."""
        out = np.zeros(self.size, np.float32)
        for p in self.params:
            v = values.get(p.name, p.default)
            if p.type == STRING and isinstance(v, str):
                v = ir.string_id(v)
            out[p.offset:p.offset + ir.type_size(p.type)] = np.asarray(v, np.float32).reshape(-1)
        return out


DYNAMIC_LEAVES = {"const", "param", "channel", "light"}


def generate_glsl(dynamic: Program, layout: "ChannelLayout",
                  name: str | None = None) -> GlslModule:
    """GLSL functions of a dynamic surface program over the cached channels ``layout``.

    The program's outputs ``direct`` (per light sample), ``emission`` and ``P`` are used;
    ``P`` feeds the light functions.  Material parameters become uniforms named after
    the parameter.
    """
    m = identifier(name or dynamic.name or "surface")
    for n in dynamic.nodes:
        if ir.OPS[n.op].leaf and n.op not in DYNAMIC_LEAVES:
            raise GlslError(f"'{n.op}' cannot appear in a dynamic program{_where(n)}")
        if n.op == "param" and n.attr("kind") == "light":
            raise GlslError(f"light parameter '{n.attr('name')}' inside a surface{_where(n)}")
    uniforms: dict[str, UniformInfo] = {}
    for k, (pname, node) in enumerate(sorted(dynamic.params().items())):
        uniforms[pname] = UniformInfo(pname, f"u_{identifier(pname)}_{k}", node.type,
                                      node.attr("default"))

    def leaf(n: Node) -> tuple[str, bool]:
        if n.op == "param":
            return uniforms[n.attr("name")].glsl, False
        if n.op == "channel":
            ch = layout.channel(n.attr("name"))
            return _read(lambda k: f"ls_ch(i, {k})", str(ch.offset), ch.type), True
        if n.op == "light":
            return f"ls.{n.attr('name')}", False
        raise GlslError(f"unexpected leaf '{n.op}'{_where(n)}")

    dep = light_dependent(dynamic)
    per_point = ("emission", "P", LAMBERT, LAMBERT_N) + GLOSSY_OUTPUTS
    outputs = {k: dynamic.output(k) for k in ("direct",) + per_point
               if dynamic.has_output(k)}
    for k in per_point:
        if k in outputs and outputs[k] in dep:
            raise GlslError(f"output '{k}' of '{dynamic.name}' depends on the light")
    prep = _Emitter(leaf, "p")
    prep.emit(n for n in dynamic.nodes if n not in dep)
    # Per light sample: ``direct`` and, for bumped Lambertian lobes, their shadowing.
    per_sample = [k for k in ("direct", LAMBERT_SHADOW) if dynamic.has_output(k)]
    # Values computed in prepare reach the per-sample code through the struct.
    fields: dict[Node, str] = {}
    for k in per_sample:
        root = dynamic.output(k)
        for n in ir.topo_order([root]):
            if n in dep:
                for a in n.args:
                    if a not in dep and a not in fields and a.op != "const" \
                            and not prep.expr[a].startswith("u_"):
                        fields[a] = f"f{len(fields)}"
        if root not in dep and root.op != "const" and root not in fields:
            fields[root] = f"f{len(fields)}"
    per_libs: set[str] = set()
    per_src: dict[str, tuple[list[str], str]] = {}
    for k in per_sample:
        root = dynamic.output(k)
        per = _Emitter(leaf, "t")
        per.expr.update({a: f"s.{f}" for a, f in fields.items()})
        per.emit(n for n in ir.topo_order([root]) if n in dep or n.op in ("const", "param"))
        per_src[k] = (per.lines, per.expr[root])
        per_libs |= per.libs
    direct_lines, direct_expr = per_src.get("direct", ([], "vec3(0.0)"))
    members = [f"    {GLSL_TYPES[a.type]} {f};" for a, f in fields.items()]
    extra = {}
    for k in per_point:
        if k in outputs:
            extra[k] = f"o_{k}"
            members.append(f"    {GLSL_TYPES[outputs[k].type]} o_{k};")
    if not members:
        members.append("    float unused;")
    struct = f"S_{m}"
    assigns = [f"    s.{f} = {prep.expr[a]};" for a, f in fields.items()]
    assigns += [f"    s.{v} = {prep.expr[outputs[k]]};" for k, v in extra.items()]
    src = [f"// surface {dynamic.name}: {len(dynamic.nodes)} IR nodes"]
    src += [f"uniform {GLSL_TYPES[u.type]} {u.glsl};" for u in uniforms.values()]
    src.append(f"struct {struct} {{\n" + "\n".join(members) + "\n};")
    src.append(f"{struct} prepare_{m}(uint i) {{\n" + "\n".join(prep.lines)
               + f"\n    {struct} s;\n" + "\n".join(assigns) + "\n    return s;\n}")
    src.append(f"vec3 shade_{m}({struct} s, LightSample ls) {{\n" + "\n".join(direct_lines)
               + f"\n    return {direct_expr};\n}}")
    if LAMBERT_SHADOW in per_src:
        lines, expr = per_src[LAMBERT_SHADOW]
        src.append(f"float lambert_shadow_{m}({struct} s, LightSample ls) {{\n"
                   + "\n".join(lines) + f"\n    return {expr};\n}}")
    em = "s.o_emission" if "emission" in extra else "vec3(0.0)"
    src.append(f"vec3 emission_{m}({struct} s) {{ return {em}; }}")
    pos = "s.o_P" if "P" in extra else "vec3(0.0)"
    src.append(f"vec3 position_{m}({struct} s) {{ return {pos}; }}")
    lam = LAMBERT in extra and LAMBERT_N in extra
    if lam:
        src.append(f"vec3 lambert_{m}({struct} s) {{ return s.o_{LAMBERT}; }}")
        src.append(f"vec3 lambert_normal_{m}({struct} s) {{ return s.o_{LAMBERT_N}; }}")
    glossy = all(k in extra for k in GLOSSY_OUTPUTS)
    if glossy:
        for k, fn, t in ((GLOSSY_ALPHA, "glossy_alpha", "float"), (GLOSSY_N, "glossy_normal", "vec3"),
                         (GLOSSY_V, "glossy_view", "vec3")):
            src.append(f"{t} {fn}_{m}({struct} s) {{ return s.o_{k}; }}")
    return GlslModule(m, "\n".join(src) + "\n", tuple(uniforms.values()), layout,
                      tuple(sorted(prep.libs | per_libs)), struct, f"prepare_{m}",
                      f"shade_{m}", f"emission_{m}", lam, LAMBERT_SHADOW in per_src, glossy)


@lru_cache(maxsize=256)
def generate_light_glsl(light: Program) -> GlslLightModule:
    """The GLSL of a light program (made once per program: a moved light asks for its
    module on every trace and shade), split by dependence on the sample's numbers:

    * ``LP_<type> light_<type>_prep(vec3 P, vec3 Ng, int base)``: what does not depend
      on ``light_sample()`` (an area light's corner weights, a sphere's cone), once per
      shading sample and light;
    * ``LightSample light_<type>_sample(LP_<type> p, vec3 P, vec3 Ng, vec2 u)``: the rest,
      once per light sample;
    * ``LightSample light_<type>(vec3 P, vec3 Ng, vec2 u, int base)``: the two together
      (the shadow shaders, which make one light sample per dispatch).

    The same expressions in the same order as without the split, so the values are."""
    ltype = identifier(str(light.get_meta("light_type", light.name)).lower())
    params = []
    offset = 0
    for pname, node in sorted(light.params().items()):
        params.append(LightParamInfo(pname, node.type, offset, node.attr("default")))
        offset += ir.type_size(node.type)
    by_name = {p.name: p for p in params}

    def leaf(n: Node) -> tuple[str, bool]:
        if n.op == "param":
            p = by_name[n.attr("name")]
            return _read(lambda k: f"ls_light({k})", f"base + {p.offset}", p.type), True
        if n.op == "geom":
            if n.attr("name") not in ("P", "Ng"):
                raise GlslError(f"light '{light.name}' reads geom '{n.attr('name')}'; "
                                f"lights only see P and Ng")
            return n.attr("name"), False
        if n.op == "light_sample":
            return "u", False
        raise GlslError(f"unexpected leaf '{n.op}' in light '{light.name}'{_where(n)}")

    mis = has_mis(light)
    outputs = tuple(ir.LIGHT_OUTPUTS) + (("pdf",) if mis else ())
    per_sample = sample_dependent(light)
    nodes = ir.topo_order([light.output(k) for k in outputs])
    em = _Emitter(leaf, "l")
    em.emit(n for n in nodes if n not in per_sample)
    prep_lines, em.lines = em.lines, []
    em.emit(n for n in nodes if n in per_sample)
    # The prepared values the per-sample code and the outputs read, by their names.
    reads = [a for n in nodes if n in per_sample for a in n.args]
    reads += [light.output(k) for k in outputs]
    fields: dict[str, str] = {}
    for a in reads:
        e = em.expr[a]
        if a not in per_sample and a.op != "const" and a.op != "geom" and e not in fields:
            fields[e] = GLSL_TYPES[a.type]
    struct, fn = f"LP_{ltype}", f"light_{ltype}"  # GlslLightModule's names
    members = "\n".join(f"    {t} {e};" for e, t in fields.items()) or "    float unused;"
    stores = "".join(f"\n    p.{e} = {e};" for e in fields)
    loads = "".join(f"    {t} {e} = p.{e};\n" for e, t in fields.items())
    sets = "\n".join(f"    r.{k} = {em.expr[light.output(k)]};" for k in outputs)
    if not mis:
        sets += "\n    r.pdf = 0.0;"
    src = (f"struct {struct} {{\n{members}\n}};\n"
           f"{struct} {fn}_prep(vec3 P, vec3 Ng, int base) {{\n" + "\n".join(prep_lines)
           + f"\n    {struct} p;{stores}\n    return p;\n}}\n"
           f"LightSample {fn}_sample({struct} p, vec3 P, vec3 Ng, vec2 u) {{\n{loads}"
           + "\n".join(em.lines)
           + f"\n    LightSample r;\n{sets}\n    r.visibility = 1.0;\n    return r;\n}}\n"
           f"LightSample {fn}(vec3 P, vec3 Ng, vec2 u, int base) {{\n"
           f"    return {fn}_sample({fn}_prep(P, Ng, base), P, Ng, u);\n}}\n")
    libs = set(em.libs)
    irradiance = has_irradiance(light)
    if irradiance:
        def irr_leaf(n: Node) -> tuple[str, bool]:
            if n.op == "geom" and n.attr("name") in ("P", "N"):
                return n.attr("name"), False
            if n.op == "geom" or n.op == "light_sample":
                raise GlslError(f"the irradiance of light '{light.name}' reads "
                                f"'{ir.node_label(n)}'; it sees only P and N")
            return leaf(n)

        ie = _Emitter(irr_leaf, "e")
        roots = [light.output(k) for k in ir.IRRADIANCE_OUTPUTS]
        ie.emit(ir.topo_order(roots))
        value, exact = (ie.expr[r] for r in roots)
        src += (f"vec4 {fn}_irradiance(vec3 P, vec3 N, int base) {{\n"
                + "\n".join(ie.lines) + f"\n    return vec4({value}, {exact});\n}}\n")
        libs |= ie.libs
    if mis:
        def eval_leaf(n: Node) -> tuple[str, bool]:
            if n.op == "geom" and n.attr("name") == "Wi":
                return "Wi", False
            return leaf(n)

        ee = _Emitter(eval_leaf, "e")
        roots = [light.output(k) for k in ("eval_radiance", "eval_pdf")]
        ee.emit(ir.topo_order(roots))
        src += (f"vec4 {fn}_eval(vec3 P, vec3 Ng, vec3 Wi, int base) {{\n"
                + "\n".join(ee.lines)
                + f"\n    return vec4({ee.expr[roots[0]]}, {ee.expr[roots[1]]});\n}}\n")
        me = _Emitter(leaf, "e")  # no Wi: the leaf refuses it
        root = light.output("eval_mis")
        me.emit(ir.topo_order([root]))
        src += (f"float {fn}_mis(vec3 P, vec3 Ng, int base) {{\n" + "\n".join(me.lines)
                + f"\n    return {me.expr[root]};\n}}\n")
        libs |= ee.libs | me.libs
    return GlslLightModule(ltype, fn, src, tuple(params), offset, light,
                           tuple(sorted(libs)), light_reads_normal(light), irradiance, mis)


def light_struct() -> str:
    """The ``LightSample`` struct: what a light function returns (the kernel's and the
    runtime's shadow shaders share this one definition)."""
    fields = dict(ir.LIGHT_OUTPUTS)
    fields["pdf"] = FLOAT  # 0 from lights without ir.MIS_OUTPUTS
    fields["visibility"] = FLOAT
    body = "\n".join(f"    {GLSL_TYPES[t]} {k};" for k, t in fields.items())
    return f"struct LightSample {{\n{body}\n}};\n"
