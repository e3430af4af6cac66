"""Lightspeed's shader IR: one typed, immutable data-flow IR for surfaces and lights.

This module is the contract between the frontends (Blender node trees, USD), the
specializing compiler (``passes``), the backends (``backends.numpy_backend`` is the
executable definition of every op, ``backends.glsl`` its GPU twin) and the closure
models (``closures``).  It never imports bpy.

Values and types
----------------
Every :class:`Node` has one of the IR types ``float``, ``int``, ``bool``, ``vec2``,
``vec3``, ``vec4``, ``color`` (RGB; a vec3 in both backends), ``string`` (a stable integer
id in both backends, see :func:`string_id`) or ``closure``; the internal type ``tuple``
only appears on ``lib`` nodes, whose outputs are taken with ``extract``.  Floats are
float32 everywhere: constants are rounded to float32 when they are built, and the
backends compute in float32, so that a cached channel (float32) loses nothing.

Nodes are frozen dataclasses, compared and hashed *structurally* (op, type, attributes,
arguments; the origin is ignored), so a dict keyed by nodes is common-subexpression
elimination.  The stable, process-independent name of a node is :func:`digest`.

Building a material program (what a frontend does)
--------------------------------------------------
::

    from lightspeed.compiler import ir

    with ir.origin_scope("Mat", "Principled BSDF"):
        base = ir.param("Mat.Principled BSDF.Base Color", ir.COLOR, (0.8, 0.8, 0.8))
        rough = ir.param("Mat.Principled BSDF.Roughness", ir.FLOAT, 0.5)
        n = ir.geom("N")
        spec = ir.bsdf_ggx(color=ir.color(1, 1, 1), N=n, alpha_x=rough * rough,
                           fresnel="dielectric", ior=1.5)
        surf = ir.closure_add(ir.bsdf_diffuse(color=base, N=n), spec)
    program = ir.surface_program("Mat", surface=surf)

* Leaves: :func:`const`, :func:`param` (name, type, default, kind ``material`` /
  ``light`` / ``uniform``), :func:`geom` (shading-sample inputs, see :data:`GEOM_TYPES`
  and :data:`GEOM_PREFIXES`), :func:`light_input` (inside a surface: the light being
  evaluated, see :data:`LIGHT_INPUTS`), :func:`light_sample` (inside a light: the sample's
  2D random numbers), :func:`channel` (inside a dynamic program: a cached value).
* Arithmetic is elementwise on ``float``/``vecN``/``color`` (a ``float`` broadcasts over
  a vector operand), and on ``int`` for the integer-capable ops; Python operators work on
  nodes (``a * b + 1``).  Conversions are explicit: :func:`cast`.
* Vectors: :func:`vec3` / :func:`color` (construct), :func:`component`, :func:`swizzle`,
  :func:`dot`, :func:`cross`, :func:`length`, :func:`normalize`, ...
* Textures: :func:`tex2d` (cache-required until the GPU backend binds images).
* Library ops: ``lib_call(name, *args)`` returns one node per LibFunc output (a tuple of
  ``extract`` nodes over one ``lib`` node).
* Closures: ``bsdf_diffuse``, ``bsdf_oren_nayar``, ``bsdf_translucent``, ``bsdf_ggx``
  (isotropic/anisotropic; fresnel ``none``/``dielectric``/``conductor``/``f82_tint``/
  ``schlick``/``generalized_schlick``), ``bsdf_sheen``, ``bsdf_transparent``,
  ``emission``, ``background``, ``holdout``, ``closure_none``; combined with
  ``closure_add``, ``closure_mix`` (exact ``a*(1-fac) + b*fac``: clamp ``fac`` in the
  frontend, as Cycles' Mix Shader does) and ``closure_scale`` (float or color weight).
  BSDF roughness inputs are Cycles' *alpha* (``roughness**2`` for the Glossy node).
* Every builder takes ``origin=``; :func:`origin_scope` sets it for a block of builders.

A *surface program* (:func:`surface_program`) has the outputs ``surface`` (closure) and
optionally ``alpha`` and ``displacement``.  A *light program* (:func:`light_program`,
built for Blender's light types by ``compiler.lights``) maps light parameters, the
shading position ``geom("P")`` and ``light_sample()`` to the outputs
:data:`LIGHT_OUTPUTS` (direction to the light, incident radiance already divided by the
sample pdf, distance, and the light's diffuse/specular factors).

Compiling, baking, relighting (what the baker and the runtime do)
-----------------------------------------------------------------
::

    from lightspeed.compiler import lights
    from lightspeed.compiler.backends import glsl, glsl_kernel, glsl_runner, numpy_backend as nb
    from lightspeed.compiler.program import compile_material

    cm = compile_material(program, dynamic=["Mat.Principled BSDF.Roughness"])
    # cm.static / cm.dynamic: Programs; cm.layout: ChannelLayout (names, types, scalar
    # offsets); cm.bake_outputs: transparency, holdout, alpha...; cm.trail, cm.warnings.
    env = nb.Env(n=N, geom={"P": P, "N": Nrm, "I": I, ...}, images={...})
    baked = cm.bake(env)                        # numpy: channels and bake outputs
    cache = cm.layout.pack(baked, N)            # float32 (N, scalars), sample-major
    key = lights.light_instance(scene_light)    # or nb.LightInstance(program, params, samples)
    rgb = cm.shade(cm.layout.unpack(cache), N, [key], {"Mat...Roughness": 0.2})  # CPU
    surface = glsl.generate_glsl(cm.dynamic, cm.layout, "Mat")      # GlslModule
    kernel = glsl_kernel.build_kernel(surface, [glsl.generate_light_glsl(lights.point_light())])
    with glsl_runner.GlslRunner(ctx, kernel) as run:                       # moderngl context
        rgb = run.run(cache, N, [key], {"Mat...Roughness": 0.2})

The reference (unspecialized) shader is ``cm.lowered``: ``nb.shade(cm.lowered, env,
lights)`` computes what the preview must reproduce.  Closure ``N`` arguments must be unit
vectors; Oren-Nayar and sheen ``roughness`` are Cycles' node inputs (not squared).

Validation: :func:`validate` re-checks every node's type and arity against :data:`OPS`.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import zlib
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np

from .nodelib import LIBRARY

# --------------------------------------------------------------------------- types

FLOAT = "float"
INT = "int"
BOOL = "bool"
VEC2 = "vec2"
VEC3 = "vec3"
VEC4 = "vec4"
COLOR = "color"
STRING = "string"
CLOSURE = "closure"
TUPLE = "tuple"  # internal: the result of a ``lib`` node, read with ``extract``

TYPES = (FLOAT, INT, BOOL, VEC2, VEC3, VEC4, COLOR, STRING, CLOSURE)
VECTOR_TYPES = (VEC2, VEC3, VEC4, COLOR)
#: Scalars per value: what a cached channel of this type costs.
TYPE_SIZE = {FLOAT: 1, INT: 1, BOOL: 1, STRING: 1, VEC2: 2, VEC3: 3, VEC4: 4, COLOR: 3}
_VEC_OF_SIZE = {2: VEC2, 3: VEC3, 4: VEC4}

PARAM_KINDS = ("material", "light", "uniform")


class IRError(Exception):
    """Malformed IR: the message names the op and, where known, the node's origin."""


