"""numpy backend: the executable definition of the IR, vectorised over N samples.

It evaluates static programs at bake time, dynamic programs as the CPU fallback of the
relighting, and constants in the constant-folding pass (so folding can never disagree
with evaluation).  The backend is one table, :data:`NUMPY_OPS`, mapping every IR op to a
callable ``impl(args, node, env) -> array``; there is no per-op branching elsewhere.

Values: float types are ``float32`` (``(N,)`` scalars, ``(N, k)`` vectors), ``int`` and
``string`` are ``int32``, ``bool`` is ``bool``.  Constants and other per-program values
have ``N = 1`` and broadcast.  Elementwise ops widen ``float`` arguments over a vector
result (``(N,) -> (N, 1)``) before calling the table entry.

Entry points: :func:`evaluate` (named outputs of a program), :func:`shade` (a surface
program against lights: what the relighting computes per shading sample), :func:`fold`
(one node over constant arguments, for the constant folder).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .. import ir
from ..ir import BOOL, COLOR, FLOAT, INT, STRING, TUPLE, VEC2, VEC3, VEC4, Node, Program
from ..nodelib import LIBRARY
from ..closures import (GLOSSY_OUTPUTS, LAMBERT, LAMBERT_N, LAMBERT_SHADOW, glossy_pdf,
                        glossy_sampler, lambert_estimate, mis_samples)

#: numpy dtype of each IR type.
DTYPES: dict[str, Any] = {
    FLOAT: np.float32, INT: np.int32, BOOL: np.bool_, STRING: np.int32,
    VEC2: np.float32, VEC3: np.float32, VEC4: np.float32, COLOR: np.float32,
}

#: Additive recurrence (R2 sequence) for light samples; shared with the GLSL kernel.
R2_STEP = (0.7548776662466927, 0.5698402909980532)
#: Constant mixed into the second rotation hash (glsl.HELPERS ``ls_sample_u``).
ROTATION_SALT = 0x9E3779B9


def _hash32(x: np.ndarray) -> np.ndarray:
    """A 32-bit integer mix (the 'lowbias32' constants); GLSL's ``ls_hash``."""
    x = np.asarray(x).astype(np.uint32)
    x = x ^ (x >> np.uint32(16))
    x = x * np.uint32(0x7FEB352D)
    x = x ^ (x >> np.uint32(15))
    x = x * np.uint32(0x846CA68B)
    return x ^ (x >> np.uint32(16))


def sample_rotation(index: np.ndarray) -> np.ndarray:
    """Per shading sample ``index`` the ``(N, 2)`` float32 offset in [0, 1) added to its
    light samples' numbers: 24 bits of two hashes of the index (exact in float32).

    Every shading sample sees the same R2 pattern shifted by its own offset (a
    Cranley-Patterson rotation), so light samples are decorrelated between neighbouring
    shading samples: soft shadows, area-light highlights and the world's occlusion
    become noise that the pixel filter averages instead of copies of the pattern.
    """
    h1 = _hash32(index)
    h2 = _hash32(h1 ^ np.uint32(ROTATION_SALT))
    scale = np.float32(2.0 ** -24)
    return np.stack([(h1 >> np.uint32(8)).astype(np.float32) * scale,
                     (h2 >> np.uint32(8)).astype(np.float32) * scale], axis=1)


class EvaluationError(ir.IRError):
    """The environment lacks something a program needs (a geometry input, an image...)."""


@dataclass
class Env:
    """What leaves resolve to during one evaluation.

    ``geom`` geometry inputs by name, ``params`` parameter values by name (defaults
    otherwise), ``channels`` cached values by channel name, ``light`` the current light's
    :data:`ir.LIGHT_INPUTS`, ``light_sample`` the ``(1, 2)`` or ``(N, 2)`` sample numbers,
    ``images`` texture arrays ``(H, W, C)`` (row 0 at v = 0) by image id,
    ``sample_index`` the shading samples' indices in the bake (their light-sample
    rotation, :func:`sample_rotation`; None: ``0 .. n - 1``).
    """

    n: int = 1
    geom: Mapping[str, Any] = field(default_factory=dict)
    params: Mapping[str, Any] = field(default_factory=dict)
    channels: Mapping[str, Any] = field(default_factory=dict)
    light: Mapping[str, Any] = field(default_factory=dict)
    light_sample: Any = None
    images: Mapping[str, np.ndarray] = field(default_factory=dict)
    sample_index: Any = None


# --------------------------------------------------------------------------- values


def as_value(x: Any, t: str) -> np.ndarray:
    """``x`` as a backend value of type ``t``: shape ``(m,)`` or ``(m, k)``."""
    a = np.asarray(x, dtype=DTYPES[t])
    if ir.is_vector(t):
        k = ir.TYPE_SIZE[t]
        if a.ndim == 1:
            if a.shape[0] != k:
                raise EvaluationError(f"{t} value of shape {a.shape}")
            a = a[None, :]
        elif a.ndim != 2 or a.shape[1] != k:
            raise EvaluationError(f"{t} value of shape {a.shape}")
        return a
    if a.ndim == 0:
        return a.reshape(1)
    if a.ndim != 1:
        raise EvaluationError(f"{t} value of shape {a.shape}")
    return a


def const_array(value: Any, t: str) -> np.ndarray:
    """A constant's value as a ``(1,)``/``(1, k)`` array (strings become their ids)."""
    if t == STRING:
        value = ir.string_id(value)
    return as_value(value, t)


