"""Closure lowering: closures become plain IR arithmetic against one light.

A surface closure (a tree of ``closure_add`` / ``closure_mix`` / ``closure_scale`` over
BSDF, emission, transparent and holdout closures) is flattened into weighted *lobes*;
each lobe's model is a small function that builds IR for ``BSDF * cos`` given the lobe's
parameters, the shading normal ``N``, the view direction ``V = geom("I")`` and the light
direction ``L = light_input("L")``.  Both backends then evaluate the models with no extra
code.  :func:`lower_surface` turns a material program into a *lowered* program with the
outputs

* ``direct``: RGB reflected from one light sample, ``sum_lobes weight * f * cos`` times
  the light's ``radiance``, ``visibility`` and its diffuse or specular factor,
* ``emission``: emitted RGB, independent of lights (static unless its inputs are dynamic),
* ``transparency``: summed weight of transparent closures (opacity is 1 - transparency),
* ``holdout``: summed weight of holdout closures,
* ``P``: the shading position, which the light programs read,
* ``lambert`` and ``lambert_N`` (only where there are such lobes): the summed colour
  weight of the Lambertian lobes that share the first one's normal, and that normal
  (``lambert_shadow``, per light sample, when it is bumped); these lobes are left out
  of ``direct`` and the backends integrate them against each light with
  :func:`lambert_estimate` (closed form where the light has one),
* and the material's other outputs (``alpha``, ``displacement``) unchanged.

The models follow Cycles (Blender 4.x/5.x): Lambert ``albedo/pi * cos``; Oren-Nayar as
Fujii's improved model with the OpenPBR energy-compensation term (``bsdf_oren_nayar.h``);
GGX with the height-correlated Smith term and Cycles' validity tests, isotropic or
anisotropic around a tangent; Fresnel: exact dielectric (unpolarised), conductor from a
complex IOR, F82-tint, Schlick and generalized Schlick (negative exponent: the real
dielectric curve remapped between F0 and F90).  Not modelled (documented fallbacks):
the multiscatter-GGX energy compensation (its lookup tables), thin-film iridescence,
refraction lobes, and Cycles' LTC sheen table: ``bsdf_sheen`` uses the analytic
"Charlie" sheen (Estevez and Kulla 2017) with Neubelt's visibility instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np

from . import ir
from .ir import COLOR, FLOAT, VEC3, Node, Program

PI = math.pi
INV_PI = 1.0 / math.pi
FLT_MIN = 1.17549435e-38
#: Cycles: below this alpha_x * alpha_y a microfacet lobe is a mirror and cannot be evaluated.
ROUGHNESS_SQ_THRESH = 2e-10

#: Lobe classes: which light factor applies, or where the weight goes instead.
DIFFUSE, GLOSSY, EMISSIVE, TRANSPARENT, HOLDOUT = (
    "diffuse", "glossy", "emission", "transparent", "holdout")
#: Subsurface lobes reflect nothing at the entry point (in Cycles a BSSRDF is no BSDF):
#: the translucency pass (``compiler/bake/translucency.py``) gives their light.
SUBSURFACE = "subsurface"


@dataclass(frozen=True)
class Shading:
    """The directions a lobe is evaluated with (all unit vec3 IR nodes)."""

    V: Node
    L: Node


def _zero_color() -> Node:
    return ir.const((0.0, 0.0, 0.0), COLOR)


def _color(x: Node) -> Node:
    """A float weight or factor as a color."""
    return ir.cast(x, COLOR)


def _arg(lobe: Node, name: str) -> Node:
    names = [n for n, _ in ir.closure_params(lobe.op, dict(lobe.attrs))]
    return lobe.args[names.index(name)]


# --------------------------------------------------------------------------- fresnel


def fresnel_dielectric(cos_i: Node, eta: Node) -> Node:
    """Unpolarised dielectric Fresnel reflectance (Cycles' ``fresnel_dielectric``)."""
    eta_cos_t_sq = eta * eta - (1.0 - cos_i * cos_i)
    c = ir.abs_(cos_i)
    cos_t = -ir.sqrt(ir.maximum(eta_cos_t_sq, 0.0)) / eta
    r_s = (c + eta * cos_t) / (c - eta * cos_t)
    r_p = (cos_t + eta * c) / (eta * c - cos_t)
    f = 0.5 * (r_s * r_s + r_p * r_p)
    return ir.select(ir.le(eta_cos_t_sq, 0.0), ir.const(1.0), f)  # total internal reflection


def f0_from_ior(ior: Node) -> Node:
    """Normal-incidence reflectance ((ior - 1) / (ior + 1))^2."""
    r = (ior - 1.0) / (ior + 1.0)
    return r * r


def fresnel_f82_tint(cos_i: Node, f0: Node, tint: Node) -> Node:
    """F82-tint metallic Fresnel (Blender 4.x Principled metallic), per RGB channel."""
    f = 6.0 / 7.0
    f5 = f ** 5
    b = ir.mix(f0, ir.const((1.0, 1.0, 1.0), COLOR), f5) * (7.0 / (f5 * f)) \
        * (ir.const((1.0, 1.0, 1.0), COLOR) - tint)
    s = ir.saturate(1.0 - cos_i)
    s5 = s * s * s * s * s
    schlick = ir.mix(f0, ir.const((1.0, 1.0, 1.0), COLOR), s5)
    return ir.saturate(schlick - b * (cos_i * s5 * s))


def fresnel_conductor(cos_i: Node, n: Node, k: Node) -> Node:
    """Conductor Fresnel for complex IOR ``n + ik`` per channel, unpolarised."""
    c2 = cos_i * cos_i
    t1 = n * n - k * k - _color(1.0 - c2)
    two_nk = 2.0 * n * k
    t2 = ir.sqrt(t1 * t1 + two_nk * two_nk)
    u_sq = ir.maximum(0.5 * (t2 + t1), 0.0)
    v_sq = ir.maximum(0.5 * (t2 - t1), 0.0)
    u = ir.sqrt(u_sq)
    v = ir.sqrt(v_sq)
    cc = _color(cos_i)
    r_s = ((cc - u) * (cc - u) + v_sq) / ((cc + u) * (cc + u) + v_sq)
    t3 = (n * n - k * k) * cos_i
    t4 = two_nk * cos_i
    r_p = ((t3 - u) * (t3 - u) + (t4 - v) * (t4 - v)) / ((t3 + u) * (t3 + u) + (t4 + v) * (t4 + v))
    return 0.5 * (r_s + r_p)


def fresnel_schlick(cos_i: Node, f0: Node, f90: Node, exponent: float | Node = 5.0) -> Node:
    """Schlick: mix(F0, F90, (1 - cos)^exponent)."""
    s = ir.pow_(ir.saturate(1.0 - cos_i), exponent)
    return ir.mix(f0, f90, s)


def fresnel_generalized_schlick(cos_i: Node, f0: Node, f90: Node, exponent: Node,
                                ior: Node) -> Node:
    """Cycles' generalized Schlick (Principled dielectric specular).

    A negative exponent remaps the real dielectric Fresnel of ``ior`` between F0 and F90;
    otherwise ``mix(F0, F90, (1 - cos)^exponent)`` with total internal reflection and the
    transmitted angle for ``ior < 1``.
    """
    f0 = ir.saturate(f0)
    f_real = fresnel_dielectric(cos_i, ior)
    f0_real = f0_from_ior(ior)
    s_real = ir.saturate((f_real - f0_real) / (1.0 - f0_real))
    cos_t_sq = 1.0 - (1.0 - cos_i * cos_i) / (ior * ior)
    angle = ir.select(ir.lt(ior, 1.0), ir.sqrt(ir.maximum(cos_t_sq, 0.0)), cos_i)
    s_pow = ir.pow_(ir.maximum(1.0 - angle, 0.0), exponent)
    tir = ir.le(cos_t_sq, 0.0)
    s = ir.select(ir.lt(exponent, 0.0), s_real, s_pow)
    return ir.select(ir.and_(ir.ge(exponent, 0.0), tir), ir.const((1.0, 1.0, 1.0), COLOR),
                     ir.mix(f0, f90, s))


def _fresnel(lobe: Node, cos_hi: Node) -> Node:
    kind = lobe.attr("fresnel", "none")
    table: dict[str, Callable[[], Node]] = {
        "none": lambda: ir.const((1.0, 1.0, 1.0), COLOR),
        "dielectric": lambda: _color(fresnel_dielectric(cos_hi, _arg(lobe, "ior"))),
        "conductor": lambda: fresnel_conductor(cos_hi, _arg(lobe, "n"), _arg(lobe, "k")),
        "f82_tint": lambda: fresnel_f82_tint(cos_hi, ir.saturate(_arg(lobe, "f0")),
                                             _arg(lobe, "f82_tint")),
        "schlick": lambda: fresnel_schlick(cos_hi, _arg(lobe, "f0"), _arg(lobe, "f90")),
        "generalized_schlick": lambda: fresnel_generalized_schlick(
            cos_hi, _arg(lobe, "f0"), _arg(lobe, "f90"), _arg(lobe, "exponent"),
            _arg(lobe, "ior")),
    }
    return table[kind]()


# --------------------------------------------------------------------------- GGX


def safe_normalize(v: Node) -> Node:
    """``normalize(v)``, or the zero vector for a zero-length ``v`` (Cycles'
    safe_normalize: a tangent parallel to the normal degrades to isotropic, not NaN)."""
    l2 = ir.dot(v, v)
    return ir.select(ir.gt(l2, 0.0), v / ir.sqrt(l2), ir.const((0.0,) * 3, v.type))


def sin2_between(a: Node, b: Node) -> Node:
    """sin^2 of the angle between unit vectors, as |a x b|^2.

    Mathematically ``1 - dot(a, b)^2``, but without its float32 cancellation near
    ``dot = 1``, which otherwise dominates sharp highlights (and makes two correctly
    rounded implementations disagree by 1e-3).
    """
    c = ir.cross(a, b)
    return ir.dot(c, c)


def ggx_D(alpha2: Node, cos_nh: Node, sin2_nh: Node) -> Node:
    """Isotropic GGX normal distribution ``alpha2 / (pi (sin2 + alpha2 cos2)^2)``."""
    c2 = ir.minimum(cos_nh * cos_nh, 1.0)
    t = sin2_nh + alpha2 * c2
    return alpha2 / (PI * t * t)


def ggx_lambda(alpha2: Node, cos_n: Node, sin2_n: Node) -> Node:
    """Smith Lambda for GGX (isotropic), ``tan^2 = sin^2 / cos^2``."""
    tan2 = ir.maximum(sin2_n / (cos_n * cos_n), 0.0)
    return 0.5 * (ir.sqrt(1.0 + alpha2 * tan2) - 1.0)


def ggx_aniso_D(ax: Node, ay: Node, hx: Node, hy: Node, hz: Node) -> Node:
    """Anisotropic GGX distribution for a half vector in the tangent frame."""
    x = hx / ax
    y = hy / ay
    len2 = x * x + y * y + hz * hz
    return INV_PI / (ax * ay * len2 * len2)


def ggx_aniso_lambda(ax: Node, ay: Node, vx: Node, vy: Node, vz: Node) -> Node:
    """Smith Lambda for anisotropic GGX, direction in the tangent frame."""
    a = ax * vx
    b = ay * vy
    return 0.5 * (ir.sqrt(1.0 + (a * a + b * b) / (vz * vz)) - 1.0)


def eval_ggx(lobe: Node, sh: Shading) -> Node:
    """GGX microfacet reflection ``F * D * G / (4 cosNV)`` (includes cosNL), Cycles' tests."""
    n = _arg(lobe, "N")
    ax = _arg(lobe, "alpha_x")
    cos_ni = ir.dot(n, sh.V)
    cos_no = ir.dot(n, sh.L)
    h = ir.normalize(sh.V + sh.L)
    cos_nh = ir.dot(n, h)
    if lobe.attr("aniso", False):
        ay = _arg(lobe, "alpha_y")
        y_axis = safe_normalize(ir.cross(n, _arg(lobe, "T")))
        x_axis = ir.cross(y_axis, n)
        d = ggx_aniso_D(ax, ay, ir.dot(x_axis, h), ir.dot(y_axis, h), cos_nh)
        lam_i = ggx_aniso_lambda(ax, ay, ir.dot(x_axis, sh.V), ir.dot(y_axis, sh.V), cos_ni)
        lam_o = ggx_aniso_lambda(ax, ay, ir.dot(x_axis, sh.L), ir.dot(y_axis, sh.L), cos_no)
        alpha_sq = ax * ay
    else:
        alpha_sq = ax * ax
        d = ggx_D(alpha_sq, cos_nh, sin2_between(n, h))
        lam_i = ggx_lambda(alpha_sq, cos_ni, sin2_between(n, sh.V))
        lam_o = ggx_lambda(alpha_sq, cos_no, sin2_between(n, sh.L))
    value = _fresnel(lobe, ir.dot(h, sh.V)) * (d * 0.25 / cos_ni / (1.0 + lam_o + lam_i))
    valid = ir.and_(ir.and_(ir.gt(cos_ni, 0.0), ir.gt(cos_no, 0.0)),
                    ir.gt(alpha_sq, ROUGHNESS_SQ_THRESH))
    return ir.select(valid, _arg(lobe, "color") * value, _zero_color())


# --------------------------------------------------------------------------- diffuse


def eval_diffuse(lobe: Node, sh: Shading) -> Node:
    """Lambert: ``color / pi * max(dot(N, L), 0)``."""
    cos = ir.maximum(ir.dot(_arg(lobe, "N"), sh.L), 0.0)
    return _arg(lobe, "color") * (cos * INV_PI)


def eval_translucent(lobe: Node, sh: Shading) -> Node:
    """Translucent: Lambert on the back side, ``color / pi * max(-dot(N, L), 0)``."""
    cos = ir.maximum(-ir.dot(_arg(lobe, "N"), sh.L), 0.0)
    return _arg(lobe, "color") * (cos * INV_PI)


def oren_nayar_G(cos_theta: Node) -> Node:
    """Fujii's G(theta) term (Taylor expansion near grazing, as Cycles)."""
    s = ir.sqrt(ir.maximum(1.0 - cos_theta * cos_theta, 0.0))
    theta = ir.acos(ir.clamp(cos_theta, -1.0, 1.0))
    g = s * (theta - 2.0 / 3.0 - s * cos_theta) \
        + (2.0 / 3.0) * (s / cos_theta) * (1.0 - s * s * s)
    return ir.select(ir.lt(cos_theta, 1e-6), (PI / 2 - 2.0 / 3.0) - cos_theta, g)


def eval_oren_nayar(lobe: Node, sh: Shading) -> Node:
    """Cycles' improved Oren-Nayar (Fujii) with the OpenPBR multiscatter term."""
    n = _arg(lobe, "N")
    col = _arg(lobe, "color")
    sigma = ir.saturate(_arg(lobe, "roughness"))
    a = 1.0 / (PI + sigma * (PI / 2 - 2.0 / 3.0))
    b = sigma * a
    nl = ir.maximum(ir.dot(n, sh.L), 0.0)
    nv = ir.maximum(ir.dot(n, sh.V), 0.0)
    t = ir.dot(sh.L, sh.V) - nl * nv
    t = ir.select(ir.gt(t, 0.0), t / (ir.maximum(nl, nv) + FLT_MIN), t)
    single = a + b * t
    albedo = ir.saturate(col)
    e_avg = a * PI + ((2 * PI - 5.6) / 3.0) * b
    # 1 - e_avg is b (pi/2 - 2/3 - (2 pi - 5.6) / 3) exactly (a pi = 1 - b (pi/2 - 2/3)):
    # written so, a tiny roughness whose e_avg rounds to 1 gives no 1 / 0.
    one_minus_avg = b * (PI / 2 - 2.0 / 3.0 - (2 * PI - 5.6) / 3.0)
    e_ms = (INV_PI * (e_avg / one_minus_avg)) * (albedo * albedo) \
        / (ir.const((1.0, 1.0, 1.0), COLOR) - albedo * one_minus_avg)
    e_v = a * PI + b * oren_nayar_G(nv)
    e_l = a * PI + b * oren_nayar_G(nl)
    multi = e_ms * ((1.0 - e_v) * (1.0 - e_l))
    rough = col * (nl * (_color(single) + multi))
    return ir.select(ir.le(b, 0.0), col * (nl * INV_PI), rough)


def eval_sheen(lobe: Node, sh: Shading) -> Node:
    """Sheen (approximation): Charlie distribution with Neubelt's visibility, times cosNL.

    Cycles uses an LTC fit from a lookup table that is not bundled; this analytic model
    has the same qualitative retro-reflective rim and is documented as a fallback.
    """
    n = _arg(lobe, "N")
    r = ir.clamp(_arg(lobe, "roughness"), 1e-3, 1.0)
    nl = ir.dot(n, sh.L)
    nv = ir.dot(n, sh.V)
    h = ir.normalize(sh.V + sh.L)
    nh = ir.dot(n, h)
    sin_h = ir.sqrt(sin2_between(n, h))
    inv_r = 1.0 / r
    d = (2.0 + inv_r) * ir.pow_(sin_h, inv_r) * (0.5 * INV_PI)
    cl = ir.maximum(nl, 0.0)
    cv = ir.maximum(nv, 1e-4)
    vis = 1.0 / (4.0 * (cl + cv - cl * cv))
    value = _arg(lobe, "color") * (d * vis * cl)
    return ir.select(ir.and_(ir.gt(nl, 0.0), ir.gt(nv, 0.0)), value, _zero_color())


# --------------------------------------------------------------------------- bump shadowing


#: Lobes Cycles counts as diffuse (``CLOSURE_IS_BSDF_DIFFUSE``: diffuse, Oren-Nayar,
#: sheen, translucent): the bump shadowing term also softens their terminator.
BUMP_SOFTENED = ("bsdf_diffuse", "bsdf_oren_nayar", "bsdf_sheen", "bsdf_translucent")
#: Cycles' GGX roughness of the softening per ``tan^2`` of the normal's deviation.
BUMP_ALPHA2_PER_TAN2 = 0.125


#: Geometry a lobe's normal may be made of and still be the smooth shading normal
#: (Cycles' ``maybe_ensure_valid_specular_reflection`` tilts N toward Ng only at
#: grazing views, where the bump term's tests then hold anyway).
_SMOOTH_NORMAL_INPUTS = frozenset({"N", "Ng", "I"})


def is_bumped(n: Node, ns: Node) -> bool:
    """Whether a lobe's normal ``n`` leaves the shading normal ``ns`` by surface detail:
    it is not ``ns`` and reads something besides constants and the geometry's N, Ng
    and I (a texture, a UV map, an editable input: a bump or normal map).  Only such
    lobes get :func:`bump_shadowing`; a Principled lobe's reflection-corrected normal
    does not, and a scene without bump pays nothing."""
    if n == ns:
        return False
    for m in ir.topo_order([n]):
        if not m.args and not (m.op == "const" or (
                m.op == "geom" and m.attr("name") in _SMOOTH_NORMAL_INPUTS)):
            return True
    return False


def bump_shadowing(n: Node, ns: Node, L: Node, softened: bool) -> Node:
    """Cycles' ``bump_shadowing_term`` for a lobe whose normal ``n`` is not the smooth
    shading normal ``ns`` (a bump or normal map), toward the light ``L``; Blender's
    default, bump map correction on (after Conty Estevez et al., "A Microfacet-Based
    Shadowing Function to Solve the Bump Terminator Problem").

    A light on the other side of the smooth surface than the bumped normal sees
    (``dot(ns, L) dot(ns, n) dot(n, L) < 0``) is cut: otherwise a bumped lobe lights
    the back of opaque geometry.  For :data:`BUMP_SOFTENED` lobes the rest is scaled by
    the GGX shadowing ``G1(alpha2, |dot(ns, L)|)``, ``alpha2 = saturate(0.125 tan^2)`` of
    the normal's deviation: a bumped diffuse surface darkens toward the smooth
    terminator instead of ending in a hard line.
    """
    cos_si = ir.dot(ns, L)
    cos_sn = ir.dot(ns, n)
    cut = ir.lt(cos_si * cos_sn * ir.dot(n, L), 0.0)
    if not softened:
        return ir.select(cut, 0.0, 1.0)
    cos_i = ir.abs_(cos_si)
    cos_d = ir.abs_(cos_sn)
    alpha2 = ir.saturate(BUMP_ALPHA2_PER_TAN2 * (1.0 / (cos_d * cos_d) - 1.0))
    tan2_i = ir.maximum(1.0 / (cos_i * cos_i) - 1.0, 0.0)
    g1 = 1.0 / (1.0 + 0.5 * (ir.sqrt(1.0 + alpha2 * tan2_i) - 1.0))
    g1 = ir.select(ir.lt(cos_i, 1e-6), 0.0, g1)
    g1 = ir.select(ir.or_(ir.ge(cos_d, 1.0), ir.ge(cos_i, 1.0)), 1.0, g1)
    return ir.select(cut, 0.0, g1)


#: Lobe evaluators: op -> (class, model building ``BSDF * cos`` as IR, without weight).
LOBES: dict[str, tuple[str, Callable[[Node, Shading], Node] | None]] = {
    "bsdf_diffuse": (DIFFUSE, eval_diffuse),
    "bsdf_oren_nayar": (DIFFUSE, eval_oren_nayar),
    "bsdf_translucent": (DIFFUSE, eval_translucent),
    "bsdf_sheen": (DIFFUSE, eval_sheen),
    "bsdf_ggx": (GLOSSY, eval_ggx),
    "emission": (EMISSIVE, None),
    "background": (EMISSIVE, None),
    "bsdf_transparent": (TRANSPARENT, None),
    "holdout": (HOLDOUT, None),
    "bssrdf_burley": (SUBSURFACE, None),
}


# --------------------------------------------------------------------------- flattening


def _is_const_zero(w: Node | None) -> bool:
    if w is None or not ir.is_const(w):
        return False
    v = ir.const_value(w)
    return all(x == 0.0 for x in (v if isinstance(v, tuple) else (v,)))


def _const_color(x: Node) -> Node | None:
    """A constant float or color as a constant color (None if not constant)."""
    if not ir.is_const(x):
        return None
    v = ir.const_value(x)
    return ir.const(v if isinstance(v, tuple) else (v, v, v), COLOR)


def _scale(w: Node | None, f: Node) -> Node:
    """Multiply an optional color weight by a float or color factor (as a color).

    Constant factors stay constants, so a constant zero weight is recognised and its
    lobe dropped.
    """
    fc = _const_color(f)
    if w is None:
        return fc if fc is not None else (_color(f) if f.type == FLOAT else f)
    wc = _const_color(w)
    if wc is not None and fc is not None:
        prod = np.float32(ir.const_value(wc)) * np.float32(ir.const_value(fc))
        return ir.const(tuple(float(v) for v in prod), COLOR)
    return w * f


def _one_minus(fac: Node) -> Node:
    if ir.is_const(fac):
        return ir.const(float(np.float32(1) - np.float32(ir.const_value(fac))))
    return 1.0 - fac


def flatten(closure: Node) -> list[tuple[Node | None, Node]]:
    """Weighted lobes of a closure tree: ``[(color weight or None for 1, lobe node)]``.

    A lobe reached along several paths appears once with the summed weight; lobes whose
    weight is the constant zero are dropped (as Cycles skips zero-weight closures).
    """
    order: list[Node] = []
    weights: dict[Node, Node | None] = {}
    stack: list[tuple[Node, Node | None]] = [(closure, None)]
    while stack:
        c, w = stack.pop()
        if _is_const_zero(w) or c.op == "closure_none":
            continue
        if c.op == "closure_add":
            stack.append((c.args[1], w))
            stack.append((c.args[0], w))
        elif c.op == "closure_mix":
            fac = c.args[2]
            stack.append((c.args[1], _scale(w, fac)))
            stack.append((c.args[0], _scale(w, _one_minus(fac))))
        elif c.op == "closure_scale":
            stack.append((c.args[0], _scale(w, c.args[1])))
        elif c.op in LOBES:
            if c in weights:
                prev = weights[c]
                one = ir.const((1.0, 1.0, 1.0), COLOR)
                weights[c] = (prev if prev is not None else one) + (w if w is not None else one)
            else:
                order.append(c)
                weights[c] = w
        else:
            raise ir.IRError(f"'{c.op}' is not a closure op")
    return [(weights[c], c) for c in order]


def _sum(terms: list[Node]) -> Node:
    if not terms:
        return _zero_color()
    total = terms[0]
    for t in terms[1:]:
        total = total + t
    return total


def lower_closure(closure: Node, shading_normal: Node | None = None) -> dict[str, Node]:
    """The lowered outputs (``direct``, ``emission``, ``transparency``, ``holdout``) of one
    closure tree, evaluated against ``light_input(...)``.  ``shading_normal``: the
    normal every node sees as N (Cycles' ``sd->N``; default ``geom("N")``): a lobe with
    another normal gets :func:`bump_shadowing`."""
    sh = Shading(V=ir.geom("I"), L=ir.light_input("L"))
    ns = ir.geom("N") if shading_normal is None else shading_normal
    by_class: dict[str, list[Node]] = {k: [] for k in (DIFFUSE, GLOSSY, EMISSIVE,
                                                         TRANSPARENT, HOLDOUT)}
    lambert: list[Node] = []
    lambert_n: Node | None = None
    glossy: tuple[Node, Node] | None = None
    for w, lobe in flatten(closure):
        if lobe.op == "bsdf_ggx" and not lobe.attr("aniso", False) \
                and not _reads_light(lobe, w):
            glossy = _sharper(glossy, (_arg(lobe, "alpha_x"), _arg(lobe, "N")))
        cls, model = LOBES[lobe.op]
        if cls == SUBSURFACE:
            continue
        if lobe.op == "bsdf_diffuse" and not _reads_light(lobe, w):
            n = _arg(lobe, "N")
            if lambert_n is None or n == lambert_n:
                lambert_n = n
                color = _arg(lobe, "color")
                lambert.append(color if w is None else w * color)
                continue
        with ir.origin_scope(lobe.origin or ir.Origin()):
            if model is not None:
                value = model(lobe, sh)
                n = _arg(lobe, "N")
                if is_bumped(n, ns):  # Cycles' term is 1 where the normals are equal
                    value = value * bump_shadowing(n, ns, sh.L, lobe.op in BUMP_SOFTENED)
            elif lobe.op == "holdout":
                value = ir.const((1.0, 1.0, 1.0), COLOR)
            else:
                value = _arg(lobe, "color")
            by_class[cls].append(value if w is None else w * value)
    light_terms = []
    for cls, factor in ((DIFFUSE, "diffuse_factor"), (GLOSSY, "specular_factor")):
        if by_class[cls]:
            light_terms.append(_sum(by_class[cls]) * ir.light_input(factor))
    if light_terms:
        direct = _sum(light_terms) * ir.light_input("radiance") * ir.light_input("visibility")
    else:
        direct = _zero_color()
    out = {
        "direct": direct,
        "emission": _sum(by_class[EMISSIVE]),
        "transparency": _sum(by_class[TRANSPARENT]),
        "holdout": _sum(by_class[HOLDOUT]),
    }
    if lambert:
        out[LAMBERT] = _sum(lambert)
        out[LAMBERT_N] = lambert_n
        if is_bumped(lambert_n, ns):
            out[LAMBERT_SHADOW] = bump_shadowing(lambert_n, ns, sh.L, True)
    if glossy is not None and light_terms:
        out[GLOSSY_ALPHA], out[GLOSSY_N] = glossy
        out[GLOSSY_V] = sh.V
    return out


#: Glossy lobes at least this rough (GGX alpha, roughness^2) are left to the light's
#: samples: their highlights are about as wide as the lights' reflections, and their
#: own samples would mostly miss the light.  Measured on a receiver 2 m under a
#: 1.5 x 0.6 m light, 16 light samples plus 4 of the lobe's against 16 light samples
#: (standard deviation of one shading sample's estimate over 4,000 rotations, three
#: receivers): alpha 0.002: 14.3 / 7.5 / 8.7 -> 0.09 / 0.13 / 0.15; 0.03: 0.48 / 0.31 /
#: 0.19 -> 0.07 / 0.10 / 0.09; 0.045: 0.18 / 0.10 / 0.071 -> 0.068 / 0.076 / 0.069;
#: 0.06: 0.078 / 0.053 / 0.052 -> 0.068 / 0.065 / 0.063; 0.09: 0.051 / 0.041 / 0.037
#: -> 0.061 / 0.050 / 0.044 (the balance heuristic; the power heuristic was no better).
MIS_ALPHA_MAX = 0.05


def _sharper(a: tuple[Node, Node] | None, b: tuple[Node, Node]) -> tuple[Node, Node] | None:
    """The lobe whose samples the backends combine with the lights': the sharpest of
    constant roughness (a coat over a base), else the first; none that is known to
    be too rough (:data:`MIS_ALPHA_MAX`)."""
    if ir.is_const(b[0]) and float(ir.const_value(b[0])) >= MIS_ALPHA_MAX:
        return a
    if a is None:
        return b
    if ir.is_const(a[0]) and ir.is_const(b[0]) \
            and float(ir.const_value(b[0])) < float(ir.const_value(a[0])):
        return b
    return a


#: Lowered outputs naming the glossy lobe that samples directions itself, combined
#: with the lights' samples by the balance heuristic where the light can be evaluated
#: along any direction (``ir.MIS_OUTPUTS``): its GGX alpha and normal, and the view.
GLOSSY_ALPHA, GLOSSY_N, GLOSSY_V = "glossy_alpha", "glossy_N", "glossy_V"
GLOSSY_OUTPUTS = (GLOSSY_ALPHA, GLOSSY_N, GLOSSY_V)


#: A glossy lobe samples one direction itself per this many light samples.
MIS_LIGHT_SAMPLES_PER_DIRECTION = 4


def mis_samples(light_samples: int) -> int:
    """How many directions a glossy lobe samples itself per light of ``light_samples``
    samples (a quarter; none for a light of fewer than 4, a point or a hard light)."""
    return light_samples // MIS_LIGHT_SAMPLES_PER_DIRECTION


def _vndf_frame() -> tuple[Node, Node, Node, Node, Node]:
    """The tangent frame about ``geom('N')`` and the view ``geom('I')`` in it."""
    from .lights import orthonormal_basis

    n, view = ir.geom("N"), ir.geom("I")
    t, b = orthonormal_basis(n)
    return n, t, b, view, ir.dot(view, n)


def _vndf_pdf(alpha: Node, n: Node, view: Node, cos_v: Node, wi: Node) -> Node:
    """The solid-angle pdf with which :func:`glossy_sampler` picks ``wi``:
    ``G1(V) D(h) / (4 N.V)`` for ``V.h > 0``, ``N.h > 0`` (the visible normals' density over
    ``4 V.h``)."""
    a2 = alpha * alpha
    h = safe_normalize(view + wi)
    g1 = 1.0 / (1.0 + ggx_lambda(a2, cos_v, sin2_between(n, view)))
    cos_h = ir.dot(n, h)
    d = ggx_D(a2, cos_h, sin2_between(n, h))
    # Microfacets face up: without N.h > 0 the formula counts mirrored ones too.
    ok = ir.and_(ir.and_(ir.gt(cos_v, 0.0), ir.gt(ir.dot(view, h), 0.0)), ir.gt(cos_h, 0.0))
    return ir.select(ok, g1 * d / (4.0 * ir.maximum(cos_v, 1e-30)), ir.const(0.0))


@lru_cache(maxsize=None)
def glossy_sampler() -> Program:
    """Directions of an isotropic GGX lobe (alpha ``param('alpha')``, normal
    ``geom('N')``, view ``geom('I')``) from the numbers ``light_sample()``: ``Wi``
    reflects the view about a normal drawn from the distribution of visible normals
    (Heitz 2018, "Sampling the GGX distribution of visible normals"), ``pdf`` is its
    density (:func:`glossy_pdf`), ``active`` is 1 where the lobe samples at all (alpha
    above Cycles' sharp threshold and below :data:`MIS_ALPHA_MAX`, the view above the
    normal).  One IR program, so both backends make the same directions."""
    alpha = ir.param("alpha", FLOAT, 0.1)
    n, t, b, view, cos_v = _vndf_frame()
    u = ir.light_sample()
    vh = ir.normalize(ir.vec3(alpha * ir.dot(view, t), alpha * ir.dot(view, b),
                              ir.maximum(cos_v, 1e-7)))
    vx, vy, vz = ir.component(vh, 0), ir.component(vh, 1), ir.component(vh, 2)
    len2 = vx * vx + vy * vy
    t1 = ir.select(ir.gt(len2, 1e-14), ir.vec3(-vy, vx, ir.const(0.0)) /
                   ir.sqrt(ir.maximum(len2, 1e-30)), ir.const((1.0, 0.0, 0.0), VEC3))
    t2 = ir.cross(vh, t1)
    r = ir.sqrt(ir.component(u, 0))
    phi = (2.0 * PI) * ir.component(u, 1)
    p1 = r * ir.cos(phi)
    s = 0.5 * (1.0 + vz)
    p2 = (1.0 - s) * ir.sqrt(ir.maximum(1.0 - p1 * p1, 0.0)) + s * (r * ir.sin(phi))
    nh = t1 * p1 + t2 * p2 + vh * ir.sqrt(ir.maximum(1.0 - p1 * p1 - p2 * p2, 0.0))
    m = ir.normalize(ir.vec3(alpha * ir.component(nh, 0), alpha * ir.component(nh, 1),
                             ir.maximum(ir.component(nh, 2), 1e-7)))
    h = t * ir.component(m, 0) + b * ir.component(m, 1) + n * ir.component(m, 2)
    wi = ir.normalize(h * (2.0 * ir.dot(view, h)) - view)
    active = ir.and_(ir.and_(ir.gt(alpha * alpha, ROUGHNESS_SQ_THRESH),
                             ir.lt(alpha, MIS_ALPHA_MAX)), ir.gt(cos_v, 0.0))
    return Program("glossy_sampler", (
        ("Wi", wi), ("pdf", _vndf_pdf(alpha, n, view, cos_v, wi)),
        ("active", ir.select(active, ir.const(1.0), ir.const(0.0)))))


@lru_cache(maxsize=None)
def glossy_pdf() -> Program:
    """The density of :func:`glossy_sampler`'s directions at ``geom('Wi')``."""
    alpha = ir.param("alpha", FLOAT, 0.1)
    n, _, _, view, cos_v = _vndf_frame()
    return Program("glossy_pdf", (("pdf", _vndf_pdf(alpha, n, view, cos_v,
                                                    ir.geom("Wi"))),))


#: The lowered outputs of the Lambertian lobes a backend integrates itself: their
#: summed colour weight, their normal, and, for a bumped normal, the per-sample bump
#: shadowing term (:func:`bump_shadowing`), which multiplies each sample's visibility.
LAMBERT, LAMBERT_N, LAMBERT_SHADOW = "lambert", "lambert_N", "lambert_shadow"


def sampled_direct(lowered: Program) -> Node:
    """What one light sample reflects off a lowered program, its Lambertian lobes
    included: ``direct`` plus ``lambert / pi * max(N.L, 0) * diffuse_factor * radiance *
    visibility`` (the term :func:`lambert_estimate` averages where it has no closed
    form; the definition the closure tests check against Cycles' models)."""
    direct = lowered.output("direct")
    if not lowered.has_output(LAMBERT):
        return direct
    cos = ir.maximum(ir.dot(lowered.output(LAMBERT_N), ir.light_input("L")), 0.0)
    vis = ir.light_input("visibility")
    if lowered.has_output(LAMBERT_SHADOW):
        vis = vis * lowered.output(LAMBERT_SHADOW)
    term = lowered.output(LAMBERT) * (cos * INV_PI * ir.light_input("diffuse_factor")) \
        * ir.light_input("radiance") * vis
    return direct + term


def factor_inputs(program: Program) -> frozenset[str]:
    """The light factors (``diffuse_factor``, ``specular_factor``) a lowered or dynamic
    program's light reads: those ``direct`` reads, and the diffuse factor where it has
    Lambertian lobes (:data:`LAMBERT`, integrated by the backends)."""
    read = {n.attr("name") for n in program.nodes
            if n.op == "light" and n.attr("name") in ("diffuse_factor", "specular_factor")}
    if program.has_output(LAMBERT):
        read.add("diffuse_factor")
    return frozenset(read)


def _reads_light(lobe: Node, w: Node | None) -> bool:
    """Whether a lobe's arguments or weight read a light input (no Blender node does:
    a closure's weight cannot see the light; an IR program could)."""
    roots = list(lobe.args) + ([w] if w is not None else [])
    return any(n.op == "light" for n in ir.topo_order(roots))


def lambert_estimate(lambert: np.ndarray, E: np.ndarray | None, exact: np.ndarray | None,
                     sampled: np.ndarray, w_vis: np.ndarray, w_all: np.ndarray,
                     samples: int) -> np.ndarray:
    """What the Lambertian lobes of weight ``lambert`` ``(n, 3)`` reflect from one light
    (numpy; the GLSL kernel's lines are the same arithmetic in the same order).

    Per shading sample, over the light's ``samples``: ``sampled`` is the sum of
    ``f_j * w_j`` and ``w_vis``/``w_all`` the sums of ``f_j * |w_j|`` and of ``|w_j|``
    over all samples, shadowed ones included, with ``f_j`` the sample's visibility (times
    the bump shadowing term :data:`LAMBERT_SHADOW` of a bumped normal) and
    ``w_j = max(N.L_j, 0) * diffuse_factor * radiance_j`` and ``|w| = w.r + w.g + w.b``.
    Where the light's irradiance ``E`` is ``exact``, the ratio estimator
    ``E * w_vis / w_all`` (the closed form times the sampled share that is visible:
    exactly ``E`` when every sample is visible, 0 when none is); elsewhere the plain
    average ``sampled / samples``.  Times ``lambert / pi``."""
    avg = sampled / np.float32(samples)
    if E is not None:
        use = exact & (w_all > 0.0)
        with np.errstate(all="ignore"):
            ratio = E * (w_vis / w_all)[:, None]
        avg = np.where(use[:, None], ratio, avg)
    return lambert * np.float32(INV_PI) * avg


#: Outputs of :func:`subsurface_terms`, the translucency pass's per-sample inputs.
SUBSURFACE_OUTPUTS = ("sss_weight", "sss_radius")


def subsurface_terms(program: Program) -> Program | None:
    """The subsurface inputs of a material program, or None when it has no subsurface
    lobe with a weight that is not the constant zero.

    A program with the outputs :data:`SUBSURFACE_OUTPUTS`: the summed lobe weight (RGB,
    closure weights and the lobe's colour), and the per-channel radius of the first
    lobe (a material mixing two subsurface lobes of different radii is rare; the
    translucency pass says so)."""
    if program.kind not in (ir.SURFACE, "generic") or not program.has_output("surface"):
        return None
    lobes = [(w, lb) for w, lb in flatten(program.output("surface"))
             if LOBES[lb.op][0] == SUBSURFACE]
    if not lobes:
        return None
    weights = [(_arg(lb, "color") if w is None else w * _arg(lb, "color")) for w, lb in lobes]
    first = lobes[0][1]
    outs = (("sss_weight", _sum(weights)), ("sss_radius", _arg(first, "radius")))
    return Program(program.name, outs, "generic", program.meta)


#: Outputs of a lowered surface the relighting evaluates (the rest are bake outputs).
SHADING_OUTPUTS = ("direct", "emission", "P", "lambert", "lambert_N", "lambert_shadow",
                   "glossy_alpha", "glossy_N", "glossy_V")


#: An optional output of a surface program: the normal its nodes see as N when it is
#: not ``geom("N")`` (Cycles' displacement as bump replaces ``sd->N`` itself); consumed
#: by :func:`lower_surface`.
SHADING_NORMAL = "shading_normal"


def lower_surface(program: Program) -> Program:
    """A material program (``surface`` closure, ...) as a lowered program (see module doc)."""
    if program.kind not in (ir.SURFACE, "generic"):
        raise ir.IRError(f"lower_surface expects a surface program, got '{program.kind}'")
    ns = program.output(SHADING_NORMAL) if program.has_output(SHADING_NORMAL) else None
    outs = dict(lower_closure(program.output("surface"), ns))
    outs["P"] = ir.geom("P")
    for name, node in program.outputs:
        if name not in ("surface", SHADING_NORMAL):
            if node.type == ir.CLOSURE:
                raise ir.IRError(f"output '{name}' of '{program.name}' is a closure")
            outs[name] = node
    return Program(program.name, tuple(outs.items()), "lowered", program.meta)