class IRTypeError(IRError, TypeError):
    """An op was given arguments of the wrong type or number."""


class ValidationError(IRError):
    """:func:`validate` found problems; ``problems`` lists every one."""

    def __init__(self, problems: list[str]):
        super().__init__("invalid IR:\n  " + "\n  ".join(problems))
        self.problems = problems


def is_vector(t: str) -> bool:
    """True for ``vec2``, ``vec3``, ``vec4`` and ``color``."""
    return t in VECTOR_TYPES


def type_size(t: str) -> int:
    """Number of scalars a value of type ``t`` occupies in a cache channel."""
    try:
        return TYPE_SIZE[t]
    except KeyError:
        raise IRTypeError(f"type '{t}' cannot be stored in a channel") from None


def string_id(s: str) -> int:
    """Stable id of a string value (exact in float32 and int32, as the paper does)."""
    return zlib.crc32(s.encode("utf-8")) & 0x7FFFFF


# --------------------------------------------------------------------------- origin


@dataclass(frozen=True)
class Origin:
    """Where a node came from, for diagnostics: material, node and socket names."""

    material: str = ""
    node: str = ""
    socket: str = ""

    def label(self) -> str:
        """``Material.Node.Socket`` with empty parts left out."""
        return ".".join(p for p in (self.material, self.node, self.socket) if p)

    def __str__(self) -> str:
        return self.label()


_ORIGIN: contextvars.ContextVar[Origin | None] = contextvars.ContextVar(
    "lightspeed_ir_origin", default=None
)


@contextlib.contextmanager
def origin_scope(material: str | Origin = "", node: str = "",
                 socket: str = "") -> Iterator[Origin]:
    """Give every node built inside the block this origin (unless one is passed)."""
    origin = material if isinstance(material, Origin) else Origin(material, node, socket)
    token = _ORIGIN.set(origin)
    try:
        yield origin
    finally:
        _ORIGIN.reset(token)


# --------------------------------------------------------------------------- nodes


def _canon(v: Any) -> Any:
    """Hashable, exact key of an attribute value (floats by bits: -0.0 and NaN differ)."""
    if isinstance(v, bool):
        return ("b", v)
    if isinstance(v, int):
        return ("i", v)
    if isinstance(v, float):
        return ("f", v.hex())
    if isinstance(v, str):
        return ("s", v)
    if v is None:
        return ("n",)
    if isinstance(v, tuple):
        return ("t",) + tuple(_canon(x) for x in v)
    raise IRTypeError(f"attribute value {v!r} is not a bool, int, float, str, None or tuple")


@dataclass(frozen=True, eq=False, slots=True)
class Node:
    """One immutable IR value: ``op`` applied to ``args`` with ``attrs``, of type ``type``.

    Equality and hashing are structural and ignore ``origin``.  Build nodes with the
    builder functions of this module (they infer and check the type); construct a
    ``Node`` directly only in passes that already know the type is right.
    """

    op: str
    type: str
    args: tuple["Node", ...] = ()
    attrs: tuple[tuple[str, Any], ...] = ()
    origin: Origin | None = None
    _key: tuple = field(init=False, repr=False, default=())
    _hash: int = field(init=False, repr=False, default=0)
    _digest: str | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        attrs = tuple(sorted(self.attrs, key=lambda kv: kv[0]))
        object.__setattr__(self, "attrs", attrs)
        key = (self.op, self.type, tuple((k, _canon(v)) for k, v in attrs))
        object.__setattr__(self, "_key", key)
        object.__setattr__(self, "_hash", hash((key, tuple(a._hash for a in self.args))))

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        if self is other:
            return True
        if not isinstance(other, Node):
            return NotImplemented
        return _struct_eq(self, other)

    def __ne__(self, other: object) -> bool:
        eq = self.__eq__(other)
        return eq if eq is NotImplemented else not eq

    def __repr__(self) -> str:
        where = f" @{self.origin.label()}" if self.origin else ""
        return f"<{self.op}:{self.type} #{digest(self)[:8]}{where}>"

    def attr(self, name: str, default: Any = None) -> Any:
        """The value of attribute ``name`` (or ``default``)."""
        for k, v in self.attrs:
            if k == name:
                return v
        return default

    def with_args(self, args: Sequence["Node"]) -> "Node":
        """The same op, attributes and origin over new arguments."""
        return Node(self.op, self.type, tuple(args), self.attrs, self.origin)

    # Python operators build arithmetic nodes; numbers become float constants (int
    # constants next to an int node).  ``==`` stays structural equality.
    def __add__(self, o: Any) -> "Node":
        return op("add", self, o)

    def __radd__(self, o: Any) -> "Node":
        return op("add", o, self)

    def __sub__(self, o: Any) -> "Node":
        return op("sub", self, o)

    def __rsub__(self, o: Any) -> "Node":
        return op("sub", o, self)

    def __mul__(self, o: Any) -> "Node":
        return op("mul", self, o)

    def __rmul__(self, o: Any) -> "Node":
        return op("mul", o, self)

    def __truediv__(self, o: Any) -> "Node":
        return op("div", self, o)

    def __rtruediv__(self, o: Any) -> "Node":
        return op("div", o, self)

    def __neg__(self) -> "Node":
        return op("neg", self)


def _struct_eq(a: Node, b: Node) -> bool:
    """Structural equality without recursion (deep graphs) and without re-visiting."""
    stack = [(a, b)]
    seen: set[tuple[int, int]] = set()
    while stack:
        x, y = stack.pop()
        if x is y:
            continue
        if x._hash != y._hash or x._key != y._key or len(x.args) != len(y.args):
            return False
        pair = (id(x), id(y))
        if pair in seen:
            continue
        seen.add(pair)
        stack.extend(zip(x.args, y.args))
    return True


def digest(node: Node) -> str:
    """Stable hex digest of a node's structure (the same in every process)."""
    if node._digest is not None:
        return node._digest
    memo: dict[Node, str] = {}  # structural: equal objects share one digest
    for n in topo_order([node]):
        if n._digest is None:
            h = hashlib.sha1(repr(n._key).encode())
            for a in n.args:
                h.update(memo[a].encode())
            object.__setattr__(n, "_digest", h.hexdigest())
        memo[n] = n._digest  # type: ignore[assignment]
    object.__setattr__(node, "_digest", memo[node])
    return memo[node]


def topo_order(roots: Iterable[Node]) -> list[Node]:
    """Every node reachable from ``roots``, arguments before users, each once.

    Structurally equal nodes count once (the first one met is listed).
    """
    order: list[Node] = []
    done: set[Node] = set()
    for root in roots:
        if root in done:
            continue
        stack: list[tuple[Node, int]] = [(root, 0)]
        while stack:
            n, i = stack.pop()
            if i < len(n.args):
                stack.append((n, i + 1))
                a = n.args[i]
                if a not in done:
                    stack.append((a, 0))
            elif n not in done:
                done.add(n)
                order.append(n)
    return order


# --------------------------------------------------------------------------- op table


