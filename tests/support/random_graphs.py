"""Random shader graphs for differential tests: a hypothesis-driven generator of
materials over the whole op table, its light, inputs and the full-shader reference
(shared by the split and the GLSL differential tests)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from hypothesis import strategies as st

from lightspeed.compiler import ir, lights, nodelib
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.ir import BOOL, COLOR, FLOAT, INT, VEC2, VEC3, VEC4, Node

nodelib.load_all()


class Chooser:
    """Random choices from hypothesis (shrinkable) or from a numpy generator."""

    def __init__(self, data: Any = None, rng: np.random.Generator | None = None):
        self.data, self.rng = data, rng

    def int(self, lo: int, hi: int) -> int:
        if self.data is not None:
            return self.data.draw(st.integers(lo, hi))
        return int(self.rng.integers(lo, hi + 1))  # type: ignore[union-attr]

    def float(self, lo: float, hi: float) -> float:
        if self.data is not None:
            return self.data.draw(st.floats(lo, hi))
        return float(self.rng.uniform(lo, hi))  # type: ignore[union-attr]

    def pick(self, seq: list) -> Any:
        return seq[self.int(0, len(seq) - 1)]


def bound(x: Node) -> Node:
    """Keep magnitudes bounded after ops that can grow exponentially."""
    return ir.clamp(x, -1e4, 1e4)


def small(x: Node) -> Node:
    return ir.clamp(x, -10.0, 10.0)


# Unary float ops with their domain guards (vectors too: they are elementwise).
UNARY: dict[str, Callable[[Node], Node]] = {
    "neg": ir.neg, "abs": ir.abs_, "floor": ir.floor, "ceil": ir.ceil, "fract": ir.fract,
    "trunc": ir.trunc, "round": ir.round_, "sign": ir.sign,
    "sqrt": lambda x: ir.sqrt(ir.abs_(x)),
    "inversesqrt": lambda x: ir.inversesqrt(ir.abs_(x) + 0.5),
    "exp": lambda x: ir.exp(ir.clamp(x, -4.0, 4.0)),
    "exp2": lambda x: ir.exp2(ir.clamp(x, -6.0, 6.0)),
    "log": lambda x: ir.log(ir.abs_(x) + 0.5),
    "log2": lambda x: ir.log2(ir.abs_(x) + 0.5),
    "sin": lambda x: ir.sin(small(x)), "cos": lambda x: ir.cos(small(x)),
    "tan": lambda x: ir.tan(ir.clamp(x, -1.2, 1.2)),
    "asin": lambda x: ir.asin(ir.clamp(x, -0.9, 0.9)),
    "acos": lambda x: ir.acos(ir.clamp(x, -0.9, 0.9)),
    "atan": ir.atan,
    "sinh": lambda x: ir.sinh(ir.clamp(x, -4.0, 4.0)),
    "cosh": lambda x: ir.cosh(ir.clamp(x, -4.0, 4.0)),
    "tanh": lambda x: ir.tanh(ir.clamp(x, -4.0, 4.0)),
}
BINARY: dict[str, Callable[[Node, Node], Node]] = {
    "add": ir.add, "sub": ir.sub,
    "mul": lambda a, b: bound(a * ir.clamp(b, -4.0, 4.0)),
    "div": lambda a, b: bound(a / (ir.abs_(b) + 0.5)),
    "mod": lambda a, b: ir.mod(a, ir.abs_(b) + 0.5),
    "fmod": lambda a, b: ir.fmod(a, ir.abs_(b) + 0.5),
    "pow": lambda a, b: bound(ir.pow_(ir.abs_(a) + 0.25, ir.clamp(b, -2.5, 2.5))),
    "min": ir.minimum, "max": ir.maximum,
    "atan2": ir.atan2, "step": ir.step,
}
TERNARY: dict[str, Callable[[Node, Node, Node], Node]] = {
    "clamp": ir.clamp, "mix": ir.mix,
    "smoothstep": lambda e0, e1, x: ir.smoothstep(e0, e0 + ir.abs_(e1) + 0.25, x),
}
#: Ops whose result jumps: exact in numpy, but a GPU rounding differently can land on the
#: other side of the jump, so the GL random test leaves them to its per-op tests.
DISCONTINUOUS = {"floor", "ceil", "fract", "trunc", "round", "sign", "mod", "fmod", "step",
                 "compare", "select", "int", "refract", "faceforward", "tex2d", "lib"}

MATERIAL = "Rnd"

_SETTINGS: dict[str, list[tuple[int, ...]]] = {}


def settings_for(func: nodelib.LibFunc) -> list[tuple[int, ...]]:
    """Values of a LibFunc's int settings that its numpy implementation accepts.

    Settings are enumerations whose ranges only the implementation knows, so they are
    probed: combinations of small values on one dummy sample, keeping those that run.
    """
    if func.name not in _SETTINGS:
        ints = [i for i, (_, t) in enumerate(func.params) if t == INT]
        dummy = {FLOAT: np.full(1, 0.5, np.float32), VEC3: np.full((1, 3), 0.5, np.float32),
                 COLOR: np.full((1, 3), 0.5, np.float32), VEC2: np.full((1, 2), 0.5, np.float32),
                 VEC4: np.full((1, 4), 0.5, np.float32), BOOL: np.ones(1, bool)}
        rng = np.random.default_rng(0)
        found: set[tuple[int, ...]] = set()
        for _ in range(64):
            combo = tuple(int(v) for v in rng.integers(0, 6, len(ints)))
            args = [np.full(1, combo[ints.index(i)], np.int32) if i in ints
                    else dummy.get(t) for i, (_, t) in enumerate(func.params)]
            if any(a is None for a in args):
                break
            try:
                with np.errstate(all="ignore"):
                    func.numpy(*args)
            except Exception:  # an invalid setting: not generated
                continue
            found.add(combo)
        _SETTINGS[func.name] = sorted(found)
    return _SETTINGS[func.name]


@dataclass
class Case:
    """A random material with its editable inputs, their values and the lights."""

    program: ir.Program
    dynamic: list[str]
    values: dict[str, Any]
    lights: list[nb.LightInstance]
    ops: set[str] = field(default_factory=set)


def _param_value(ch: Chooser, t: str) -> Any:
    if t == FLOAT:
        return ch.float(-2.0, 2.0)
    if t in (VEC3, COLOR):
        return (ch.float(0.0, 1.0), ch.float(0.0, 1.0), ch.float(0.0, 1.0))
    if t == INT:
        return ch.int(-3, 3)
    return bool(ch.int(0, 1))


class _Builder:
    def __init__(self, ch: Chooser, gl_safe: bool):
        self.ch, self.gl_safe = ch, gl_safe
        self.params: dict[str, Node] = {}
        self.pools: dict[str, list[Node]] = {t: [] for t in (FLOAT, VEC3, COLOR, INT, BOOL,
                                                              VEC2, VEC4)}

    def add(self, node: Node) -> Node:
        self.pools[node.type].append(node)
        return node

    def pick(self, t: str) -> Node:
        pool = self.pools[t]
        if self.ch.int(0, 1):  # favour recent values: deeper graphs
            return pool[-1 - self.ch.int(0, min(2, len(pool) - 1))]
        return self.ch.pick(pool)

    def param(self, t: str) -> Node:
        name = f"{MATERIAL}.Node{len(self.params)}.In"
        p = ir.param(name, t, _param_value(self.ch, t))
        self.params[name] = p
        return self.add(p)

    def seed(self) -> None:
        for t in (FLOAT, FLOAT, FLOAT, COLOR, VEC3, INT, BOOL):
            self.param(t)
        self.add(ir.geom("object_info:random"))
        self.add(ir.component(ir.geom("uv:"), 0))
        self.add(ir.const(self.ch.float(-3.0, 3.0)))
        for g in ("P", "N", "uv:"):
            self.add(ir.geom(g))
        self.add(ir.cast(ir.swizzle(ir.geom("color_attr:Col"), "xyz"), COLOR))
        self.add(ir.const(self.ch.int(-5, 5)))
        self.add(ir.lt(self.pick(FLOAT), self.pick(FLOAT)))
        self.add(ir.swizzle(ir.geom("uv:"), "xy"))
        self.add(ir.geom("color_attr:Col"))

    # ----- one random op

    def numeric(self) -> str | None:
        ch = self.ch
        t = ch.pick([FLOAT, FLOAT, VEC3, COLOR])
        kind = ch.int(0, 2)
        table: dict = (UNARY, BINARY, TERNARY)[kind]
        names = [n for n in table if not (self.gl_safe and n in DISCONTINUOUS)]
        name = ch.pick(names)
        args = [self.pick(t)]
        for _ in range(kind):
            # A float operand broadcasts over a vector one.
            args.append(self.pick(t if t == FLOAT or ch.int(0, 2) else FLOAT))
        if t != FLOAT and name in ("atan2",):  # keep the vector operand first
            args = [self.pick(t), self.pick(t)]
        self.add(table[name](*args))
        return name

    def vector(self) -> str:
        ch = self.ch
        ops = ["construct", "component", "swizzle", "dot", "cross", "length", "normalize",
               "distance", "reflect", "cast"]
        if not self.gl_safe:
            ops += ["refract", "faceforward"]
        name = ch.pick(ops)
        v = self.pick(VEC3)
        if name == "construct":
            self.add(ch.pick([ir.vec3, ir.color])(self.pick(FLOAT), self.pick(FLOAT),
                                                    self.pick(FLOAT)))
        elif name == "component":
            self.add(ir.component(self.pick(ch.pick([VEC3, COLOR, VEC4, VEC2])), ch.int(0, 1)))
        elif name == "swizzle":
            self.add(ir.swizzle(self.pick(ch.pick([VEC3, COLOR, VEC4])),
                                ch.pick(["zyx", "xy", "yzx", "zz"])))
        elif name == "dot":
            self.add(ir.dot(v, self.pick(VEC3)))
        elif name == "cross":
            self.add(bound(ir.cross(v, self.pick(VEC3))))
        elif name == "length":
            self.add(ir.length(self.pick(ch.pick([VEC3, VEC2, COLOR]))))
        elif name == "normalize":
            self.add(self.unit())
        elif name == "distance":
            self.add(ir.distance(v, self.pick(VEC3)))
        elif name == "reflect":
            self.add(ir.reflect(v, self.unit()))
        elif name == "refract":
            self.add(ir.refract(self.unit(), self.unit(), ir.clamp(self.pick(FLOAT), 0.5, 1.5)))
        elif name == "faceforward":
            self.add(ir.faceforward(v, self.pick(VEC3), self.unit()))
        else:
            self.add(ch.pick([lambda: ir.cast(self.pick(VEC3), COLOR),
                              lambda: ir.cast(self.pick(COLOR), VEC3),
                              lambda: ir.cast(self.pick(FLOAT), ch.pick([VEC3, COLOR]))])())
        return name

    def unit(self) -> Node:
        """A unit vector that is never near zero length before normalizing."""
        v = self.pick(VEC3)
        lifted = ir.vec3(small(ir.component(v, 0)), small(ir.component(v, 1)),
                         ir.abs_(small(ir.component(v, 2))) + 1.0)
        return self.add(ir.normalize(lifted))

    def discrete(self) -> str:
        ch = self.ch
        name = ch.pick(["compare", "logic", "select", "int", "bool_to_float"])
        if name == "compare":
            t = ch.pick([FLOAT, INT])
            r = ir.op(ch.pick(["lt", "le", "gt", "ge", "eq", "ne"]), self.pick(t), self.pick(t))
            self.add(ir.cast(self.add(r), FLOAT))
        elif name == "logic":
            op = ch.pick(["and", "or", "xor", "not"])
            args = [self.pick(BOOL)] + ([] if op == "not" else [self.pick(BOOL)])
            self.add(ir.cast(self.add(ir.op(op, *args)), FLOAT))
        elif name == "select":
            t = ch.pick([FLOAT, VEC3, COLOR])
            self.add(ir.select(self.pick(BOOL), self.pick(t), self.pick(t)))
        elif name == "int":
            i = ir.cast(ir.clamp(self.pick(FLOAT), -50.0, 50.0), INT)
            j = self.pick(INT)
            op = ch.pick(["add", "sub", "mul", "min", "max", "abs", "neg", "clamp", "sign"])
            if op in ("abs", "neg", "sign"):
                r = ir.op(op, i)
            elif op == "clamp":
                r = ir.clamp(i, j, i + 3)
            else:
                r = ir.op(op, i, ir.clamp(j, -20, 20))
            self.add(self.add(r) * 1)  # int constant next to an int node
            self.add(ir.cast(r, FLOAT))
        else:
            self.add(ir.cast(self.pick(BOOL), ch.pick([FLOAT, INT])))
        return name

    def texture(self) -> str:
        uv = self.pick(ch_t := self.ch.pick([VEC2, VEC3]))
        del ch_t
        rgba = ir.tex2d(uv, "rnd.png", self.ch.pick(list(ir.TEX_INTERPOLATION)),
                        self.ch.pick(list(ir.TEX_EXTENSION)))
        self.add(rgba)
        self.add(ir.component(rgba, 3))
        return "tex2d"

    def library(self) -> str | None:
        funcs = [f for f in sorted(nodelib.LIBRARY) if settings_for(nodelib.LIBRARY[f])]
        if not funcs:
            return None
        func = nodelib.LIBRARY[self.ch.pick(funcs)]
        setting = iter(self.ch.pick(settings_for(func)))
        args = []
        for _, t in func.params:
            if t == INT:  # settings that select code paths are constants
                args.append(ir.const(next(setting)))
            elif t in self.pools and self.pools[t]:
                v = self.pick(t)
                args.append(ir.clamp(v, 0.0, 1.0) if t == FLOAT else v)
            else:
                return None
        for out in ir.lib_call(func.name, *args):
            if out.type in self.pools:
                self.add(out)
        return "lib"

    def step(self) -> str | None:
        kinds = [self.numeric] * 4 + [self.vector] * 2
        if not self.gl_safe:
            kinds += [self.discrete] * 2 + [self.texture, self.library]
        return self.ch.pick(kinds)()

    # ----- closures

    def color01(self) -> Node:
        return ir.saturate(ir.abs_(self.pick(COLOR)))

    def lobe(self) -> Node:
        ch = self.ch
        n = ir.geom("N") if ch.int(0, 2) else self.unit()
        col = self.color01()
        kind = ch.pick(["diffuse", "oren_nayar", "translucent", "ggx", "ggx", "sheen",
                        "transparent", "emission", "holdout", "subsurface"])
        rough = ir.saturate(ir.abs_(self.pick(FLOAT)))
        alpha = ir.clamp(ir.abs_(self.pick(FLOAT)), 0.03, 1.0)
        if kind == "diffuse":
            return ir.bsdf_diffuse(col, n)
        if kind == "oren_nayar":
            return ir.bsdf_oren_nayar(col, n, rough)
        if kind == "translucent":
            return ir.bsdf_translucent(col, n)
        if kind == "sheen":
            return ir.bsdf_sheen(col, n, rough)
        if kind == "transparent":
            return ir.bsdf_transparent(col)
        if kind == "emission":
            return ir.emission(col * 2.0)
        if kind == "holdout":
            return ir.holdout()
        if kind == "subsurface":  # reflects nothing directly: the translucency pass's
            return ir.bssrdf_burley(col, self.color01() * 0.2 + 0.001, self.color01(), n)
        fresnel = ch.pick(list(ir.FRESNEL_PARAMS))
        kw: dict[str, Any] = {}
        ior = 1.05 + ir.clamp(ir.abs_(self.pick(FLOAT)), 0.0, 2.0)
        if fresnel == "dielectric":
            kw = {"ior": ior}
        elif fresnel == "conductor":
            kw = {"n": self.color01() * 2.0 + 0.1, "k": self.color01() * 4.0}
        elif fresnel == "f82_tint":
            kw = {"f0": self.color01(), "f82_tint": self.color01()}
        elif fresnel == "schlick":
            kw = {"f0": self.color01(), "f90": self.color01()}
        elif fresnel == "generalized_schlick":
            exponent = ir.const(-1.0) if ch.int(0, 1) else ir.clamp(self.pick(FLOAT), 0.5, 6.0)
            kw = {"f0": self.color01(), "f90": self.color01(), "exponent": exponent, "ior": ior}
        if ch.int(0, 1):
            t = self.unit()
            ay = ir.clamp(ir.abs_(self.pick(FLOAT)), 0.03, 1.0)
            return ir.bsdf_ggx(col, n, alpha, t, ay, aniso=True, fresnel=fresnel, **kw)
        return ir.bsdf_ggx(col, n, alpha, fresnel=fresnel, **kw)

    def closure(self, depth: int = 0) -> Node:
        ch = self.ch
        k = ch.int(0, 5) if depth < 2 else 0
        if k <= 2:
            return self.lobe()
        a, b = self.closure(depth + 1), self.closure(depth + 1)
        if k == 3:
            return ir.closure_add(a, b)
        if k == 4:
            return ir.closure_mix(a, b, ir.saturate(self.pick(FLOAT)))
        w = self.pick(FLOAT) if ch.int(0, 1) else self.color01()
        return ir.closure_scale(a, ir.abs_(w))


def random_light(ch: Chooser) -> nb.LightInstance:
    kind = ch.pick(["POINT", "POINT", "SPOT", "SUN", "AREA"])
    loc = (ch.float(-2.0, 2.0), ch.float(-2.0, 2.0), ch.float(3.0, 5.0))
    down = np.array([ch.float(-0.3, 0.3), ch.float(-0.3, 0.3), -1.0])
    down = tuple(float(v) for v in down / np.linalg.norm(down))
    params: dict[str, Any] = {"energy": ch.float(10.0, 200.0),
                              "color": (ch.float(0.2, 1.0), ch.float(0.2, 1.0), 1.0),
                              "diffuse_factor": ch.float(0.5, 1.0),
                              "specular_factor": ch.float(0.5, 1.0)}
    samples = 1
    if kind in ("POINT", "SPOT"):
        params.update(location=loc, radius=ch.pick([0.0, 0.25]))
        samples = 2 if params["radius"] else 1
    if kind == "SPOT":
        params.update(direction=down, spot_size=ch.float(0.8, 2.5), spot_blend=ch.float(0, 1))
    if kind == "SUN":
        params.update(direction=down, angle=ch.float(0.0, 0.3), energy=ch.float(1.0, 5.0))
    if kind == "AREA":
        params.update(location=loc, direction=down, size=ch.float(0.2, 2.0),
                      size_y=ch.float(0.2, 2.0), ellipse=float(ch.int(0, 1)))
        samples = 3
    return nb.LightInstance(lights.light_program_for(kind), params, samples, kind)


def build_case(ch: Chooser, *, gl_safe: bool = False, steps: tuple[int, int] = (4, 24),
               dynamic_fraction: float | None = None) -> Case:
    """A random material, editable inputs and lights (``gl_safe``: continuous ops only)."""
    b = _Builder(ch, gl_safe)
    b.seed()
    ops: set[str] = set()
    for _ in range(ch.int(*steps)):
        name = b.step()
        if name:
            ops.add(name)
    surface = b.closure()
    # Route random values straight to the image through an emission lobe.
    values = [b.pick(FLOAT), b.pick(FLOAT), b.pick(FLOAT)]
    emit = ir.color(*[ir.clamp(v, -50.0, 50.0) for v in values])
    emit = emit + ir.cast(ir.clamp(b.pick(VEC3), -50.0, 50.0), COLOR)
    surface = ir.closure_add(surface, ir.emission(emit))
    alpha = ir.saturate(b.pick(FLOAT)) if ch.int(0, 1) else None
    program = ir.surface_program(MATERIAL, surface, alpha=alpha)
    names = sorted(b.params)
    if dynamic_fraction is None:
        dynamic = [n for n in names if ch.int(0, 1)]
    else:
        dynamic = [n for n in names if ch.float(0.0, 1.0) < dynamic_fraction]
    vals = {n: _param_value(ch, b.params[n].type) for n in dynamic}
    lights_ = [random_light(ch) for _ in range(ch.int(1, 2))]
    return Case(program, dynamic, vals, lights_, ops)


def inputs(n: int, seed: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Random geometry inputs for ``n`` shading samples, and the test image."""
    rng = np.random.default_rng(seed)

    def unit(v: np.ndarray) -> np.ndarray:
        return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)

    geom = {
        "P": rng.uniform(-1, 1, (n, 3)).astype(np.float32),
        "N": unit(rng.normal(size=(n, 3)) + [0, 0, 2.0]),
        "I": unit(rng.normal(size=(n, 3)) + [0, 0, 2.0]),
        "uv:": rng.uniform(-0.5, 1.5, (n, 3)).astype(np.float32),
        "object_info:random": rng.random(n).astype(np.float32),
        "color_attr:Col": rng.random((n, 4)).astype(np.float32),
    }
    images = {"rnd.png": rng.random((5, 7, 4)).astype(np.float32)}
    return geom, images


def reference(case: Case, geom: dict, images: dict, values: dict) -> np.ndarray:
    """The unspecialized shader (lowered, no passes) shaded with numpy."""
    from lightspeed.compiler.closures import lower_surface

    full = lower_surface(case.program)
    env = nb.Env(n=len(geom["P"]), geom=geom, params=values, images=images)
    # The light normal (area lights warp toward the receiver): the geometry's N, as
    # the GLSL twin is given.
    return nb.shade(full, env, case.lights, normals=np.asarray(geom["N"], np.float32))
