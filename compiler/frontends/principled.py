"""Shader (closure) nodes lowered to IR closures, the Principled BSDF first.

Principled BSDF (Blender 4.x/5.x, Cycles' ``svm_node_closure_bsdf`` order): alpha
(transparent closure, the rest scaled by alpha), sheen, coat (with its tint's Beer-law
absorption along the refracted view ray), emission, metallic (F82-tint GGX), transmission,
dielectric specular (generalized Schlick with the real Fresnel curve, IOR Level and
Specular Tint), then diffuse (Lambert, or Oren-Nayar when Diffuse Roughness > 0).  Each
reflective layer attenuates the ones below it by Cycles' ``closure_layering_weight``
``weight * saturate(1 - max_c(albedo_c / weight_c))`` with the layer's albedo estimate:

* specular and coat: ``mix(F0, 1, s)`` where ``s`` is the lobe-averaged remapped Fresnel
  (Cycles' ``ggx_gen_schlick_ior_s`` table), computed here by 16-point stratified
  visible-normal quadrature in IR (:func:`gen_schlick_s`; abs. error <= 0.01);
* sheen: the Zeltner et al. 2022 directional albedo (MaterialX's published rational fit
  of the same LTC sheen model Cycles tabulates).

``MULTI_GGX`` (Blender's default) is modelled as Cycles does it, as a weight on the
single-scattering lobe: ``1 + Fms (1 - E) / E`` with Kulla-Conty's ``Fms`` from the lobe's
average Fresnel ``Fss`` and the GGX albedo ``E`` / average ``E_avg`` (tables computed in
:mod:`._ggx_tables`, bilinear like Cycles'); the coat is always energy-compensated, as
in Cycles; the layering albedo of compensated lobes includes ``E + Fms (1 - E)``.

Approximations (``info`` diagnostics): transmission keeps only its reflection lobe (direct
light through a refractive surface is dropped); subsurface is rendered as diffuse of the
base colour; thin film is ignored.  ``valid_reflection_N`` (normals whose mirror
direction would dip below the surface are tilted toward Ng) is applied as Cycles does,
with its bump map correction on (Blender's default).  Sheen is Cycles' LTC sheen from
the published fits of its tables (:func:`ltc_sheen`), built on a diffuse closure.

Other shader nodes: Diffuse, Glossy/Anisotropic (GGX, MULTI_GGX; Beckmann and
Ashikhmin-Shirley as GGX), Metallic (F82 and physical conductor), Glass (reflection
only), Sheen, Translucent, Transparent, Emission, Background, Holdout, Mix/Add Shader;
Subsurface Scattering and the Principled BSDF's subsurface lobe are Christensen-Burley
``bssrdf_burley`` closures, lit by the translucency pass (``compiler/subsurface.py``);
Toon and the hair BSDFs fall back to diffuse of their colour;
Refraction to no closure; Ray Portal to transparent.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

from .. import ir
from ..ir import COLOR, FLOAT, VEC3
from ..ir import Node as IRNode
from ..scene import Node
from . import _ggx_tables
from .blender_nodes import Lowerer, Scope, Val, fold_constants, register_node

ONE = (1.0, 1.0, 1.0)
#: Cycles' CLOSURE_WEIGHT_CUTOFF.
WEIGHT_CUTOFF = 1e-5


# --------------------------------------------------------------------------- small helpers


def _c1() -> IRNode:
    return ir.const(ONE, COLOR)


def is_zero(x: IRNode) -> bool:
    """True when ``x`` folds to a constant zero (float or colour)."""
    return is_value(x, 0.0)


def is_value(x: IRNode, value: float) -> bool:
    """True when ``x`` folds to a constant equal to ``value`` in every component."""
    x = fold_constants(x)
    if not ir.is_const(x):
        return False
    v = ir.const_value(x)
    return all(c == value for c in (v if isinstance(v, tuple) else (v,)))


def _col(x: IRNode) -> IRNode:
    return ir.cast(x, COLOR) if x.type == FLOAT else x


def _max3(c: IRNode) -> IRNode:
    return ir.maximum(ir.maximum(ir.component(c, 0), ir.component(c, 1)), ir.component(c, 2))


def _sum(closures: Sequence[IRNode]) -> IRNode:
    out = [c for c in closures if c.op != "closure_none"]
    if not out:
        return ir.closure_none()
    total = out[0]
    for c in out[1:]:
        total = ir.closure_add(total, c)
    return total


def layering(weight: IRNode, ratio: IRNode) -> IRNode:
    """Cycles' closure_layering_weight with ``ratio = albedo / weight`` per channel."""
    return weight * ir.saturate(1.0 - _max3(_col(ratio)))


def f0_from_ior(ior: IRNode) -> IRNode:
    """((ior - 1) / (ior + 1))^2."""
    r = (ior - 1.0) / (ior + 1.0)
    return r * r


def ior_from_f0(f0: IRNode) -> IRNode:
    """Cycles' ior_from_F0 (F0 clamped to [0, 0.99])."""
    s = ir.sqrt(ir.clamp(f0, 0.0, 0.99))
    return (1.0 + s) / (1.0 - s)