@dataclass(frozen=True)
class OpSpec:
    """One IR op: its arity, its type rule and how backends treat it.

    ``infer(arg_types, attrs)`` returns the result type or raises :class:`IRTypeError`.
    ``elementwise`` ops broadcast ``float`` arguments over a vector result (both backends
    widen such arguments before applying the op).  ``leaf`` ops take no arguments and are
    resolved from the evaluation environment.
    """

    name: str
    category: str
    infer: Callable[[tuple[str, ...], Mapping[str, Any]], str]
    arity: int | tuple[int, int] | None = None
    elementwise: bool = False
    leaf: bool = False
    doc: str = ""


OPS: dict[str, OpSpec] = {}


def _register(spec: OpSpec) -> None:
    if spec.name in OPS:
        raise ValueError(f"op '{spec.name}' defined twice")
    OPS[spec.name] = spec


def _fail(msg: str) -> None:
    raise IRTypeError(msg)


def _elementwise(allowed: tuple[str, ...]) -> Callable[[tuple[str, ...], Mapping[str, Any]], str]:
    """Type rule of elementwise ops: equal types, or floats broadcast over one vector type."""

    def infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
        vecs = {t for t in ts if is_vector(t)}
        if len(vecs) > 1:
            _fail(f"mixes vector types {sorted(vecs)}")
        if vecs:
            if FLOAT not in allowed:
                _fail("vector operands need float support")
            bad = [t for t in ts if not is_vector(t) and t != FLOAT]
            if bad:
                _fail(f"only float scalars broadcast over vectors, got {bad}")
            return vecs.pop()
        kinds = set(ts)
        if len(kinds) != 1:
            _fail(f"operand types differ: {list(ts)} (insert a cast)")
        t = kinds.pop()
        if t not in allowed:
            _fail(f"type {t} not supported (allowed: {', '.join(allowed)})")
        return t

    return infer


_NUM = (FLOAT, INT)
_FLT = (FLOAT,)

_ELEMENTWISE = {
    # name: (arity, allowed scalar types, doc)
    "add": (2, _NUM, "a + b"),
    "sub": (2, _NUM, "a - b"),
    "mul": (2, _NUM, "a * b"),
    "div": (2, _FLT, "a / b (IEEE: x/0 is inf or nan)"),
    "neg": (1, _NUM, "-a"),
    "mod": (2, _FLT, "floored modulo a - b*floor(a/b) (GLSL mod)"),
    "fmod": (2, _FLT, "truncated modulo a - b*trunc(a/b) (C fmod)"),
    "pow": (2, _FLT, "a**b with C powf semantics (negative a with integral b is defined)"),
    "min": (2, _NUM, "minimum"),
    "max": (2, _NUM, "maximum"),
    "abs": (1, _NUM, "absolute value"),
    "floor": (1, _FLT, "floor"),
    "ceil": (1, _FLT, "ceiling"),
    "fract": (1, _FLT, "a - floor(a)"),
    "trunc": (1, _FLT, "round toward zero"),
    "round": (1, _FLT, "floor(a + 0.5) (Blender's round)"),
    "sign": (1, _NUM, "-1, 0 or 1"),
    "sqrt": (1, _FLT, "square root"),
    "inversesqrt": (1, _FLT, "1 / sqrt(a)"),
    "exp": (1, _FLT, "e**a"),
    "exp2": (1, _FLT, "2**a"),
    "log": (1, _FLT, "natural logarithm"),
    "log2": (1, _FLT, "base-2 logarithm"),
    "sin": (1, _FLT, "sine"),
    "cos": (1, _FLT, "cosine"),
    "tan": (1, _FLT, "tangent"),
    "asin": (1, _FLT, "arc sine"),
    "acos": (1, _FLT, "arc cosine"),
    "atan": (1, _FLT, "arc tangent"),
    "atan2": (2, _FLT, "atan2(y, x)"),
    "sinh": (1, _FLT, "hyperbolic sine"),
    "cosh": (1, _FLT, "hyperbolic cosine"),
    "tanh": (1, _FLT, "hyperbolic tangent"),
    "clamp": (3, _NUM, "min(max(x, lo), hi)"),
    "mix": (3, _FLT, "a*(1-t) + b*t"),
    "smoothstep": (3, _FLT, "t=clamp((x-e0)/(e1-e0),0,1); t*t*(3-2t)"),
    "step": (2, _FLT, "0 if x < edge else 1 (args: edge, x)"),
}

for _name, (_arity, _allowed, _doc) in _ELEMENTWISE.items():
    _register(OpSpec(_name, "arith", _elementwise(_allowed), _arity, elementwise=True, doc=_doc))


def _compare_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    if ts[0] != ts[1] or ts[0] not in (FLOAT, INT):
        _fail(f"compares two floats or two ints, got {list(ts)}")
    return BOOL


def _equality_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    if ts[0] != ts[1] or ts[0] not in (FLOAT, INT, BOOL, STRING):
        _fail(f"compares two scalars of one type, got {list(ts)}")
    return BOOL


for _name in ("lt", "le", "gt", "ge"):
    _register(OpSpec(_name, "compare", _compare_infer, 2, doc=f"scalar {_name} -> bool"))
for _name in ("eq", "ne"):
    _register(OpSpec(_name, "compare", _equality_infer, 2, doc=f"scalar {_name} -> bool"))


def _logic_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    if any(t != BOOL for t in ts):
        _fail(f"logical ops take bools, got {list(ts)}")
    return BOOL


for _name, _ar in (("and", 2), ("or", 2), ("xor", 2), ("not", 1)):
    _register(OpSpec(_name, "logic", _logic_infer, _ar, doc=f"logical {_name}"))


def _select_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    if ts[0] != BOOL:
        _fail(f"condition must be bool, got {ts[0]}")
    if ts[1] != ts[2] or ts[1] in (CLOSURE, TUPLE):
        _fail(f"both branches must have one non-closure type, got {ts[1]} and {ts[2]}")
    return ts[1]


_register(OpSpec("select", "select", _select_infer, 3, doc="cond ? a : b (both evaluated)"))


def _construct_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    t = attrs.get("type")
    if t not in VECTOR_TYPES:
        _fail(f"construct needs attr type in {VECTOR_TYPES}, got {t!r}")
    if len(ts) != TYPE_SIZE[t] or any(a != FLOAT for a in ts):
        _fail(f"{t} is built from {TYPE_SIZE[t]} floats, got {list(ts)}")
    return t


def _component_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    i = attrs.get("index")
    if not is_vector(ts[0]) or not isinstance(i, int) or not 0 <= i < TYPE_SIZE[ts[0]]:
        _fail(f"component {i!r} of {ts[0]}")
    return FLOAT


_SWIZZLE_INDEX = {"x": 0, "y": 1, "z": 2, "w": 3}


def _swizzle_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    mask = attrs.get("mask")
    if not is_vector(ts[0]) or not isinstance(mask, str) or not 2 <= len(mask) <= 4:
        _fail(f"swizzle {mask!r} of {ts[0]} (use component for one element)")
    if any(c not in _SWIZZLE_INDEX or _SWIZZLE_INDEX[c] >= TYPE_SIZE[ts[0]] for c in mask):
        _fail(f"swizzle {mask!r} out of range for {ts[0]}")
    if ts[0] == COLOR and len(mask) == 3:
        return COLOR
    return _VEC_OF_SIZE[len(mask)]