def to_python(arr: np.ndarray, t: str) -> Any:
    """Inverse of :func:`const_array` for one-element arrays (for folding)."""
    a = np.asarray(arr)
    if ir.is_vector(t):
        return tuple(float(v) for v in a.reshape(-1, ir.TYPE_SIZE[t])[0])
    v = a.reshape(-1)[0]
    return {FLOAT: float, INT: int, BOOL: bool}[t](v)


def full(arr: np.ndarray, n: int) -> np.ndarray:
    """Broadcast a value to ``n`` samples (a fresh contiguous array)."""
    shape = (n,) + arr.shape[1:]
    return np.ascontiguousarray(np.broadcast_to(arr, shape))


# --------------------------------------------------------------------------- the table

Impl = Callable[[Sequence[np.ndarray], Node, Env], Any]


def _u(f: Callable[[np.ndarray], np.ndarray]) -> Impl:
    return lambda a, n, e: f(a[0])


def _b(f: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Impl:
    return lambda a, n, e: f(a[0], a[1])


def _vec(a: np.ndarray) -> np.ndarray:
    return a[..., None]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # Components summed left to right: bit-identical to np.sum over a last axis this
    # short (its pairwise sum starts at 8), and 7-9x faster than the reduction.
    p = a * b
    if p.dtype != np.float32:
        p = p.astype(np.float32)
    if p.ndim < 2:
        return np.sum(p, axis=-1, dtype=np.float32)
    out = np.ascontiguousarray(p[..., 0])
    for i in range(1, p.shape[-1]):
        out = out + p[..., i]
    return out


def _length(v: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(v, v))


def _refract(i: np.ndarray, n: np.ndarray, eta: np.ndarray) -> np.ndarray:
    # GLSL's definition: zero vector on total internal reflection.
    d = _dot(n, i)
    k = np.float32(1) - eta * eta * (np.float32(1) - d * d)
    r = eta[..., None] * i - (eta * d + np.sqrt(np.maximum(k, 0)))[..., None] * n
    return np.where(_vec(k < 0), np.float32(0), r)


def _param(a: Sequence[np.ndarray], n: Node, e: Env) -> np.ndarray:
    name = n.attr("name")
    v = e.params.get(name, n.attr("default"))
    if n.type == STRING and isinstance(v, str):
        v = ir.string_id(v)
    return as_value(v, n.type)


def _lookup(table: str) -> Impl:
    def impl(a: Sequence[np.ndarray], n: Node, e: Env) -> np.ndarray:
        name = n.attr("name")
        source = getattr(e, table)
        if name not in source:
            where = f" (needed by {n.origin.label()})" if n.origin else ""
            raise EvaluationError(f"no {table} value '{name}' in the environment{where}")
        return as_value(source[name], n.type)

    return impl


def _light_sample(a: Sequence[np.ndarray], n: Node, e: Env) -> np.ndarray:
    if e.light_sample is None:
        raise EvaluationError("light_sample used outside a light evaluation")
    return as_value(e.light_sample, VEC2)


def _construct(a: Sequence[np.ndarray], n: Node, e: Env) -> np.ndarray:
    return np.stack(np.broadcast_arrays(*a), axis=-1).astype(np.float32)


def _swizzle(a: Sequence[np.ndarray], n: Node, e: Env) -> np.ndarray:
    return a[0][:, [ir._SWIZZLE_INDEX[c] for c in n.attr("mask")]]


def _splat(k: int) -> Callable[[np.ndarray], np.ndarray]:
    return lambda x: np.repeat(x[:, None], k, axis=1)


#: Conversions by (from, to), used by the ``cast`` op.
CASTS: dict[tuple[str, str], Callable[[np.ndarray], np.ndarray]] = {
    (FLOAT, INT): lambda x: x.astype(np.int32),  # truncation, as GLSL int()
    (FLOAT, BOOL): lambda x: x != 0,
    (INT, FLOAT): lambda x: x.astype(np.float32),
    (INT, BOOL): lambda x: x != 0,
    (BOOL, FLOAT): lambda x: x.astype(np.float32),
    (BOOL, INT): lambda x: x.astype(np.int32),
    (FLOAT, FLOAT): lambda x: x,
    (INT, INT): lambda x: x,
    (BOOL, BOOL): lambda x: x,
    (VEC3, COLOR): lambda x: x,
    (COLOR, VEC3): lambda x: x,
    **{(FLOAT, t): _splat(ir.TYPE_SIZE[t]) for t in ir.VECTOR_TYPES},
}


def _cast(a: Sequence[np.ndarray], n: Node, e: Env) -> np.ndarray:
    return CASTS[(n.args[0].type, n.type)](a[0])


def _select(a: Sequence[np.ndarray], n: Node, e: Env) -> np.ndarray:
    cond = a[0]
    if a[1].ndim == 2:
        cond = cond[:, None]
    return np.where(cond, a[1], a[2])


def _lib(a: Sequence[np.ndarray], n: Node, e: Env) -> tuple[np.ndarray, ...]:
    func = LIBRARY[n.attr("func")]
    outs = func.numpy(*a)
    if len(outs) != len(func.outputs):
        raise EvaluationError(f"lib '{func.name}' returned {len(outs)} outputs, "
                              f"declares {len(func.outputs)}")
    return tuple(as_value(o, t) for o, (_, t) in zip(outs, func.outputs))


def _extract(a: Sequence[np.ndarray], n: Node, e: Env) -> np.ndarray:
    return a[0][n.attr("index")]  # type: ignore[index]


# ----- textures


def _wrap(i: np.ndarray, size: int, extension: str) -> tuple[np.ndarray, np.ndarray]:
    """Texel index after the extension mode, and whether the texel is inside (CLIP)."""
    inside = (i >= 0) & (i < size)
    if extension == "REPEAT":
        return np.mod(i, size), np.ones_like(inside)
    if extension == "MIRROR":
        period = np.mod(i, 2 * size)
        return np.where(period < size, period, 2 * size - 1 - period), np.ones_like(inside)
    return np.clip(i, 0, size - 1), inside if extension == "CLIP" else np.ones_like(inside)


def _bspline_weights(t: np.ndarray) -> list[np.ndarray]:
    # Uniform cubic B-spline (Cycles' "Cubic" interpolation).
    return [(1 - t) ** 3 / 6, (3 * t**3 - 6 * t**2 + 4) / 6,
            (-3 * t**3 + 3 * t**2 + 3 * t + 1) / 6, t**3 / 6]


def _tex2d(a: Sequence[np.ndarray], n: Node, e: Env) -> np.ndarray:
    image = n.attr("image")
    if image not in e.images:
        where = f" (at {n.origin.label()})" if n.origin else ""
        raise EvaluationError(f"image '{image}' is not loaded{where}")
    img = np.asarray(e.images[image], dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    h, w, c = img.shape
    if c < 4:  # grey -> RGB, missing alpha = 1
        rgb = img[..., :3] if c >= 3 else np.repeat(img[..., :1], 3, axis=-1)
        img = np.concatenate([rgb, np.ones((h, w, 1), np.float32)], axis=-1)
    ext = n.attr("extension")
    u = a[0][:, 0].astype(np.float64) * w
    v = a[0][:, 1].astype(np.float64) * h

    def fetch(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        x, inx = _wrap(ix, w, ext)
        y, iny = _wrap(iy, h, ext)
        return img[y, x] * (inx & iny)[:, None]

    interp = n.attr("interpolation")
    if interp == "Closest":
        out = fetch(np.floor(u).astype(np.int64), np.floor(v).astype(np.int64))
    elif interp == "Linear":
        x, y = u - 0.5, v - 0.5
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
        out = ((1 - fy) * ((1 - fx) * fetch(x0, y0) + fx * fetch(x0 + 1, y0))
               + fy * ((1 - fx) * fetch(x0, y0 + 1) + fx * fetch(x0 + 1, y0 + 1)))
    else:  # Cubic and Smart (no derivatives at bake time: cubic)
        x, y = u - 0.5, v - 0.5
        x0, y0 = np.floor(x), np.floor(y)
        wx, wy = _bspline_weights(x - x0), _bspline_weights(y - y0)
        x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
        out = np.zeros((len(u), 4))
        for j in range(4):
            for i in range(4):
                out += (wx[i] * wy[j])[:, None] * fetch(x0 + i - 1, y0 + j - 1)
    return out.astype(np.float32)


NUMPY_OPS: dict[str, Impl] = {
    # leaves
    "const": lambda a, n, e: const_array(n.attr("value"), n.type),
    "param": _param,
    "geom": _lookup("geom"),
    "channel": _lookup("channels"),
    "light": _lookup("light"),
    "light_sample": _light_sample,
    # arithmetic
    "add": _b(np.add),
    "sub": _b(np.subtract),
    "mul": _b(np.multiply),
    "div": _b(np.divide),
    "neg": _u(np.negative),
    "mod": lambda a, n, e: a[0] - a[1] * np.floor(a[0] / a[1]),
    "fmod": lambda a, n, e: a[0] - a[1] * np.trunc(a[0] / a[1]),
    "pow": _b(np.power),
    "min": _b(np.minimum),
    "max": _b(np.maximum),
    "abs": _u(np.abs),
    "floor": _u(np.floor),
    "ceil": _u(np.ceil),
    "fract": lambda a, n, e: a[0] - np.floor(a[0]),
    "trunc": _u(np.trunc),
    "round": lambda a, n, e: np.floor(a[0] + np.float32(0.5)),
    "sign": _u(np.sign),
    "sqrt": _u(np.sqrt),
    "inversesqrt": lambda a, n, e: np.float32(1) / np.sqrt(a[0]),
    "exp": _u(np.exp),
    "exp2": _u(np.exp2),
    "log": _u(np.log),
    "log2": _u(np.log2),
    "sin": _u(np.sin),
    "cos": _u(np.cos),
    "tan": _u(np.tan),
    "asin": _u(np.arcsin),
    "acos": _u(np.arccos),
    "atan": _u(np.arctan),
    "atan2": _b(np.arctan2),
    "sinh": _u(np.sinh),
    "cosh": _u(np.cosh),
    "tanh": _u(np.tanh),
    "clamp": lambda a, n, e: np.minimum(np.maximum(a[0], a[1]), a[2]),
    "mix": lambda a, n, e: a[0] * (np.float32(1) - a[2]) + a[1] * a[2],
    "smoothstep": lambda a, n, e: _smoothstep(a[0], a[1], a[2]),
    "step": lambda a, n, e: np.where(a[1] < a[0], np.float32(0), np.float32(1)),
    # comparisons and logic
    "lt": _b(np.less),
    "le": _b(np.less_equal),
    "gt": _b(np.greater),
    "ge": _b(np.greater_equal),
    "eq": _b(np.equal),
    "ne": _b(np.not_equal),
    "and": _b(np.logical_and),
    "or": _b(np.logical_or),
    "xor": _b(np.logical_xor),
    "not": _u(np.logical_not),
    "select": _select,
    # vectors
    "construct": _construct,
    "component": lambda a, n, e: a[0][:, n.attr("index")],
    "swizzle": _swizzle,
    "cast": _cast,
    "dot": _b(_dot),
    "cross": lambda a, n, e: np.cross(*np.broadcast_arrays(a[0], a[1])).astype(np.float32),
    "length": _u(_length),
    "normalize": lambda a, n, e: a[0] / _length(a[0])[:, None],
    "distance": lambda a, n, e: _length(a[0] - a[1]),
    "reflect": lambda a, n, e: a[0] - np.float32(2) * _dot(a[1], a[0])[:, None] * a[1],
    "refract": lambda a, n, e: _refract(a[0], a[1], a[2]),
    "faceforward": lambda a, n, e: np.where(_vec(_dot(a[2], a[1]) < 0), a[0], -a[0]),
    # textures and library ops
    "tex2d": _tex2d,
    "lib": _lib,
    "extract": _extract,
}


def _smoothstep(e0: np.ndarray, e1: np.ndarray, x: np.ndarray) -> np.ndarray:
    t = np.minimum(np.maximum((x - e0) / (e1 - e0), np.float32(0)), np.float32(1))
    return t * t * (np.float32(3) - np.float32(2) * t)


# --------------------------------------------------------------------------- evaluation


#: One node's evaluation, looked up once: (impl, node, argument positions in a plan,
#: which arguments widen over a vector result or None, result dtype or None for tuples).
Step = tuple[Any, Node, tuple[int, ...], "tuple[bool, ...] | None", Any]


def _step(node: Node, argpos: tuple[int, ...] = ()) -> Step:
    """What evaluating ``node`` needs from the tables (raises for an op without one)."""
    impl = NUMPY_OPS.get(node.op)
    if impl is None:
        if node.op in ir.CLOSURE_OPS:
            raise EvaluationError(f"closure op '{node.op}' must be lowered before evaluation "
                                  f"(closures.lower_surface)")
        raise EvaluationError(f"numpy backend has no op '{node.op}'")
    widen = None
    if ir.OPS[node.op].elementwise and ir.is_vector(node.type):
        flags = tuple(not ir.is_vector(a.type) for a in node.args)
        widen = flags if any(flags) else None
    dtype = None if node.type == TUPLE else DTYPES[node.type]
    return impl, node, argpos, widen, dtype


def _run_step(step: Step, args: list, env: Env) -> Any:
    """One node's value from its arguments' (``step`` from :func:`_step`)."""
    impl, node, _, widen, dtype = step
    if widen is not None:
        args = [_vec(x) if w else x for x, w in zip(args, widen)]
    out = impl(args, node, env)
    if dtype is None:
        return out
    out = np.asarray(out)
    return out if out.dtype == dtype else out.astype(dtype)


def _apply(node: Node, args: Sequence[Any], env: Env) -> Any:
    return _run_step(_step(node), list(args), env)


def run(nodes: Iterable[Node], env: Env, memo: dict[Node, Any]) -> dict[Node, Any]:
    """Evaluate ``nodes`` (arguments first) into ``memo``; values already there are kept."""
    with np.errstate(all="ignore"):  # IEEE results (inf, nan) are the IR's semantics
        for node in nodes:
            if node not in memo:
                memo[node] = _apply(node, [memo[a] for a in node.args], env)
    return memo


_UNSET = object()


@dataclass(frozen=True)
class Plan:
    """Some outputs of a program flattened for evaluation: its distinct nodes,
    arguments first (structurally equal nodes once, as :func:`ir.topo_order`), each
    with what :func:`_step` looks up once, and the arguments as positions.

    Made once per program and outputs (:func:`plan_for`): evaluating by position
    skips what a node-keyed memo pays on every call (hashing, and the structural
    comparison of equal nodes built apart)."""

    nodes: tuple[Node, ...]
    steps: tuple[Step, ...]  # per node (:func:`_step`), arguments as positions
    roots: tuple[int, ...]  # the positions of the roots, in the order given
    #: Per node, whether it depends on the light inputs (:func:`light_dependent`).
    light_dep: tuple[bool, ...]
    #: Per node, whether it depends on a light sample's numbers (:func:`sample_dependent`).
    sample_dep: tuple[bool, ...]

    def reached(self, roots: Iterable[int]) -> list[int]:
        """Positions the given root positions depend on (themselves included), in
        evaluation order."""
        seen: set[int] = set()
        stack = list(roots)
        while stack:
            i = stack.pop()
            if i not in seen:
                seen.add(i)
                stack.extend(self.steps[i][2])
        return sorted(seen)


def make_plan(roots: Sequence[Node]) -> Plan:
    """The :class:`Plan` of ``roots`` (see :func:`plan_for` for the cached one)."""
    order = ir.topo_order(roots)
    pos: dict[Node, int] = {}
    for i, node in enumerate(order):
        pos[node] = i
    steps = [_step(node, tuple(pos[a] for a in node.args)) for node in order]
    dep: list[bool] = []
    per_sample: list[bool] = []
    for node, step in zip(order, steps):
        dep.append(node.op == "light" or any(dep[j] for j in step[2]))
        per_sample.append(node.op == "light_sample" or any(per_sample[j] for j in step[2]))
    return Plan(tuple(order), tuple(steps), tuple(pos[r] for r in roots), tuple(dep),
                tuple(per_sample))


_PLANS: "OrderedDict[tuple[int, tuple[str, ...]], tuple[Program, Plan]]" = OrderedDict()
_PLANS_LOCK = threading.Lock()
#: Programs whose plans are kept (least recently used dropped): a session's materials
#: and lights, and the dynamic programs of its recent edits.
PLAN_CACHE_SIZE = 512


def plan_for(program: Program, outputs: Sequence[str]) -> Plan:
    """The :class:`Plan` of ``program``'s ``outputs``, made once and kept (programs
    are immutable; the entry holds the program, so its id cannot be reused)."""
    key = (id(program), tuple(outputs))
    with _PLANS_LOCK:
        hit = _PLANS.get(key)
        if hit is not None and hit[0] is program:
            _PLANS.move_to_end(key)
            return hit[1]
    plan = make_plan([program.output(n) for n in outputs])
    with _PLANS_LOCK:
        _PLANS[key] = (program, plan)
        while len(_PLANS) > PLAN_CACHE_SIZE:
            _PLANS.popitem(last=False)
    return plan


def run_plan(plan: Plan, positions: Iterable[int], env: Env, values: list) -> list:
    """Evaluate the nodes at ``positions`` (in evaluation order) into ``values`` (one
    slot per plan node; slots already set are kept); returns ``values``."""
    steps = plan.steps
    with np.errstate(all="ignore"):  # IEEE results (inf, nan) are the IR's semantics
        for i in positions:
            if values[i] is not _UNSET:
                continue
            step = steps[i]
            values[i] = _run_step(step, [values[j] for j in step[2]], env)
    return values


def evaluate(program: Program, env: Env,
             outputs: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """Evaluate the named outputs of ``program`` (all by default), each of length ``env.n``."""
    names = tuple(outputs) if outputs is not None else tuple(program.output_names)
    plan = plan_for(program, names)
    values = run_plan(plan, range(len(plan.nodes)), env, [_UNSET] * len(plan.nodes))
    return {n: full(values[r], env.n) for n, r in zip(names, plan.roots)}


def fold(node: Node, args: Sequence[Node]) -> Node | None:
    """``node`` over constant ``args`` folded to a constant, or None if not foldable.

    Uses the same table as evaluation, at N = 1, so folding never disagrees with it.
    """
    if node.op not in NUMPY_OPS or ir.OPS[node.op].leaf or node.op == "tex2d" \
            or node.type in (TUPLE, ir.CLOSURE):
        return None
    vals = [const_array(a.attr("value"), a.type) for a in args]
    with np.errstate(all="ignore"):
        out = _apply(node.with_args(args), vals, Env())
    return ir.const(to_python(out, node.type), node.type, origin=node.origin)


def fold_extract(node: Node, lib_args: Sequence[Node]) -> Node | None:
    """An ``extract`` of a ``lib`` call whose arguments are all constants, folded."""
    lib = node.args[0]
    vals = [const_array(a.attr("value"), a.type) for a in lib_args]
    with np.errstate(all="ignore"):
        outs = _apply(lib.with_args(lib_args), vals, Env())
    out = outs[node.attr("index")]
    return ir.const(to_python(out, node.type), node.type, origin=node.origin)


# --------------------------------------------------------------------------- shading


@dataclass(frozen=True)
class LightInstance:
    """One light in a scene: its light program, parameter values and sample count."""

    program: Program
    params: Mapping[str, Any] = field(default_factory=dict)
    samples: int = 1
    name: str = ""


def light_sample_uv(j: int, index: np.ndarray | None = None) -> np.ndarray:
    """Sample ``j``'s random numbers, ``fract(0.5 + j * R2_STEP)`` in float32 (as GLSL),
    ``(1, 2)``; with the shading samples' ``index``, rotated per sample (``(N, 2)``:
    ``fract(that + sample_rotation(index))``, GLSL's ``ls_sample_u``)."""
    s = np.float32(0.5) + np.float32(j) * np.asarray(R2_STEP, dtype=np.float32)
    u = (s - np.floor(s)).astype(np.float32)[None, :]
    if index is None:
        return u
    r = u + sample_rotation(index)
    return (r - np.floor(r)).astype(np.float32)


def light_dependent(program: Program) -> set[Node]:
    """Nodes of ``program`` that depend on the ``light`` inputs."""
    dep: set[Node] = set()
    for n in program.nodes:
        if n.op == "light" or any(a in dep for a in n.args):
            dep.add(n)
    return dep


def sample_dependent(program: Program) -> set[Node]:
    """Nodes of a light program that depend on the sample's numbers
    (``light_sample()``): the rest is the same for every sample of a shading point."""
    dep: set[Node] = set()
    for n in program.nodes:
        if n.op == "light_sample" or any(a in dep for a in n.args):
            dep.add(n)
    return dep


def light_reads_normal(program: Program) -> bool:
    """Whether a light program samples about the shading sample's normal
    (``geom('Ng')``: the world light); its callers must then pass one."""
    return any(n.op == "geom" and n.attr("name") == "Ng" for n in program.nodes)


class LightSamples:
    """One light's samples at positions ``P`` ``(N, 3)``: what does not depend on the
    sample's numbers (:func:`sample_dependent`: an area light's corner weights, a
    sphere's cone) is evaluated once, and :meth:`at` evaluates the rest for sample ``j``
    (the GLSL light module's ``_prep`` and ``_sample`` functions).  The values are those
    of evaluating the whole program per sample.

    ``index``: the points' shading-sample indices (their rotation; None: the unrotated
    pattern, the same numbers at every point); ``Ng``: their geometric normals facing
    the viewer ``(N, 3)`` (``shade.shading_points``), for lights that sample about it."""

    def __init__(self, light: LightInstance, P: np.ndarray,
                 index: np.ndarray | None = None, Ng: np.ndarray | None = None):
        geom = {"P": P}
        if Ng is not None:
            geom["Ng"] = np.asarray(Ng, np.float32)
        elif light_reads_normal(light.program):
            raise EvaluationError(f"light '{light.name or light.program.name}' samples "
                                  f"about the shading normal: pass Ng")
        self.light, self.index, self.n = light, index, len(P)
        self._geom = geom
        self._names = tuple(ir.LIGHT_OUTPUTS) + (("pdf",) if has_mis(light.program) else ())
        self._plan = plan = plan_for(light.program, self._names)
        self._per_sample = [i for i, d in enumerate(plan.sample_dep) if d]
        env = Env(n=self.n, geom=geom, params=light.params)
        self._base = run_plan(plan, [i for i, d in enumerate(plan.sample_dep) if not d],
                              env, [_UNSET] * len(plan.nodes))

    def at(self, j: int) -> dict[str, np.ndarray]:
        """The light program's outputs for sample ``j``, each of length ``N``."""
        env = Env(n=self.n, geom=self._geom, params=self.light.params,
                  light_sample=light_sample_uv(j, self.index))
        values = run_plan(self._plan, self._per_sample, env, self._base.copy())
        return {k: full(values[r], self.n) for k, r in zip(self._names, self._plan.roots)}


def has_irradiance(program: Program) -> bool:
    """Whether a light program gives its Lambertian irradiance in closed form
    (:data:`ir.IRRADIANCE_OUTPUTS`)."""
    return all(program.has_output(k) for k in ir.IRRADIANCE_OUTPUTS)


def has_mis(program: Program) -> bool:
    """Whether a light program can be evaluated along any direction
    (:data:`ir.MIS_OUTPUTS`), so that glossy lobes' own samples combine with its."""
    return all(program.has_output(k) for k in ir.MIS_OUTPUTS)


def light_mis(light: LightInstance, P: np.ndarray, Ng: np.ndarray) -> np.ndarray:
    """Where ``(n,)`` bool a light's evaluation describes its shape (``eval_mis``)."""
    n = len(P)
    plan = plan_for(light.program, ("eval_mis",))
    env = Env(n=n, geom={"P": P, "Ng": np.asarray(Ng, np.float32)}, params=light.params)
    values = run_plan(plan, plan.reached(list(plan.roots)), env, [_UNSET] * len(plan.nodes))
    return full(values[plan.roots[0]], n) > np.float32(0.5)


class LightEval:
    """A light's emitted radiance ``(n, 3)`` and sampling pdf ``(n,)`` toward directions
    ``Wi`` from ``P`` (the GLSL light module's ``eval_function``): what does not depend on
    the direction is evaluated once."""

    def __init__(self, light: LightInstance, P: np.ndarray, Ng: np.ndarray):
        self.light, self.n = light, len(P)
        self._geom = {"P": P, "Ng": np.asarray(Ng, np.float32)}
        self._plan = plan = plan_for(light.program, ("eval_radiance", "eval_pdf"))
        dep: list[bool] = []
        for node, step in zip(plan.nodes, plan.steps):
            dep.append((node.op == "geom" and node.attr("name") == "Wi")
                       or any(dep[j] for j in step[2]))
        self._dep = [i for i in range(len(plan.nodes)) if dep[i]]
        env = Env(n=self.n, geom={**self._geom, "Wi": np.zeros((self.n, 3), np.float32)},
                  params=light.params)
        self._base = run_plan(plan, [i for i in range(len(plan.nodes)) if not dep[i]], env,
                              [_UNSET] * len(plan.nodes))

    def at(self, Wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(eval_radiance, eval_pdf)`` toward the unit directions ``Wi`` ``(n, 3)``."""
        env = Env(n=self.n, geom={**self._geom, "Wi": np.asarray(Wi, np.float32)},
                  params=self.light.params)
        values = run_plan(self._plan, self._dep, env, self._base.copy())
        le, pdf = (full(values[r], self.n) for r in self._plan.roots)
        return le.astype(np.float32), pdf.astype(np.float32)


def light_irradiance(light: LightInstance, P: np.ndarray,
                     N: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """A light's unshadowed irradiance ``(n, 3)`` at ``P`` on Lambertian receivers of
    unit normals ``N`` (times its diffuse factor) and where it is exact ``(n,)`` bool;
    None when the light has no closed form (the GLSL light module's
    ``irradiance_function``)."""
    if not has_irradiance(light.program):
        return None
    n = len(P)
    names = tuple(ir.IRRADIANCE_OUTPUTS)
    plan = plan_for(light.program, names)
    env = Env(n=n, geom={"P": P, "N": np.asarray(N, np.float32)}, params=light.params)
    values = run_plan(plan, plan.reached(list(plan.roots)), env, [_UNSET] * len(plan.nodes))
    E, exact = (full(values[r], n) for r in plan.roots)
    return E.astype(np.float32), exact > np.float32(0.5)


def mis_weight(pdf_light: np.ndarray, r: np.ndarray, pdf_lobe: np.ndarray) -> np.ndarray:
    """A light sample's balance-heuristic weight ``pl / (pl + r pb)`` against a glossy
    lobe sampling ``r`` times as many directions (1 where ``r`` is 0)."""
    with np.errstate(all="ignore"):
        m = pdf_light / (pdf_light + r * pdf_lobe)
    return np.where(r > 0.0, m, np.float32(1.0)).astype(np.float32)


@dataclass
class GlossyLobe:
    """The glossy lobe that samples directions itself, per shading sample (GGX alpha
    ``(n,)``, normal and view ``(n, 3)``; the lowered ``closures.GLOSSY_OUTPUTS``)."""

    alpha: np.ndarray
    N: np.ndarray
    V: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.alpha)
        self.alpha, self.N, self.V = (np.broadcast_to(a, s).astype(np.float32) for a, s in
                                      ((self.alpha, (n,)), (self.N, (n, 3)),
                                       (self.V, (n, 3))))
        self.active = self._run(glossy_sampler(), ("active",), None, None)[0] > 0.5

    def _run(self, program: Program, names: tuple[str, ...], u: np.ndarray | None,
             wi: np.ndarray | None) -> list[np.ndarray]:
        n = len(self.alpha)
        geom = {"N": self.N, "I": self.V}
        if wi is not None:
            geom["Wi"] = np.asarray(wi, np.float32)
        plan = plan_for(program, names)
        env = Env(n=n, geom=geom, params={"alpha": self.alpha}, light_sample=u)
        values = run_plan(plan, plan.reached(list(plan.roots)), env, [_UNSET] * len(plan.nodes))
        return [full(values[r], n) for r in plan.roots]

    def pdf(self, wi: np.ndarray) -> np.ndarray:
        """The lobe's sampling density ``(n,)`` at the unit directions ``wi``."""
        return self._run(glossy_pdf(), ("pdf",), None, wi)[0].astype(np.float32)

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Directions ``(n, 3)`` from the numbers ``u`` ``(n, 2)`` and their density."""
        wi, pdf = self._run(glossy_sampler(), ("Wi", "pdf"), u, None)
        return wi.astype(np.float32), pdf.astype(np.float32)


def _glossy_directions(plan: Plan, per_light: list[int], env: Env, values: list,
                       light: LightInstance, lobe: GlossyLobe, P: np.ndarray,
                       Ng: np.ndarray, index: np.ndarray, r: np.ndarray, v_sum: np.ndarray,
                       count: int, direct: int, lo: Mapping[str, np.ndarray]) -> np.ndarray:
    """The glossy lobe's own ``count`` directions toward one light, summed as the light's
    samples are (``direct`` at each, times ``light.samples`` over the balance
    heuristic's denominator): sample ``light.samples + b`` of the rotated pattern,
    the light's radiance and pdf that way (:class:`LightEval`), and for visibility the
    light samples' mean (also below the geometric surface, as the light's own samples
    there: a smooth normal's mirror direction may point below its facet, and leaving
    those out darkened the demo's highlights); the light's factors from its sample
    ``lo``.  The GLSL kernel's lines."""
    n = len(P)
    ev = LightEval(light, P, Ng)
    v_bar = (v_sum / np.float32(light.samples)).astype(np.float32)
    out = np.zeros((n, 3), np.float32)
    for b in range(count):
        wi, pdf_b = lobe.sample(light_sample_uv(light.samples + b, index))
        le, pdf_l = ev.at(wi)
        with np.errstate(all="ignore"):
            radiance = le / (pdf_l + r * pdf_b)[:, None]
        skip = ~((r > 0.0) & (pdf_b > 0.0) & (pdf_l > 0.0) & (v_bar > 0.0))
        lin = {"L": wi, "radiance": np.where(skip[:, None], np.float32(0.0), radiance),
               "visibility": v_bar, "diffuse_factor": lo["diffuse_factor"],
               "specular_factor": lo["specular_factor"]}
        local = run_plan(plan, per_light, Env(n, env.geom, env.params, env.channels, lin,
                                              images=env.images), values.copy())
        out = out + np.where(skip[:, None], np.float32(0.0), full(local[direct], n))
    return out


def _lambert_weight(N: np.ndarray, lo: Mapping[str, np.ndarray]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """One light sample's ``w = max(N.L, 0) * diffuse_factor * radiance`` ``(n, 3)`` and
    ``w.r + w.g + w.b`` (GLSL's order)."""
    L = lo["L"]
    with np.errstate(all="ignore"):
        c = np.maximum(N[:, 0] * L[:, 0] + N[:, 1] * L[:, 1] + N[:, 2] * L[:, 2],
                       np.float32(0.0)) * lo["diffuse_factor"]
        w = (c[:, None] * lo["radiance"]).astype(np.float32)
        return w, w[:, 0] + w[:, 1] + w[:, 2]


def evaluate_light(light: LightInstance, P: np.ndarray, j: int,
                   index: np.ndarray | None = None,
                   Ng: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Light program outputs for sample ``j`` at positions ``P`` ``(N, 3)`` (one sample:
    :class:`LightSamples` evaluates several at the same points); ``index`` and ``Ng``
    as there."""
    return LightSamples(light, P, index, Ng).at(j)


def shade(program: Program, env: Env, lights: Sequence[LightInstance],
          visibility: Sequence[np.ndarray | None] | None = None,
          include_emission: bool = True, normals: np.ndarray | None = None) -> np.ndarray:
    """RGB ``(N, 3)`` of a lowered surface program (full or dynamic) against ``lights``.

    ``emission + sum over lights of (sum over samples of direct) / samples``, where
    ``direct`` is evaluated with the light inputs of each sample (sample ``j`` of shading
    sample ``env.sample_index[k]`` at ``light_sample_uv(j, index)``); ``visibility[i]`` is the
    shadow term of light ``i`` per shading sample ``(N,)`` or per shading sample and light
    sample ``(N, samples)`` (1 when absent); ``normals`` ``(N, 3)``: the light normal
    of each shading sample (``geom('Ng')`` of the lights that read it).  This is
    exactly the order of operations of the GLSL kernel.
    """
    n = env.n
    total = np.zeros((n, 3), np.float32)
    lit = program.has_output("direct") and bool(lights)
    emits = include_emission and program.has_output("emission")
    lambert = lit and program.has_output(LAMBERT)
    bumped = lambert and program.has_output(LAMBERT_SHADOW)
    glossy = lit and all(program.has_output(k) for k in GLOSSY_OUTPUTS)
    names = ((("direct", "P") if lit else ()) + ((LAMBERT, LAMBERT_N) if lambert else ())
             + ((LAMBERT_SHADOW,) if bumped else ()) + (GLOSSY_OUTPUTS if glossy else ())
             + (("emission",) if emits else ()))
    if not names:
        return total
    plan = plan_for(program, names)
    values = [_UNSET] * len(plan.nodes)
    if lit:
        direct, p_root = plan.roots[0], plan.roots[1]
        shadow_root = plan.roots[4] if bumped else None
        order = plan.reached([direct] + ([shadow_root] if bumped else []))
        base = [i for i in order if not plan.light_dep[i]]
        per_light = [i for i in order if plan.light_dep[i]]
        run_plan(plan, base, env, values)
        P = full(run_plan(plan, plan.reached([p_root]), env, values)[p_root], n)
        if lambert:
            lam_roots = list(plan.roots[2:4])
            if any(plan.light_dep[r] for r in lam_roots):
                raise EvaluationError(f"'{program.name}': its Lambert weight reads the light")
            run_plan(plan, plan.reached(lam_roots), env, values)
            lam_w, lam_n = (full(values[r], n).astype(np.float32) for r in lam_roots)
        index = np.arange(n) if env.sample_index is None else np.asarray(env.sample_index)
        if index.shape != (n,):
            raise EvaluationError(f"sample_index has shape {index.shape}, expected ({n},)")
        lobe = None
        if glossy:
            at = len(names) - len(GLOSSY_OUTPUTS) - (1 if emits else 0)
            g_roots = list(plan.roots[at:at + len(GLOSSY_OUTPUTS)])
            if any(plan.light_dep[r] for r in g_roots):
                raise EvaluationError(f"'{program.name}': its glossy lobe reads the light")
            run_plan(plan, plan.reached(g_roots), env, values)
            lobe = GlossyLobe(*(full(values[r], n).astype(np.float32) for r in g_roots))
        for i, light in enumerate(lights):
            vis = None if visibility is None else visibility[i]
            # Visibility is per shading sample, or per shading and light sample.
            v = None if vis is None else np.asarray(vis, np.float32)
            acc = np.zeros((n, 3), np.float32)
            samples = LightSamples(light, P, index, normals)
            nb_mis = mis_samples(light.samples) if lobe is not None and has_mis(
                light.program) else 0
            if nb_mis:
                r_mis = np.where(light_mis(light, P, normals) & lobe.active,
                                 np.float32(nb_mis) / np.float32(light.samples),
                                 np.float32(0.0)).astype(np.float32)
                v_sum = np.zeros(n, np.float32)
            if lambert:
                irr = light_irradiance(light, P, lam_n)
                lam_sum = np.zeros((n, 3), np.float32)
                w_vis = np.zeros(n, np.float32)
                w_all = np.zeros(n, np.float32)
            for j in range(light.samples):
                lo = samples.at(j)
                lin = {k: lo[k] for k in ir.LIGHT_INPUTS if k in lo}
                lin["visibility"] = (np.ones(n, np.float32) if v is None
                                     else (v[:, j] if v.ndim == 2 else v))
                if nb_mis:
                    v_sum = v_sum + np.broadcast_to(np.float32(lin["visibility"]), (n,))
                    lin["radiance"] = lo["radiance"] * mis_weight(
                        lo["pdf"], r_mis, lobe.pdf(lo["L"]))[:, None]
                local = run_plan(plan, per_light, Env(n, env.geom, env.params, env.channels,
                                                      lin, images=env.images),
                                 values.copy())
                # A sample in full shadow adds exactly 0 (GLSL skips it), whatever its
                # lobes are worth (an infinite radiance at a degenerate point).
                shadowed = np.broadcast_to(lin["visibility"] == 0.0, (n,))
                acc = acc + np.where(shadowed[:, None], np.float32(0.0),
                                     full(local[direct], n))
                if lambert:
                    vis_j = np.broadcast_to(np.float32(lin["visibility"]), (n,))
                    if bumped:
                        vis_j = (vis_j * full(local[shadow_root], n)).astype(np.float32)
                    w, wsum = _lambert_weight(lam_n, lo)
                    w_all = w_all + wsum
                    with np.errstate(all="ignore"):
                        lam_sum = lam_sum + np.where(shadowed[:, None], np.float32(0.0),
                                                     vis_j[:, None] * w)
                        w_vis = w_vis + np.where(shadowed, np.float32(0.0), vis_j * wsum)
            if nb_mis:
                acc = acc + _glossy_directions(plan, per_light, env, values, light, lobe, P,
                                               normals, index, r_mis, v_sum, nb_mis, direct,
                                               lo)
            total = total + acc / np.float32(light.samples)
            if lambert:
                E, exact = irr if irr is not None else (None, None)
                total = total + lambert_estimate(lam_w, E, exact, lam_sum, w_vis, w_all,
                                                 light.samples)
    if emits:
        em = plan.roots[-1]
        run_plan(plan, plan.reached([em]), env, values)
        total = total + full(values[em], n)
    return total