def fresnel_dielectric_cos(cosi: IRNode, eta: IRNode) -> IRNode:
    """Cycles' fresnel_dielectric_cos (unpolarised, TIR gives 1)."""
    c = ir.abs_(cosi)
    g2 = eta * eta - 1.0 + c * c
    g = ir.sqrt(ir.maximum(g2, 0.0))
    a = (g - c) / (g + c)
    b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    return ir.select(ir.gt(g2, 0.0), 0.5 * a * a * (1.0 + b * b), ir.const(1.0))


def fresnel_dielectric_fss(eta: IRNode) -> IRNode:
    """Average dielectric Fresnel (Kulla-Conty fit, as Cycles' fresnel_dielectric_Fss)."""
    lo = 0.997118 + eta * (0.1014 - eta * (0.965241 + eta * 0.130607))
    hi = (eta - 1.0) / (4.08567 + 1.00071 * eta)
    return ir.select(ir.lt(eta, 1.0), lo, hi)


def f82_tint_b(f0: IRNode, tint: IRNode) -> IRNode:
    """Cycles' fresnel_f82tint_B."""
    f = 6.0 / 7.0
    f5 = f ** 5
    return ir.mix(f0, _c1(), f5) * (7.0 / (f5 * f)) * (_c1() - tint)


def f82_fss(f0: IRNode, b: IRNode) -> IRNode:
    """Average F82-tint Fresnel (Cycles' fresnel_f82_Fss)."""
    return ir.mix(f0, _c1(), 1.0 / 21.0) - b * (1.0 / 126.0)


# --------------------------------------------------------------------------- tables


def hats(x: IRNode, knots: Sequence[float]) -> list[IRNode]:
    """Piecewise-linear interpolation weights of ``x`` over ``knots`` (clamped ends)."""
    xs = ir.clamp(x, float(knots[0]), float(knots[-1]))
    out = []
    for i, k in enumerate(knots):
        parts = []
        if i > 0:
            parts.append((xs - knots[i - 1]) * (1.0 / (k - knots[i - 1])))
        if i < len(knots) - 1:
            parts.append((knots[i + 1] - xs) * (1.0 / (knots[i + 1] - k)))
        w = parts[0] if len(parts) == 1 else ir.minimum(parts[0], parts[1])
        out.append(ir.saturate(w))
    return out


def table1d(x: IRNode, knots: Sequence[float], values: Sequence[float]) -> IRNode:
    """Linear interpolation of a 1D table (clamped)."""
    total: IRNode | None = None
    for w, v in zip(hats(x, knots), values):
        term = w * float(v)
        total = term if total is None else total + term
    return total  # type: ignore[return-value]


def table2d(x: IRNode, y: IRNode, xk: Sequence[float], yk: Sequence[float],
            table: Sequence[Sequence[float]]) -> IRNode:
    """Bilinear interpolation of a 2D table (clamped), as Cycles' lookup_table_read_2D."""
    hy = hats(y, yk)
    total: IRNode | None = None
    for wx, row in zip(hats(x, xk), table):
        inner: IRNode | None = None
        for wy, v in zip(hy, row):
            term = wy * float(v)
            inner = term if inner is None else inner + term
        term = wx * inner
        total = term if total is None else total + term
    return total  # type: ignore[return-value]


def ggx_E(rough: IRNode, mu: IRNode) -> IRNode:
    """Single-scattering GGX albedo E(roughness, cos) (Cycles' ggx_E)."""
    return table2d(rough, mu, _ggx_tables.R_KNOTS, _ggx_tables.MU_KNOTS, _ggx_tables.E)


def ggx_E_avg(rough: IRNode) -> IRNode:
    """Hemispherical average of E (Cycles' ggx_Eavg)."""
    return table1d(rough, _ggx_tables.R_KNOTS, _ggx_tables.E_AVG)


def gen_schlick_s(alpha: IRNode, mu: IRNode, eta: IRNode, n: int = 4) -> IRNode:
    """Lobe average of the remapped real Fresnel (Cycles' ggx_gen_schlick_ior_s).

    ``n x n`` stratified visible-normal samples of the isotropic GGX lobe at view angle
    ``mu`` (in the lobe's frame, so only scalar ops), each weighted by ``G2 / G1``.
    """
    a = ir.maximum(alpha, 1e-7)
    mu = ir.clamp(mu, 1e-4, 1.0)
    sinv = ir.sqrt(ir.maximum(1.0 - mu * mu, 0.0))
    lv = ir.sqrt(a * a * sinv * sinv + mu * mu)
    vhx, vhz = a * sinv / lv, mu / lv
    blend = 0.5 * (1.0 + vhz)
    f0 = f0_from_ior(eta)

    def lam(c: IRNode) -> IRNode:
        c = ir.maximum(c, 1e-7)
        return 0.5 * (ir.sqrt(1.0 + a * a * ir.maximum(1.0 / (c * c) - 1.0, 0.0)) - 1.0)

    lam_v = lam(mu)
    tot_w: IRNode | None = None
    tot_wf: IRNode | None = None
    for i in range(n):
        for j in range(n):
            r = math.sqrt((i + 0.5) / n)
            phi = 2.0 * math.pi * (j + 0.5) / n
            t1 = r * math.cos(phi)
            t2 = (1.0 - blend) * math.sqrt(1.0 - t1 * t1) + blend * (r * math.sin(phi))
            w = ir.sqrt(ir.maximum(1.0 - t2 * t2 - t1 * t1, 0.0))
            nx = w * vhx - t2 * vhz
            nz = t2 * vhx + w * vhz
            ex, ey, ez = a * nx, a * t1, ir.maximum(nz, 0.0)
            ln = ir.sqrt(ex * ex + ey * ey + ez * ez)
            hx, hz = ex / ln, ez / ln
            vh = sinv * hx + mu * hz
            lz = 2.0 * vh * hz - mu
            g = ir.select(ir.gt(lz, 0.0), (1.0 + lam_v) / (1.0 + lam_v + lam(lz)),
                          ir.const(0.0))
            wf = ir.saturate((fresnel_dielectric_cos(vh, eta) - f0) / (1.0 - f0))
            tot_w = g if tot_w is None else tot_w + g
            tot_wf = g * wf if tot_wf is None else tot_wf + g * wf
    return ir.select(ir.gt(tot_w, 0.0), tot_wf / tot_w, ir.const(0.0))  # type: ignore