_CASTS = {
    (a, b)
    for a in (FLOAT, INT, BOOL)
    for b in (FLOAT, INT, BOOL)
} | {(FLOAT, v) for v in VECTOR_TYPES} | {(VEC3, COLOR), (COLOR, VEC3)}


def _cast_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    to = attrs.get("to")
    if (ts[0], to) not in _CASTS:
        _fail(f"no cast from {ts[0]} to {to!r}")
    return to  # type: ignore[return-value]


_register(OpSpec("construct", "vector", _construct_infer, None, doc="vecN/color from floats"))
_register(OpSpec("component", "vector", _component_infer, 1, doc="one element -> float"))
_register(OpSpec("swizzle", "vector", _swizzle_infer, 1, doc="elements by mask, e.g. 'zyx'"))
_register(OpSpec("cast", "cast", _cast_infer, 1,
                 doc="float/int/bool conversions (int: truncate; bool: != 0), float splat "
                     "to a vector, vec3 <-> color"))


def _same_vector(n: int, result: str | None = None, extra_float: int = 0):
    def infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
        vs = ts[: n]
        if len(set(vs)) != 1 or not is_vector(vs[0]):
            _fail(f"needs {n} vectors of one type, got {list(ts)}")
        if any(t != FLOAT for t in ts[n:]):
            _fail(f"trailing arguments must be float, got {list(ts[n:])}")
        if result == VEC3 and vs[0] != VEC3:
            _fail(f"needs vec3, got {vs[0]}")
        return result or vs[0]

    return infer


_register(OpSpec("dot", "vector", _same_vector(2, FLOAT), 2, doc="dot product"))
_register(OpSpec("cross", "vector", _same_vector(2, VEC3), 2, doc="cross product (vec3)"))
_register(OpSpec("length", "vector", _same_vector(1, FLOAT), 1, doc="sqrt(dot(v, v))"))
_register(OpSpec("normalize", "vector", _same_vector(1), 1, doc="v / length(v)"))
_register(OpSpec("distance", "vector", _same_vector(2, FLOAT), 2, doc="length(a - b)"))
_register(OpSpec("reflect", "vector", _same_vector(2), 2, doc="I - 2*dot(N, I)*N"))
_register(OpSpec("refract", "vector", _same_vector(2), 3, doc="GLSL refract(I, N, eta)"))
_register(OpSpec("faceforward", "vector", _same_vector(3), 3,
                 doc="dot(Nref, I) < 0 ? N : -N (args N, I, Nref)"))

TEX_INTERPOLATION = ("Linear", "Closest", "Cubic", "Smart")
TEX_EXTENSION = ("REPEAT", "EXTEND", "CLIP", "MIRROR")


def _tex_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    if ts[0] not in (VEC2, VEC3):
        _fail(f"tex2d reads at a vec2/vec3 uv, got {ts[0]}")
    if not isinstance(attrs.get("image"), str):
        _fail("tex2d needs an image id")
    if attrs.get("interpolation") not in TEX_INTERPOLATION:
        _fail(f"interpolation must be one of {TEX_INTERPOLATION}")
    if attrs.get("extension") not in TEX_EXTENSION:
        _fail(f"extension must be one of {TEX_EXTENSION}")
    return VEC4


_register(OpSpec("tex2d", "texture", _tex_infer, 1,
                 doc="RGBA image lookup (needs a texture binding; cache-required on GPU)"))

# ----- leaves

#: Geometry inputs of a shading sample (the baker fills them; all static).
GEOM_TYPES: dict[str, str] = {
    "P": VEC3,  # world position
    "N": VEC3,  # shading normal (smooth, facing the viewer side as Blender's)
    "Ng": VEC3,  # true (geometric) normal
    "I": VEC3,  # incoming: unit direction from the surface toward the viewer
    "generated": VEC3,
    "object": VEC3,
    "camera": VEC3,
    "window": VEC3,
    "parametric": VEC3,
    "tangent": VEC3,  # Geometry node tangent (radial around the object's Z)
    "backfacing": FLOAT,
    "pointiness": FLOAT,
    "random_per_island": FLOAT,
    "object_info:location": VEC3,
    "object_info:color": COLOR,
    "object_info:alpha": FLOAT,
    "object_info:random": FLOAT,
    "object_info:pass_index": FLOAT,
    "object_info:object_index": FLOAT,
    "object_info:material_index": FLOAT,
    # Not a shading sample's: the direction a light is evaluated toward, or a BSDF's
    # pdf of (multiple importance sampling; read only by those programs).
    "Wi": VEC3,
}
#: Prefixed geometry inputs, ``prefix:<name>`` (an empty name is the active map/layer).
GEOM_PREFIXES: dict[str, str] = {
    "uv": VEC3,  # Blender UVs are 3D with z = 0
    "tangent": VEC3,  # UV-map tangent
    "color_attr": VEC4,  # colour attribute, RGBA
    "attr": VEC4,  # generic attribute (Attribute node: colour/vector in xyz, alpha in w)
}

#: What a surface sees of the light it is evaluated against (one light sample).
LIGHT_INPUTS: dict[str, str] = {
    "L": VEC3,  # unit direction from the shading point toward the light sample
    "radiance": COLOR,  # incident radiance divided by the sample pdf (W/m^2-like)
    "visibility": FLOAT,  # shadow term in [0, 1]
    "diffuse_factor": FLOAT,  # the light's Diffuse factor (diffuse lobes)
    "specular_factor": FLOAT,  # the light's Specular factor (glossy lobes)
}
#: The outputs every light program provides (visibility comes from the runtime).
LIGHT_OUTPUTS: dict[str, str] = {
    "L": VEC3,
    "radiance": COLOR,
    "distance": FLOAT,
    "diffuse_factor": FLOAT,
    "specular_factor": FLOAT,
}
#: Optional outputs of a light program whose Lambertian irradiance has a closed form:
#: what the light gives a cosine-weighted receiver with normal ``geom("N")`` at
#: ``geom("P")``, unshadowed and times its diffuse factor, and whether that value is
#: exact there (1) or the light must be sampled (0: a sphere or cone partly behind
#: the horizon, a spot's blend ring, a rectangle too small for float32).  Read by :func:`compiler.closures.lower_closure`'s
#: ``lambert`` outputs through the backends' ratio estimator.
IRRADIANCE_OUTPUTS: dict[str, str] = {
    "irradiance": COLOR,
    "irradiance_exact": FLOAT,
}
#: Optional outputs of a light program that can be evaluated along any direction, so
#: that glossy lobes may sample directions themselves and combine them with the light's
#: samples (multiple importance sampling, the balance heuristic): ``pdf``, the
#: solid-angle pdf of each light sample (beside :data:`LIGHT_OUTPUTS`); and, toward the
#: direction ``geom("Wi")`` from ``geom("P")``, ``eval_radiance`` (the emitted radiance
#: seen, 0 where the direction misses the light) and ``eval_pdf`` (the pdf with which
#: the light's sampling picks it); ``eval_mis`` (not reading ``Wi``) is 1 where the
#: light's shape is one these outputs describe and 0 where they do not (then its samples
#: are used alone).
MIS_OUTPUTS: dict[str, str] = {
    "pdf": FLOAT,
    "eval_radiance": COLOR,
    "eval_pdf": FLOAT,
    "eval_mis": FLOAT,
}


def geom_type(name: str) -> str:
    """The IR type of geometry input ``name`` (see :data:`GEOM_TYPES`)."""
    if name in GEOM_TYPES:
        return GEOM_TYPES[name]
    prefix, sep, _ = name.partition(":")
    if sep and prefix in GEOM_PREFIXES:
        return GEOM_PREFIXES[prefix]
    raise IRTypeError(f"unknown geometry input '{name}'")


def _leaf(check: Callable[[Mapping[str, Any]], str]):
    def infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
        return check(attrs)

    return infer


def _const_check(attrs: Mapping[str, Any]) -> str:
    t = attrs["type"]
    v = attrs.get("value")
    ok = {
        FLOAT: isinstance(v, float),
        INT: isinstance(v, int) and not isinstance(v, bool),
        BOOL: isinstance(v, bool),
        STRING: isinstance(v, str),
    }
    if t in ok:
        if not ok[t]:
            _fail(f"const {v!r} is not a {t}")
    elif is_vector(t):
        if not (isinstance(v, tuple) and len(v) == TYPE_SIZE[t]
                and all(isinstance(x, float) for x in v)):
            _fail(f"const {v!r} is not a {t}")
    else:
        _fail(f"no constants of type {t}")
    return t


def _param_check(attrs: Mapping[str, Any]) -> str:
    t = attrs["type"]
    if attrs.get("kind") not in PARAM_KINDS:
        _fail(f"param kind must be one of {PARAM_KINDS}, got {attrs.get('kind')!r}")
    if not isinstance(attrs.get("name"), str) or not attrs["name"]:
        _fail("param needs a name")
    _const_check({"type": t, "value": attrs.get("default")})
    return t


def _named(table: Mapping[str, str], what: str) -> Callable[[Mapping[str, Any]], str]:
    def check(attrs: Mapping[str, Any]) -> str:
        name = attrs.get("name")
        if name not in table:
            _fail(f"unknown {what} '{name}'")
        return table[name]

    return check


def _channel_check(attrs: Mapping[str, Any]) -> str:
    t = attrs.get("type")
    if t not in TYPE_SIZE or not attrs.get("name"):
        _fail(f"channel needs a name and a storable type, got {t!r}")
    return t  # type: ignore[return-value]


_register(OpSpec("const", "leaf", _leaf(_const_check), 0, leaf=True, doc="constant"))
_register(OpSpec("param", "leaf", _leaf(_param_check), 0, leaf=True,
                 doc="named parameter with default; kind material/light/uniform"))
_register(OpSpec("geom", "leaf", _leaf(lambda a: geom_type(a.get("name", ""))), 0,
                 leaf=True, doc="geometry input of the shading sample"))
_register(OpSpec("light", "leaf", _leaf(_named(LIGHT_INPUTS, "light input")), 0, leaf=True,
                 doc="the light a surface is evaluated against (dynamic)"))
_register(OpSpec("light_sample", "leaf", _leaf(lambda a: VEC2), 0, leaf=True,
                 doc="the light sample's 2D random numbers, in [0,1)^2 (dynamic)"))
_register(OpSpec("channel", "leaf", _leaf(_channel_check), 0, leaf=True,
                 doc="a cached static value (dynamic programs only)"))


# ----- library ops


def _lib_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    name = attrs.get("func")
    func = LIBRARY.get(name)  # type: ignore[arg-type]
    if func is None:
        _fail(f"unknown library op '{name}'")
    want = tuple(t for _, t in func.params)  # type: ignore[union-attr]
    if ts != want:
        _fail(f"lib '{name}' takes {list(want)}, got {list(ts)}")
    return TUPLE


def _extract_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    if ts[0] != TUPLE:
        _fail("extract reads a lib node")
    return attrs["type"]


_register(OpSpec("lib", "lib", _lib_infer, None, doc="call of a nodelib LibFunc -> tuple"))
_register(OpSpec("extract", "lib", _extract_infer, 1, doc="one output of a lib node"))


# ----- closures

FRESNEL_PARAMS: dict[str, tuple[tuple[str, str], ...]] = {
    "none": (),
    "dielectric": (("ior", FLOAT),),
    "conductor": (("n", COLOR), ("k", COLOR)),
    "f82_tint": (("f0", COLOR), ("f82_tint", COLOR)),
    "schlick": (("f0", COLOR), ("f90", COLOR)),
    "generalized_schlick": (("f0", COLOR), ("f90", COLOR), ("exponent", FLOAT), ("ior", FLOAT)),
}

_COLOR_N = (("color", COLOR), ("N", VEC3))


def closure_params(op_name: str, attrs: Mapping[str, Any]) -> tuple[tuple[str, str], ...]:
    """The (name, type) arguments of closure op ``op_name`` with these attributes."""
    if op_name == "bsdf_ggx":
        fresnel = attrs.get("fresnel", "none")
        if fresnel not in FRESNEL_PARAMS:
            _fail(f"unknown fresnel '{fresnel}' (one of {tuple(FRESNEL_PARAMS)})")
        aniso = (("T", VEC3), ("alpha_y", FLOAT)) if attrs.get("aniso", False) else ()
        return _COLOR_N + (("alpha_x", FLOAT),) + aniso + FRESNEL_PARAMS[fresnel]
    return CLOSURE_SIGNATURES[op_name]


CLOSURE_SIGNATURES: dict[str, tuple[tuple[str, str], ...]] = {
    "bsdf_diffuse": _COLOR_N,
    "bsdf_oren_nayar": _COLOR_N + (("roughness", FLOAT),),
    "bsdf_translucent": _COLOR_N,
    "bsdf_sheen": _COLOR_N + (("roughness", FLOAT),),
    "bsdf_ggx": (),  # attribute-dependent: see closure_params
    "bsdf_transparent": (("color", COLOR),),
    # Christensen-Burley subsurface (issue #16): weight, per-channel radius, albedo.
    "bssrdf_burley": (("color", COLOR), ("radius", COLOR), ("albedo", COLOR), ("N", VEC3)),
    "emission": (("color", COLOR),),
    "background": (("color", COLOR),),
    "holdout": (),
    "closure_none": (),
    "closure_add": (("a", CLOSURE), ("b", CLOSURE)),
    "closure_mix": (("a", CLOSURE), ("b", CLOSURE), ("fac", FLOAT)),
}


def _closure_infer(name: str):
    def infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
        want = tuple(t for _, t in closure_params(name, attrs))
        if ts != want:
            _fail(f"{name} takes {list(want)}, got {list(ts)}")
        return CLOSURE

    return infer


def _scale_infer(ts: tuple[str, ...], attrs: Mapping[str, Any]) -> str:
    if ts[0] != CLOSURE or ts[1] not in (FLOAT, COLOR):
        _fail(f"closure_scale takes (closure, float|color), got {list(ts)}")
    return CLOSURE


for _name in CLOSURE_SIGNATURES:
    _register(OpSpec(_name, "closure", _closure_infer(_name), None, doc=f"closure {_name}"))
_register(OpSpec("closure_scale", "closure", _scale_infer, 2, doc="closure times a weight"))

LEAF_OPS = frozenset(n for n, s in OPS.items() if s.leaf)
CLOSURE_OPS = frozenset(n for n, s in OPS.items() if s.category == "closure")


# --------------------------------------------------------------------------- building