def zeltner_sheen_albedo(mu: IRNode, rough: IRNode) -> IRNode:
    """Directional albedo of Zeltner et al.'s LTC sheen (MaterialX's rational fit)."""
    x = ir.clamp(mu, 0.0, 1.0)
    y = ir.clamp(rough, 0.01, 1.0)
    s = y * (0.0206607 + 1.58491 * y) / (0.0379424 + y * (1.32227 + y))
    m = y * (-0.193854 + y * (-1.14885 + y * (1.7932 - 0.95943 * y * y))) / (0.046391 + y)
    o = y * (0.000654023 + (-0.0207818 + 0.119681 * y) * y) / (1.26264 + y * (-1.92021 + y))
    z = (x - m) / s
    g = ir.exp(-0.5 * z * z) / (s * math.sqrt(2.0 * math.pi)) + o
    return ir.saturate(g)


def ltc_sheen(color: IRNode, n: IRNode, view: IRNode, rough: IRNode) -> IRNode:
    """Cycles' sheen (Zeltner et al. 2022 LTC, ``bsdf_sheen.h``) as an IR closure.

    Cycles evaluates ``albedo(mu, r) * z (a / |M^-1 w|^2)^2 / pi`` for the light direction
    ``w`` in the frame (view-projected tangent, bitangent, N), with the LTC coefficients
    and albedo tabulated; we use MaterialX's published rational fits of the same data.
    The lobe is expressed as a *diffuse* closure whose colour carries the light-dependent
    factor (``color * albedo * (a / |M^-1 w|^2)^2``): the Lambert ``max(z, 0) / pi`` of the
    diffuse model then completes the formula exactly, sheen counts as diffuse for the
    light's diffuse factor as in Cycles, and no new closure op is needed.
    """
    r = ir.clamp(rough, 0.01, 1.0)
    mu = ir.clamp(ir.dot(n, view), 0.0, 1.0)
    a = (2.58126 * mu + 0.813703 * r) * r / (1.0 + 0.310327 * mu * mu + 2.60994 * mu * r)
    b = ir.sqrt(1.0 - mu) * (r - 1.0) * r * r * r \
        / (0.0000254053 + 1.71228 * mu - 1.71506 * mu * r + 1.34174 * r * r)
    t = view - n * ir.dot(n, view)
    tl = ir.length(t)
    from ..lights import orthonormal_basis

    t = ir.select(ir.gt(tl, 1e-7), t / tl, orthonormal_basis(n)[0])
    bt = ir.cross(n, t)
    light = ir.light_input("L")
    x, y, z = ir.dot(t, light), ir.dot(bt, light), ir.dot(n, light)
    ax = a * x + b * z
    ay = a * y
    len_sq = ax * ax + ay * ay + z * z
    q = a / len_sq
    return ir.bsdf_diffuse(color=_col(color) * (zeltner_sheen_albedo(mu, r) * q * q), N=n)


def energy_terms(rough: IRNode, mu: IRNode, fss: IRNode) -> tuple[IRNode, IRNode]:
    """(eval factor, albedo factor) of Cycles' microfacet_ggx_preserve_energy.

    The lobe's evaluation is multiplied by ``1 + Fms (1 - E) / E`` and its weight (what
    the layering sees) by ``E + Fms (1 - E)``; ``fss`` is a float or colour.
    """
    e = ir.maximum(ggx_E(rough, ir.clamp(mu, 0.0, 1.0)), 1e-4)
    e_avg = ggx_E_avg(rough)
    fss = _col(fss)
    fms = fss * e_avg / (_c1() - fss * (1.0 - e_avg))
    missing = (1.0 - e) / e
    return _c1() + fms * missing, fms * (1.0 - e) + _col(e)


def rotate_around_axis(v: IRNode, axis: IRNode, angle: IRNode) -> IRNode:
    """Rodrigues rotation (Cycles' rotate_around_axis)."""
    c, s = ir.cos(angle), ir.sin(angle)
    return v * c + ir.cross(axis, v) * s + axis * (ir.dot(axis, v) * (1.0 - c))