def _f32(x: float) -> float:
    """Round a Python number to the float32 the backends will use."""
    return float(np.float32(x))


def _normalize_value(value: Any, t: str) -> Any:
    if t == FLOAT:
        return _f32(value)
    if t == INT:
        return int(value)
    if t == BOOL:
        return bool(value)
    if t == STRING:
        return str(value)
    if is_vector(t):
        vals = tuple(np.asarray(value, dtype=np.float64).reshape(-1))
        if len(vals) == 1:
            vals = vals * TYPE_SIZE[t]
        return tuple(_f32(v) for v in vals)
    raise IRTypeError(f"no values of type {t}")


def _infer_const_type(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return BOOL
    if isinstance(value, (int, np.integer)):
        return INT
    if isinstance(value, (float, np.floating)):
        return FLOAT
    if isinstance(value, str):
        return STRING
    if isinstance(value, (tuple, list, np.ndarray)) and len(value) in _VEC_OF_SIZE:
        return _VEC_OF_SIZE[len(value)]
    raise IRTypeError(f"cannot infer an IR type for constant {value!r}")


def _origin(origin: Origin | None) -> Origin | None:
    return origin if origin is not None else _ORIGIN.get()


def const(value: Any, type: str | None = None, *, origin: Origin | None = None) -> Node:
    """A constant; the type is inferred (tuples of 2-4 numbers are vectors) unless given."""
    t = type or _infer_const_type(value)
    v = _normalize_value(value, t)
    return make("const", (), {"type": t, "value": v}, origin=origin)


def param(name: str, type: str, default: Any, kind: str = "material", *,
          origin: Origin | None = None) -> Node:
    """A named parameter with a default.

    ``kind`` is ``material`` (a material input: static unless the user marks it editable;
    name it ``"Material.Node.Input"``), ``light`` (a light parameter: always dynamic) or
    ``uniform`` (set by the runtime each frame: always dynamic).
    """
    return make("param", (), {"name": name, "type": type, "kind": kind,
                              "default": _normalize_value(default, type)}, origin=origin)


def geom(name: str, *, origin: Origin | None = None) -> Node:
    """Geometry input of the shading sample (see :data:`GEOM_TYPES`, :data:`GEOM_PREFIXES`)."""
    return make("geom", (), {"name": name}, origin=origin)


def light_input(name: str, *, origin: Origin | None = None) -> Node:
    """Inside a surface: the light being evaluated (see :data:`LIGHT_INPUTS`)."""
    return make("light", (), {"name": name}, origin=origin)


def light_sample(*, origin: Origin | None = None) -> Node:
    """Inside a light program: the light sample's random numbers in [0, 1)^2."""
    return make("light_sample", (), {}, origin=origin)


def channel(name: str, type: str, *, origin: Origin | None = None) -> Node:
    """Inside a dynamic program: the cached static value called ``name``."""
    return make("channel", (), {"name": name, "type": type}, origin=origin)


def _lift(x: Any, like: Node | None = None) -> Node:
    """Wrap Python numbers as constants (int next to an int node, float otherwise)."""
    if isinstance(x, Node):
        return x
    if isinstance(x, (bool, np.bool_)):
        return const(bool(x))
    if isinstance(x, (int, np.integer)) and like is not None and like.type == INT:
        return const(int(x), INT)
    if isinstance(x, (int, float, np.integer, np.floating)):
        return const(float(x), FLOAT)
    if isinstance(x, (tuple, list)):
        return const(tuple(float(v) for v in x))
    raise IRTypeError(f"cannot use {x!r} as an IR value")


def make(op_name: str, args: Sequence[Node], attrs: Mapping[str, Any] | None = None, *,
         origin: Origin | None = None) -> Node:
    """Build a node of op ``op_name``, checking arity and inferring the type."""
    spec = OPS.get(op_name)
    if spec is None:
        raise IRError(f"unknown op '{op_name}'")
    attrs = dict(attrs or {})
    org = _origin(origin)
    t = _check(spec, tuple(a.type for a in args), attrs, org)
    return Node(op_name, t, tuple(args), tuple(attrs.items()), org)


def _check(spec: OpSpec, ts: tuple[str, ...], attrs: Mapping[str, Any], org: Origin | None) -> str:
    where = f" (at {org.label()})" if org and org.label() else ""
    ar = spec.arity
    if isinstance(ar, int) and len(ts) != ar:
        raise IRTypeError(f"{spec.name}: takes {ar} arguments, got {len(ts)}{where}")
    try:
        return spec.infer(ts, attrs)
    except IRTypeError as exc:
        raise IRTypeError(f"{spec.name}: {exc}{where}") from None
    except KeyError as exc:
        raise IRTypeError(f"{spec.name}: missing attribute {exc}{where}") from None


def op(op_name: str, *args: Any, origin: Origin | None = None, **attrs: Any) -> Node:
    """Generic builder: ``op("add", a, b)``; numbers become constants."""
    like = next((a for a in args if isinstance(a, Node)), None)
    return make(op_name, [_lift(a, like) for a in args], attrs, origin=origin)


def _builder(op_name: str) -> Callable[..., Node]:
    def build(*args: Any, origin: Origin | None = None) -> Node:
        return op(op_name, *args, origin=origin)

    build.__name__ = op_name
    build.__qualname__ = op_name
    build.__doc__ = f"``{op_name}``: {OPS[op_name].doc}"
    return build


add = _builder("add")
sub = _builder("sub")
mul = _builder("mul")
div = _builder("div")
neg = _builder("neg")
mod = _builder("mod")
fmod = _builder("fmod")
pow_ = _builder("pow")
minimum = _builder("min")
maximum = _builder("max")
min_ = minimum
max_ = maximum
abs_ = _builder("abs")
floor = _builder("floor")
ceil = _builder("ceil")
fract = _builder("fract")
trunc = _builder("trunc")
round_ = _builder("round")
sign = _builder("sign")
sqrt = _builder("sqrt")
inversesqrt = _builder("inversesqrt")
exp = _builder("exp")
exp2 = _builder("exp2")
log = _builder("log")
log2 = _builder("log2")
sin = _builder("sin")
cos = _builder("cos")
tan = _builder("tan")
asin = _builder("asin")
acos = _builder("acos")
atan = _builder("atan")
atan2 = _builder("atan2")
sinh = _builder("sinh")
cosh = _builder("cosh")
tanh = _builder("tanh")
clamp = _builder("clamp")
mix = _builder("mix")
lerp = mix
smoothstep = _builder("smoothstep")
step = _builder("step")
lt = _builder("lt")
le = _builder("le")
gt = _builder("gt")
ge = _builder("ge")
eq = _builder("eq")
ne = _builder("ne")
and_ = _builder("and")
or_ = _builder("or")
xor = _builder("xor")
not_ = _builder("not")
select = _builder("select")
dot = _builder("dot")
cross = _builder("cross")
length = _builder("length")
normalize = _builder("normalize")
distance = _builder("distance")
reflect = _builder("reflect")
refract = _builder("refract")
faceforward = _builder("faceforward")


def saturate(x: Any, *, origin: Origin | None = None) -> Node:
    """clamp(x, 0, 1)."""
    return op("clamp", x, 0.0, 1.0, origin=origin)


def construct(type: str, *xs: Any, origin: Origin | None = None) -> Node:
    """A vector of ``type`` from floats (all constants: a vector constant)."""
    if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs):
        return const(tuple(float(x) for x in xs), type, origin=origin)
    return make("construct", [_lift(x) for x in xs], {"type": type}, origin=origin)


def vec2(x: Any, y: Any, *, origin: Origin | None = None) -> Node:
    """vec2 from two floats."""
    return construct(VEC2, x, y, origin=origin)


def vec3(x: Any, y: Any, z: Any, *, origin: Origin | None = None) -> Node:
    """vec3 from three floats."""
    return construct(VEC3, x, y, z, origin=origin)


def vec4(x: Any, y: Any, z: Any, w: Any, *, origin: Origin | None = None) -> Node:
    """vec4 from four floats."""
    return construct(VEC4, x, y, z, w, origin=origin)


def color(r: Any, g: Any, b: Any, *, origin: Origin | None = None) -> Node:
    """An RGB color from three floats."""
    return construct(COLOR, r, g, b, origin=origin)


def component(v: Node, index: int, *, origin: Origin | None = None) -> Node:
    """Element ``index`` of a vector, as a float."""
    return make("component", [v], {"index": int(index)}, origin=origin)


def swizzle(v: Node, mask: str, *, origin: Origin | None = None) -> Node:
    """Elements of a vector by mask (``"xyz"``, ``"zyx"``, ``"xy"``, ...)."""
    if len(mask) == 1:
        return component(v, _SWIZZLE_INDEX[mask], origin=origin)
    return make("swizzle", [v], {"mask": mask}, origin=origin)


def cast(x: Any, to: str, *, origin: Origin | None = None) -> Node:
    """Convert ``x`` to type ``to`` (see the ``cast`` op; no-op casts return ``x``)."""
    x = _lift(x)
    if x.type == to:
        return x
    return make("cast", [x], {"to": to}, origin=origin)


def tex2d(uv: Node, image: str, interpolation: str = "Linear", extension: str = "REPEAT",
          *, origin: Origin | None = None) -> Node:
    """RGBA lookup of image ``image`` at ``uv`` (images: (H, W, 4), row 0 at v = 0)."""
    return make("tex2d", [uv], {"image": image, "interpolation": interpolation,
                                "extension": extension}, origin=origin)


def lib_call(name: str, *args: Any, origin: Origin | None = None) -> tuple[Node, ...]:
    """Call LibFunc ``name``; returns one ``extract`` node per output, in order."""
    func = LIBRARY.get(name)
    if func is None:
        raise IRError(f"unknown library op '{name}' (did you call nodelib.load_all()?)")
    lifted = []
    for a, (_, t) in zip(args, func.params):
        lifted.append(const(a, t) if not isinstance(a, Node) else a)
    call = make("lib", lifted, {"func": name}, origin=origin)
    return tuple(
        make("extract", [call], {"output": oname, "index": i, "type": t}, origin=origin)
        for i, (oname, t) in enumerate(func.outputs)
    )


def _closure_builder(op_name: str) -> Callable[..., Node]:
    def build(*args: Any, origin: Origin | None = None, **kw: Any) -> Node:
        attrs = {k: kw.pop(k) for k in ("fresnel", "aniso") if k in kw}
        names = [n for n, _ in closure_params(op_name, attrs)]
        if len(args) > len(names):
            raise IRTypeError(f"{op_name}: takes {len(names)} arguments ({names})")
        values = dict(zip(names, args))
        for k, v in kw.items():
            if k not in names or k in values:
                raise IRTypeError(f"{op_name}: unexpected or repeated argument '{k}' "
                                  f"(arguments: {names})")
            values[k] = v
        missing = [n for n in names if n not in values]
        if missing:
            raise IRTypeError(f"{op_name}: missing arguments {missing}")
        types = dict(closure_params(op_name, attrs))
        lifted = [values[n] if isinstance(values[n], Node) else const(values[n], types[n])
                  for n in names]
        return make(op_name, lifted, attrs, origin=origin)

    build.__name__ = op_name
    build.__doc__ = (f"Closure ``{op_name}``; arguments by name or position: "
                     f"see :func:`closure_params`.")
    return build


bsdf_diffuse = _closure_builder("bsdf_diffuse")
bsdf_oren_nayar = _closure_builder("bsdf_oren_nayar")
bsdf_translucent = _closure_builder("bsdf_translucent")
bsdf_sheen = _closure_builder("bsdf_sheen")
bsdf_ggx = _closure_builder("bsdf_ggx")
bsdf_transparent = _closure_builder("bsdf_transparent")
bssrdf_burley = _closure_builder("bssrdf_burley")
emission = _closure_builder("emission")
background = _closure_builder("background")
holdout = _closure_builder("holdout")
closure_none = _closure_builder("closure_none")
closure_add = _closure_builder("closure_add")
closure_mix = _closure_builder("closure_mix")


def closure_scale(c: Node, weight: Any, *, origin: Origin | None = None) -> Node:
    """Closure ``c`` times a float or color weight."""
    return make("closure_scale", [c, _lift(weight)], {}, origin=origin)


def is_const(node: Node) -> bool:
    """True for ``const`` nodes."""
    return node.op == "const"


def const_value(node: Node) -> Any:
    """The value of a ``const`` node."""
    if node.op != "const":
        raise IRError(f"{node!r} is not a constant")
    return node.attr("value")


# --------------------------------------------------------------------------- programs

SURFACE = "surface"
LIGHT = "light"
STATIC = "static"
DYNAMIC = "dynamic"
PROGRAM_KINDS = (SURFACE, LIGHT, STATIC, DYNAMIC, "lowered", "generic")


@dataclass(frozen=True)
class Program:
    """Named outputs over the IR: a material, a light, or a static/dynamic part of one.

    ``outputs`` is a tuple of ``(name, node)``; ``meta`` carries small descriptive data
    (for light programs ``light_type``).
    """

    name: str
    outputs: tuple[tuple[str, Node], ...]
    kind: str = "generic"
    meta: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        names = [n for n, _ in self.outputs]
        if len(set(names)) != len(names):
            raise IRError(f"program '{self.name}': duplicate output names {names}")
        if self.kind not in PROGRAM_KINDS:
            raise IRError(f"program kind '{self.kind}' not in {PROGRAM_KINDS}")

    @cached_property
    def nodes(self) -> tuple[Node, ...]:
        """Every node the outputs use, arguments before users, each once."""
        return tuple(topo_order(n for _, n in self.outputs))

    @property
    def output_names(self) -> tuple[str, ...]:
        """The output names in order."""
        return tuple(n for n, _ in self.outputs)

    def output(self, name: str) -> Node:
        """The node of output ``name``."""
        for n, node in self.outputs:
            if n == name:
                return node
        raise KeyError(f"program '{self.name}' has no output '{name}'")

    def has_output(self, name: str) -> bool:
        """True if the program has output ``name``."""
        return any(n == name for n, _ in self.outputs)

    def params(self) -> dict[str, Node]:
        """The ``param`` nodes by name."""
        return {n.attr("name"): n for n in self.nodes if n.op == "param"}

    def channels(self) -> dict[str, Node]:
        """The ``channel`` leaves by name."""
        return {n.attr("name"): n for n in self.nodes if n.op == "channel"}

    def get_meta(self, key: str, default: Any = None) -> Any:
        """A value from ``meta``."""
        return dict(self.meta).get(key, default)

    def with_outputs(self, outputs: Iterable[tuple[str, Node]], kind: str | None = None,
                     name: str | None = None) -> "Program":
        """A program like this one with other outputs (and optionally kind/name)."""
        return Program(name if name is not None else self.name, tuple(outputs),
                       kind or self.kind, self.meta)

    def op_count(self) -> int:
        """Number of op nodes (leaves and constants not counted)."""
        return sum(1 for n in self.nodes if not OPS[n.op].leaf)