def ensure_valid_specular_reflection(ng: IRNode, i: IRNode, n: IRNode) -> IRNode:
    """Cycles' ensure_valid_specular_reflection: tilt ``n`` toward ``ng`` just enough that
    the mirror direction of ``i`` stays above the surface."""
    r = n * (2.0 * ir.dot(n, i)) - i
    iz = ir.dot(i, ng)
    thr = ir.minimum(0.9 * iz, 0.01)
    x = normalize_fallback(n - ng * ir.dot(n, ng), n)
    ix = ir.dot(i, x)
    a = ix * ix + iz * iz
    b = 2.0 * (a + iz * thr)
    c = (thr + iz) * (thr + iz)
    disc = ir.sqrt(ir.maximum(b * b - 4.0 * a * c, 0.0))
    nz2 = ir.select(ir.lt(ix, 0.0), 0.25 * (b + disc) / a, 0.25 * (b - disc) / a)
    bent = x * ir.sqrt(ir.maximum(1.0 - nz2, 0.0)) + ng * ir.sqrt(ir.maximum(nz2, 0.0))
    return ir.select(ir.ge(ir.dot(ng, r), thr), n, bent)


def valid_reflection_normal(lw: Lowerer, n: IRNode) -> IRNode:
    """Cycles' maybe_ensure_valid_specular_reflection (bump map correction on, Blender's
    default): only when the shading normal differs from the true normal."""
    if lw.mode != "material":
        return n
    ng = ir.geom("Ng")
    d = n - ng
    return ir.select(ir.eq(ir.dot(d, d), 0.0), n,
                     ensure_valid_specular_reflection(ng, ir.geom("I"), n))


def normalize_fallback(n: IRNode, fallback: IRNode) -> IRNode:
    """Cycles' safe_normalize_fallback."""
    ln = ir.length(n)
    return ir.select(ir.gt(ln, 0.0), n / ln, fallback)


# --------------------------------------------------------------------------- principled


def _distribution(lw: Lowerer, scope: Scope, node: Node, allowed: tuple[str, ...]) -> str:
    d = node.settings.get("distribution", "GGX")
    if d not in allowed:
        lw.diag(scope, node, f"{d} distribution approximated by GGX", "info")
        return "GGX"
    return d