def surface_program(name: str, surface: Node, alpha: Node | None = None,
                    displacement: Node | None = None) -> Program:
    """A material: its surface closure, optional alpha (float or color), displacement."""
    outs: list[tuple[str, Node]] = [("surface", surface)]
    if surface.type != CLOSURE:
        raise IRTypeError(f"surface of '{name}' must be a closure, got {surface.type}")
    if alpha is not None:
        if alpha.type not in (FLOAT, COLOR):
            raise IRTypeError(f"alpha of '{name}' must be float or color, got {alpha.type}")
        outs.append(("alpha", alpha))
    if displacement is not None:
        if displacement.type != VEC3:
            raise IRTypeError(f"displacement of '{name}' must be vec3")
        outs.append(("displacement", displacement))
    return Program(name, tuple(outs), SURFACE)


def light_program(light_type: str, *, L: Node, radiance: Node, distance: Node,
                  diffuse_factor: Node | None = None,
                  specular_factor: Node | None = None,
                  irradiance: tuple[Node, Node] | None = None,
                  mis: tuple[Node, Node, Node, Node] | None = None) -> Program:
    """A light shader: outputs :data:`LIGHT_OUTPUTS` for one light sample at ``geom('P')``,
    :data:`IRRADIANCE_OUTPUTS` when ``irradiance`` (value, exact) is given and
    :data:`MIS_OUTPUTS` when ``mis`` (pdf, eval_radiance, eval_pdf, eval_mis) is."""
    outs = {
        "L": L,
        "radiance": radiance,
        "distance": distance,
        "diffuse_factor": diffuse_factor if diffuse_factor is not None else const(1.0),
        "specular_factor": specular_factor if specular_factor is not None else const(1.0),
    }
    expected = dict(LIGHT_OUTPUTS)
    if irradiance is not None:
        outs["irradiance"], outs["irradiance_exact"] = irradiance
        expected.update(IRRADIANCE_OUTPUTS)
    if mis is not None:
        outs.update(zip(MIS_OUTPUTS, mis))
        expected.update(MIS_OUTPUTS)
    for k, t in expected.items():
        if outs[k].type != t:
            raise IRTypeError(f"light '{light_type}': output {k} must be {t}, "
                              f"got {outs[k].type}")
    return Program(light_type, tuple(outs.items()), LIGHT, (("light_type", light_type),))


def rewrite(program: Program, fn: Callable[[Node, Node], Node],
            outputs: Iterable[str] | None = None) -> Program:
    """Rebuild ``program`` bottom-up.

    For every node (arguments first) ``fn(original, rebuilt)`` returns its replacement,
    where ``rebuilt`` is the original over the already-replaced arguments.
    """
    memo: dict[Node, Node] = {}
    for n in program.nodes:
        new_args = tuple(memo[a] for a in n.args)
        rebuilt = n if all(x is y for x, y in zip(new_args, n.args)) else n.with_args(new_args)
        memo[n] = fn(n, rebuilt)
    names = set(outputs) if outputs is not None else None
    return program.with_outputs(
        (name, memo[node]) for name, node in program.outputs if names is None or name in names
    )


def substitute(program: Program, mapping: Mapping[Node, Node]) -> Program:
    """Replace nodes (structurally matched) by others, everywhere in ``program``."""
    return rewrite(program, lambda orig, new: mapping.get(orig, new))


# --------------------------------------------------------------------------- validation


def validate(program: Program, *, allow: Iterable[str] | None = None) -> None:
    """Check every node of ``program`` against :data:`OPS`; raise :class:`ValidationError`.

    Checks: known ops, arity and types (re-inferred from the arguments), stored types
    match, constants' values, ``lib``/``extract`` pairing, unique param definitions,
    and that no output is a tuple.  ``allow`` restricts the permitted ops (e.g. the
    dynamic program may not contain ``geom``).
    """
    problems: list[str] = []
    allowed = set(allow) if allow is not None else None
    params: dict[str, Node] = {}
    for n in program.nodes:
        where = f" at {n.origin.label()}" if n.origin and n.origin.label() else ""
        spec = OPS.get(n.op)
        if spec is None:
            problems.append(f"unknown op '{n.op}'{where}")
            continue
        if allowed is not None and n.op not in allowed:
            problems.append(f"op '{n.op}' not allowed in a {program.kind} program{where}")
        try:
            t = _check(spec, tuple(a.type for a in n.args), dict(n.attrs), n.origin)
            if t != n.type:
                problems.append(f"{n.op}: stored type {n.type}, inferred {t}{where}")
        except IRTypeError as exc:
            problems.append(str(exc))
        if n.op == "extract" and n.args and n.args[0].op == "lib":
            func = LIBRARY.get(n.args[0].attr("func"))
            i = n.attr("index")
            if func is None or not isinstance(i, int) or not 0 <= i < len(func.outputs) \
                    or func.outputs[i] != (n.attr("output"), n.type):
                problems.append(f"extract {n.attr('output')!r}: no such lib output{where}")
        if n.op == "param":
            other = params.setdefault(n.attr("name"), n)
            if other != n:
                problems.append(f"param '{n.attr('name')}' defined twice with different "
                                f"type/default/kind{where}")
        for a in n.args:
            if a.type == TUPLE and n.op != "extract":
                problems.append(f"{n.op} uses a lib tuple directly (use extract){where}")
    for name, node in program.outputs:
        if node.type == TUPLE:
            problems.append(f"output '{name}' is a lib tuple")
    if problems:
        raise ValidationError(problems)


# --------------------------------------------------------------------------- printing


def node_label(node: Node) -> str:
    """Short human-readable name of a node for messages and trails."""
    bits = [node.op]
    for key in ("name", "func", "value", "mask", "index", "to", "image"):
        v = node.attr(key)
        if v is not None:
            bits.append(f"{key}={v}")
            break
    where = f" @{node.origin.label()}" if node.origin and node.origin.label() else ""
    return f"{' '.join(bits)}:{node.type}#{digest(node)[:6]}{where}"


def format_program(program: Program) -> str:
    """SSA-style listing of a program (for debugging and test failure messages)."""
    ids: dict[Node, str] = {}
    lines = [f"program {program.name} ({program.kind})"]
    for i, n in enumerate(program.nodes):
        ids[n] = f"%{i}"
        attrs = ", ".join(f"{k}={v!r}" for k, v in n.attrs)
        args = ", ".join(ids[a] for a in n.args)
        inner = ", ".join(x for x in (args, attrs) if x)
        lines.append(f"  %{i}: {n.type} = {n.op}({inner})")
    for name, node in program.outputs:
        lines.append(f"  out {name} = {ids[node]}")
    return "\n".join(lines)