@register_node("ShaderNodeBsdfPrincipled")
def _principled(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    def f(key: str, default: float = 0.0) -> IRNode:
        return lw.f(scope, node, key) if lw.has_input(node, key) else ir.const(default)

    def c(key: str, default: tuple[float, float, float] = ONE) -> IRNode:
        return lw.c(scope, node, key) if lw.has_input(node, key) else ir.const(default, COLOR)

    multi = _distribution(lw, scope, node, ("GGX", "MULTI_GGX")) == "MULTI_GGX"
    sd_n = lw.geom_normal()
    view = lw.geom_incoming()
    n = normalize_fallback(lw.normal(scope, node, "Normal"), sd_n)
    base = ir.maximum(c("Base Color", (0.8, 0.8, 0.8)), 0.0)
    clamped_base = ir.minimum(base, 1.0)
    metallic = ir.saturate(f("Metallic"))
    roughness = ir.saturate(f("Roughness", 0.5))
    ior = ir.maximum(f("IOR", 1.5), 1e-5)
    alpha = ir.saturate(f("Alpha", 1.0))
    subsurface = ir.saturate(f("Subsurface Weight"))
    level = ir.maximum(f("Specular IOR Level", 0.5), 0.0)
    spec_tint = ir.maximum(c("Specular Tint"), 0.0)
    aniso = ir.saturate(f("Anisotropic"))
    transmission = ir.saturate(f("Transmission Weight"))
    coat_w = ir.maximum(f("Coat Weight"), 0.0)
    sheen_w = ir.maximum(f("Sheen Weight"), 0.0)
    emission = c("Emission Color") * f("Emission Strength")
    diffuse_rough = ir.saturate(f("Diffuse Roughness"))
    thin = f("Thin Film Thickness")
    if not (ir.is_const(thin) and ir.const_value(thin) <= 0.1):
        lw.diag(scope, node, "thin-film iridescence is not supported: ignored", "info")

    # Specular roughness (alpha) and the anisotropic tangent.
    alpha_x = alpha_y = roughness * roughness
    tangent = None
    if not is_zero(aniso):
        aspect = ir.sqrt(1.0 - aniso * 0.9)
        alpha_x, alpha_y = alpha_x / aspect, alpha_y * aspect
        tangent = lw.v(scope, node, "Tangent", implicit=lambda: ir.geom("tangent")) \
            if lw.mode == "material" else ir.const((1.0, 0.0, 0.0), VEC3)
        rot = f("Anisotropic Rotation")
        if not is_zero(rot):
            tangent = rotate_around_axis(tangent, n, rot * (2.0 * math.pi))
    table_rough = ir.sqrt(ir.sqrt(alpha_x * alpha_y))
    n_spec = valid_reflection_normal(lw, n)  # Cycles' valid_reflection_N (glossy lobes)
    mu = ir.dot(n_spec, view)

    weight = _c1()
    lobes: list[IRNode] = []

    if not is_value(alpha, 1.0):
        lobes.append(ir.bsdf_transparent(color=weight * (1.0 - alpha)))
        weight = weight * alpha

    coat_n = sd_n
    if not is_zero(coat_w):
        coat_n = normalize_fallback(lw.normal(scope, node, "Coat Normal"), sd_n)

    if not is_zero(sheen_w):
        sheen_rough = ir.saturate(f("Sheen Roughness", 0.5))
        sheen_tint = ir.maximum(c("Sheen Tint"), 0.0)
        sheen_n = n if is_zero(coat_w) else \
            ir.normalize(ir.mix(n, coat_n, ir.saturate(coat_w)))
        lobes.append(ltc_sheen(weight * sheen_tint * sheen_w, sheen_n, view, sheen_rough))
        albedo = zeltner_sheen_albedo(ir.dot(sheen_n, view), ir.clamp(sheen_rough, 0.01, 1.0))
        weight = layering(weight, sheen_tint * (sheen_w * albedo))

    if not is_zero(coat_w):
        coat_rough = ir.saturate(f("Coat Roughness", 0.03))
        coat_ior = ir.maximum(f("Coat IOR", 1.5), 1.0)
        coat_tint = ir.maximum(c("Coat Tint"), 0.0)
        coat_n = valid_reflection_normal(lw, coat_n)
        coat_mu = ir.dot(coat_n, view)
        coat_alpha = coat_rough * coat_rough
        ev, alb = energy_terms(coat_rough, coat_mu, fresnel_dielectric_fss(coat_ior))
        lobes.append(ir.bsdf_ggx(color=weight * coat_w * ev, N=coat_n, alpha_x=coat_alpha,
                                 fresnel="dielectric", ior=coat_ior))
        est = ir.mix(f0_from_ior(coat_ior), 1.0,
                     gen_schlick_s(coat_alpha, coat_mu, coat_ior))
        est = ir.select(ir.gt(coat_ior, 1.0), est, ir.const(0.0))
        weight = layering(weight, alb * (coat_w * est))
        if not is_value(coat_tint, 1.0):
            cos_ni = coat_mu
            cos_nt = ir.sqrt(1.0 - (1.0 / (coat_ior * coat_ior)) * (1.0 - cos_ni * cos_ni))
            weight = weight * ir.mix(_c1(), ir.pow_(coat_tint, 1.0 / cos_nt), coat_w)

    if not is_zero(emission):
        lobes.append(ir.emission(color=emission * weight))

    def ggx(color: IRNode, **fresnel_args: IRNode) -> IRNode:
        if tangent is None:
            return ir.bsdf_ggx(color=color, N=n_spec, alpha_x=alpha_x, **fresnel_args)
        return ir.bsdf_ggx(color=color, N=n_spec, alpha_x=alpha_x, aniso=True, T=tangent,
                           alpha_y=alpha_y, **fresnel_args)

    if not is_zero(metallic):
        tint82 = ir.minimum(spec_tint, 1.0)
        scale = weight * metallic
        if multi:
            fss = f82_fss(clamped_base, f82_tint_b(clamped_base, tint82))
            ev, _ = energy_terms(table_rough, mu, fss)
            scale = scale * ev
        lobes.append(ggx(scale, fresnel="f82_tint", f0=clamped_base, f82_tint=tint82))
        weight = weight * (1.0 - metallic)

    if not is_zero(transmission):
        lw.diag(scope, node, "transmission approximated: only its reflection lobe is "
                             "kept (light refracted through the surface is dropped)", "info")
        lobes.append(ir.bsdf_ggx(color=weight * transmission, N=n_spec,
                                 alpha_x=roughness * roughness, fresnel="generalized_schlick",
                                 f0=ir.saturate(_col(f0_from_ior(ior)) * spec_tint),
                                 f90=_c1(), exponent=-ior, ior=ior))
        weight = weight * (1.0 - transmission)

    # Specular: IOR Level rescales F0 and the IOR (identity at 0.5).
    f0 = f0_from_ior(ior)
    eta = ior
    if not is_value(level, 0.5):
        f0 = f0 * (2.0 * level)
        eta = ior_from_f0(f0)
        eta = ir.select(ir.lt(ior, 1.0), 1.0 / eta, eta)
    if not is_value(eta, 1.0):
        f0t = ir.saturate(_col(f0) * spec_tint)
        scale = weight
        eta_t = ir.maximum(eta, 1.0 / eta)  # Cycles' table is indexed by |eta-1|/(eta+1)
        s_real = ir.saturate((fresnel_dielectric_fss(eta) - f0_from_ior(eta))
                             / (1.0 - f0_from_ior(eta)))
        alb = _c1()
        if multi:
            ev, alb = energy_terms(table_rough, mu, ir.mix(f0t, _c1(), s_real))
            scale = scale * ev
        lobes.append(ggx(scale, fresnel="generalized_schlick", f0=f0t, f90=_c1(),
                         exponent=-eta, ior=eta))
        est = ir.mix(f0t, _c1(), gen_schlick_s(table_rough * table_rough, mu, eta_t))
        weight = layering(weight, alb * est)

    diffuse_scale = weight * (1.0 - subsurface)
    if is_zero(diffuse_rough):
        lobes.append(ir.bsdf_diffuse(color=diffuse_scale * base, N=n))
    else:
        # Oren-Nayar's energy compensation uses the lobe colour as albedo: keep it base.
        lobes.append(ir.closure_scale(ir.bsdf_oren_nayar(color=base, N=n,
                                                         roughness=diffuse_rough),
                                      diffuse_scale))
    if not is_zero(subsurface):
        # Cycles: the subsurface lobe takes the diffuse slot (weight x Subsurface Weight x
        # base colour), radius = Subsurface Radius x Scale per channel, albedo = base;
        # its entry normal is the specular one (maybe_ensure_valid_specular_reflection).
        _subsurface_method(lw, scope, node)
        radius = ir.maximum(c("Subsurface Radius", (1.0, 0.2, 0.1)), 0.0) * \
            ir.maximum(f("Subsurface Scale", 0.05), 0.0)
        lobes.append(ir.bssrdf_burley(color=weight * subsurface * clamped_base,
                                      radius=_col(radius), albedo=clamped_base, N=n_spec))
    return {"BSDF": Val(_sum(lobes), "SHADER")}


def _subsurface_method(lw: Lowerer, scope: Scope, node: Node) -> None:
    """Say when the node's subsurface method is not Christensen-Burley (the one modelled)."""
    method = node.settings.get("subsurface_method", "RANDOM_WALK")
    if method != "BURLEY":
        lw.diag(scope, node, f"subsurface method {method} approximated by the "
                             f"Christensen-Burley profile (set the method to Christensen-"
                             f"Burley to match Cycles)", "info")


# --------------------------------------------------------------------------- other BSDFs


@register_node("ShaderNodeBsdfDiffuse")
def _diffuse(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    color = lw.c(scope, node, "Color")
    rough = lw.f(scope, node, "Roughness")
    n = normalize_fallback(lw.normal(scope, node), lw.geom_normal())
    if is_zero(rough):
        return {"BSDF": Val(ir.bsdf_diffuse(color=color, N=n), "SHADER")}
    # Oren-Nayar at roughness 0 is Lambert, so a varying roughness needs no branch.
    return {"BSDF": Val(ir.bsdf_oren_nayar(color=color, N=n, roughness=rough), "SHADER")}


def _glossy_lobe(lw: Lowerer, scope: Scope, node: Node, color: IRNode,
                 allowed: tuple[str, ...], **fresnel_args: IRNode) -> IRNode:
    dist = _distribution(lw, scope, node, allowed)
    n = valid_reflection_normal(lw, normalize_fallback(lw.normal(scope, node),
                                                       lw.geom_normal()))
    alpha = ir.saturate(lw.f(scope, node, "Roughness"))
    alpha = alpha * alpha
    aniso = ir.clamp(lw.f(scope, node, "Anisotropy"), -0.99, 0.99) \
        if lw.has_input(node, "Anisotropy") else ir.const(0.0)
    fss = fresnel_args.pop("_fss", color)
    anisotropic = not is_zero(aniso) and lw.mode == "material"
    if anisotropic:
        t = lw.v(scope, node, "Tangent", implicit=lambda: ir.geom("tangent"))
        rot = lw.f(scope, node, "Rotation")
        if not is_zero(rot):
            t = rotate_around_axis(t, n, rot * (2.0 * math.pi))
        neg = ir.lt(aniso, 0.0)
        ax = ir.select(neg, alpha / (1.0 + aniso), alpha * (1.0 - aniso))
        ay = ir.select(neg, alpha * (1.0 + aniso), alpha / (1.0 - aniso))
        rough = ir.sqrt(ir.sqrt(ax * ay))
    else:
        rough = ir.sqrt(alpha)
    color_w = color
    if dist == "MULTI_GGX":
        ev, _ = energy_terms(rough, ir.dot(n, lw.geom_incoming()), fss)
        color_w = color * ev
    if not anisotropic:
        return ir.bsdf_ggx(color=color_w, N=n, alpha_x=alpha, **fresnel_args)
    return ir.bsdf_ggx(color=color_w, N=n, alpha_x=ax, aniso=True, T=t, alpha_y=ay,
                       **fresnel_args)


@register_node("ShaderNodeBsdfAnisotropic", "ShaderNodeBsdfGlossy")
def _glossy(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    color = ir.maximum(lw.c(scope, node, "Color"), 0.0)
    return {"BSDF": Val(_glossy_lobe(lw, scope, node, color, ("GGX", "MULTI_GGX")), "SHADER")}


@register_node("ShaderNodeBsdfMetallic")
def _metallic(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if node.settings.get("fresnel_type", "F82") == "PHYSICAL_CONDUCTOR":
        eta = ir.cast(lw.v(scope, node, "IOR"), COLOR)
        k = ir.cast(lw.v(scope, node, "Extinction"), COLOR)
        # Average Fresnel of a conductor: Schlick-style from its normal-incidence value.
        f0 = ((eta - 1.0) * (eta - 1.0) + k * k) / ((eta + 1.0) * (eta + 1.0) + k * k)
        lobe = _glossy_lobe(lw, scope, node, _c1(), ("GGX", "MULTI_GGX"), fresnel="conductor",
                            n=eta, k=k, _fss=ir.mix(f0, _c1(), 1.0 / 21.0))
    else:
        f0 = ir.saturate(lw.c(scope, node, "Base Color"))
        tint = ir.saturate(lw.c(scope, node, "Edge Tint"))
        lobe = _glossy_lobe(lw, scope, node, _c1(), ("GGX", "MULTI_GGX"), fresnel="f82_tint",
                            f0=f0, f82_tint=tint, _fss=f82_fss(f0, f82_tint_b(f0, tint)))
    return {"BSDF": Val(lobe, "SHADER")}


@register_node("ShaderNodeBsdfGlass")
def _glass(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    lw.diag(scope, node, "Glass approximated by its reflection lobe (refracted light "
                         "is dropped)", "info")
    color = ir.maximum(lw.c(scope, node, "Color"), 0.0)
    ior = ir.maximum(lw.f(scope, node, "IOR"), 1e-5)
    n = valid_reflection_normal(lw, normalize_fallback(lw.normal(scope, node),
                                                       lw.geom_normal()))
    alpha = ir.saturate(lw.f(scope, node, "Roughness"))
    lobe = ir.bsdf_ggx(color=color, N=n, alpha_x=alpha * alpha, fresnel="generalized_schlick",
                       f0=_col(f0_from_ior(ior)), f90=_c1(), exponent=-ior, ior=ior)
    return {"BSDF": Val(lobe, "SHADER")}


@register_node("ShaderNodeBsdfRefraction")
def _refraction(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    lw.diag(scope, node, "Refraction BSDF: refracted direct light is not modelled (no "
                         "closure)")
    return {"BSDF": Val(ir.closure_none(), "SHADER")}


@register_node("ShaderNodeBsdfTranslucent")
def _translucent(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    n = valid_reflection_normal(lw, normalize_fallback(lw.normal(scope, node),
                                                       lw.geom_normal()))
    return {"BSDF": Val(ir.bsdf_translucent(color=lw.c(scope, node, "Color"), N=n), "SHADER")}


@register_node("ShaderNodeBsdfTransparent")
def _transparent(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    return {"BSDF": Val(ir.bsdf_transparent(color=lw.c(scope, node, "Color")), "SHADER")}


@register_node("ShaderNodeBsdfSheen", "ShaderNodeBsdfVelvet")
def _sheen(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if node.settings.get("distribution", "MICROFIBER") != "MICROFIBER" \
            or node.type == "ShaderNodeBsdfVelvet":
        lw.diag(scope, node, "Ashikhmin velvet approximated by the sheen closure", "info")
    key = "Roughness" if lw.has_input(node, "Roughness") else "Sigma"
    n = normalize_fallback(lw.normal(scope, node), lw.geom_normal())
    lobe = ltc_sheen(lw.c(scope, node, "Color"), n, lw.geom_incoming(),
                     ir.saturate(lw.f(scope, node, key)))
    return {"BSDF": Val(lobe, "SHADER")}


@register_node("ShaderNodeEmission")
def _emission(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    col = lw.c(scope, node, "Color") * lw.f(scope, node, "Strength")
    return {"Emission": Val(ir.emission(color=col), "SHADER")}


@register_node("ShaderNodeBackground")
def _background(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    col = lw.c(scope, node, "Color") * lw.f(scope, node, "Strength")
    return {"Background": Val(ir.background(color=col), "SHADER")}


@register_node("ShaderNodeHoldout")
def _holdout(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    return {"Holdout": Val(ir.holdout(), "SHADER")}


@register_node("ShaderNodeMixShader")
def _mix_shader(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    fac = ir.saturate(lw.f(scope, node, "Fac"))
    a, b = lw.shader(scope, node, "Shader"), lw.shader(scope, node, "Shader_001")
    if is_zero(fac):
        return {"Shader": Val(a, "SHADER")}
    if is_value(fac, 1.0):
        return {"Shader": Val(b, "SHADER")}
    return {"Shader": Val(ir.closure_mix(a, b, fac), "SHADER")}


@register_node("ShaderNodeAddShader")
def _add_shader(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    a, b = lw.shader(scope, node, "Shader"), lw.shader(scope, node, "Shader_001")
    return {"Shader": Val(_sum([a, b]), "SHADER")}


def _diffuse_fallback(what: str, severity: str = "info"):
    def handler(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
        lw.diag(scope, node, f"{what} approximated by a diffuse BSDF of its colour",
                severity)
        color = lw.c(scope, node, "Color") if lw.has_input(node, "Color") \
            else ir.const((0.8, 0.8, 0.8), COLOR)
        n = normalize_fallback(lw.normal(scope, node), lw.geom_normal()) \
            if lw.has_input(node, "Normal") else lw.geom_normal()
        out = node.outputs[0].identifier if node.outputs else "BSDF"
        return {out: Val(ir.bsdf_diffuse(color=color, N=n), "SHADER")}

    return handler


@register_node("ShaderNodeSubsurfaceScattering")
def _subsurface_scattering(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    """Subsurface Scattering: a Burley lobe of Color, Radius x Scale, albedo Color."""
    _subsurface_method(lw, scope, node)
    color = ir.maximum(lw.c(scope, node, "Color"), 0.0) if lw.has_input(node, "Color") \
        else ir.const((0.8, 0.8, 0.8), COLOR)
    radius = lw.c(scope, node, "Radius") if lw.has_input(node, "Radius") \
        else ir.const((1.0, 0.2, 0.1), COLOR)
    scale = lw.f(scope, node, "Scale") if lw.has_input(node, "Scale") else ir.const(0.05)
    n = normalize_fallback(lw.normal(scope, node), lw.geom_normal()) \
        if lw.has_input(node, "Normal") else lw.geom_normal()
    clamped = ir.minimum(color, 1.0)
    return {"BSSRDF": Val(ir.bssrdf_burley(color=clamped, radius=_col(
        ir.maximum(radius, 0.0) * ir.maximum(scale, 0.0)), albedo=clamped, N=n), "SHADER")}
register_node("ShaderNodeBsdfToon")(_diffuse_fallback("Toon BSDF", "warning"))
register_node("ShaderNodeBsdfHair", "ShaderNodeBsdfHairPrincipled")(
    _diffuse_fallback("hair BSDF", "warning"))


@register_node("ShaderNodeBsdfRayPortal")
def _ray_portal(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    lw.diag(scope, node, "Ray Portal BSDF: treated as transparent")
    return {"BSDF": Val(ir.bsdf_transparent(color=lw.c(scope, node, "Color")), "SHADER")}


# --------------------------------------------------------------------------- fresnel nodes


@register_node("ShaderNodeFresnel")
def _fresnel(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    back = ir.geom("backfacing") if lw.mode == "material" else ir.const(0.0)
    res = lw.try_lib("fresnel", lw.f(scope, node, "IOR"), lw.normal(scope, node),
                     lw.geom_incoming(), back)
    if res is not None:
        return {"Fac": Val(res[0], "VALUE")}
    # Fallback without the node library: Cycles' svm_node_fresnel in IR.
    eta = ir.maximum(lw.f(scope, node, "IOR"), 1e-5)
    n = lw.normal(scope, node)
    if lw.mode == "material":
        eta = ir.select(ir.gt(ir.geom("backfacing"), 0.5), 1.0 / eta, eta)
    f = fresnel_dielectric_cos(ir.dot(lw.geom_incoming(), n), eta)
    return {"Fac": Val(f, "VALUE")}


@register_node("ShaderNodeLayerWeight")
def _layer_weight(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    blend = lw.f(scope, node, "Blend")
    n = lw.normal(scope, node)
    back_f = ir.geom("backfacing") if lw.mode == "material" else ir.const(0.0)
    res = lw.try_lib("layer_weight", blend, n, lw.geom_incoming(), back_f)
    if res is not None:
        return {"Fresnel": Val(res[0], "VALUE"), "Facing": Val(res[1], "VALUE")}
    # Fallback without the node library: Cycles' svm_node_layer_weight in IR.
    cosi = ir.dot(lw.geom_incoming(), n)
    eta = ir.maximum(1.0 - blend, 1e-5)
    back = ir.gt(ir.geom("backfacing"), 0.5) if lw.mode == "material" else ir.const(False)
    eta = ir.select(back, eta, 1.0 / eta)
    fresnel = fresnel_dielectric_cos(cosi, eta)
    facing = ir.abs_(cosi)
    if not is_value(blend, 0.5):
        b = ir.clamp(blend, 0.0, 1.0 - 1e-5)
        b = ir.select(ir.lt(b, 0.5), 2.0 * b, 0.5 / (1.0 - b))
        facing = ir.select(ir.eq(blend, 0.5), facing, ir.pow_(facing, b))
    return {"Fresnel": Val(fresnel, "VALUE"), "Facing": Val(1.0 - facing, "VALUE")}


@register_node("ShaderNodeLightFalloff")
def _light_falloff(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    strength = lw.f(scope, node, "Strength")
    smooth = lw.f(scope, node, "Smooth")
    if lw.mode == "light":
        length = lw.light_inputs["distance"]
    else:
        lw.diag(scope, node, "Light Falloff outside a light tree: ray length is the "
                             "distance to the camera", "info")
        cam = ir.const(tuple(float(x) for x in lw.snapshot.camera.matrix_world[:3, 3]), VEC3)
        length = ir.distance(lw.geom_position(), cam)
    sq = length * length
    # Cycles skips smoothing when the squared length is not finite (sun lights).
    smooth_f = ir.select(ir.and_(ir.gt(smooth, 0.0), ir.lt(sq, 1e30)), sq / (smooth + sq),
                         ir.const(1.0))
    return {"Quadratic": Val(strength * smooth_f, "VALUE"),
            "Linear": Val(strength * length * smooth_f, "VALUE"),
            "Constant": Val(strength * sq * smooth_f, "VALUE")}


__all__ = ["layering", "gen_schlick_s", "ggx_E", "ggx_E_avg", "energy_terms",
           "zeltner_sheen_albedo", "fresnel_dielectric_cos", "fresnel_dielectric_fss",
           "f82_tint_b", "f82_fss", "table1d", "table2d", "hats"]
