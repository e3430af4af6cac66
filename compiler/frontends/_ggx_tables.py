"""Single-scattering GGX albedo tables for the Principled layering (generated, see below).

``E[i][j]`` is the directional albedo of the isotropic GGX reflection lobe with F = 1
(height-correlated Smith G, Cycles' ``ggx_E``) at roughness ``R_KNOTS[i]`` (Blender's
roughness, alpha = r^2) and ``cos(theta_v) = MU_KNOTS[j]``; ``E_AVG[i]`` is its cosine-
weighted hemispherical average ``2 int E(mu) mu dmu`` (Cycles' ``ggx_Eavg``).  The values
were computed by this module's :func:`generate` (visible-normal sampling, 300 x 300
stratified samples per entry, 64-point Gauss-Legendre over mu for the average), not
copied from Cycles; run ``python -m lightspeed.compiler.frontends._ggx_tables`` to print
them again.
"""

from __future__ import annotations

import numpy as np

R_KNOTS = tuple(i / 10.0 for i in range(11))
MU_KNOTS = (0.001, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.65, 0.8, 1.0)

# fmt: off
E = (
    (1.00000, 1.00000, 1.00000, 1.00000, 1.00000, 1.00000,
     1.00000, 1.00000, 1.00000, 1.00000, 1.00000, 1.00000),
    (0.97967, 0.91360, 0.97628, 0.99421, 0.99765, 0.99863,
     0.99973, 0.99987, 0.99992, 0.99997, 0.99999, 1.00000),
    (0.99481, 0.91799, 0.89097, 0.92885, 0.95910, 0.97501,
     0.98834, 0.99324, 0.99548, 0.99713, 0.99765, 0.99878),
    (0.99743, 0.95321, 0.90735, 0.88440, 0.89507, 0.91407,
     0.94587, 0.96453, 0.97504, 0.98337, 0.98758, 0.99059),
    (0.99802, 0.96583, 0.92789, 0.88832, 0.87164, 0.86979,
     0.88613, 0.90792, 0.92639, 0.94584, 0.95797, 0.96748),
    (0.99788, 0.96773, 0.93314, 0.89163, 0.86443, 0.84816,
     0.83791, 0.84428, 0.85726, 0.87871, 0.89728, 0.91579),
    (0.99734, 0.96392, 0.92719, 0.88241, 0.84980, 0.82577,
     0.79627, 0.78386, 0.78212, 0.79043, 0.80441, 0.82451),
    (0.99651, 0.95650, 0.91374, 0.86191, 0.82312, 0.79271,
     0.74900, 0.72107, 0.70397, 0.69201, 0.69055, 0.69776),
    (0.99544, 0.94654, 0.89505, 0.83307, 0.78631, 0.74890,
     0.69216, 0.65135, 0.62122, 0.58982, 0.56989, 0.55517),
    (0.99416, 0.93470, 0.87264, 0.79846, 0.74246, 0.69739,
     0.62783, 0.57587, 0.53533, 0.48886, 0.45411, 0.41997),
    (0.99300, 0.92146, 0.84775, 0.76020, 0.69447, 0.64165,
     0.56010, 0.49889, 0.45069, 0.39449, 0.35126, 0.30685),
)
E_AVG = (1.00000, 0.99966, 0.99545, 0.97736, 0.94039, 0.88236, 0.80294, 0.70743,
         0.60421, 0.50236, 0.40914)
# fmt: on


def vndf_albedo(alpha: float, mu: float, n: int = 300, eta: float | None = None
                ) -> tuple[float, float]:
    """(E, s) of GGX at (alpha, mu) by stratified visible-normal sampling.

    ``s`` is the lobe average of the real dielectric Fresnel of ``eta`` remapped to
    [0, 1] between F0 and 1 (Cycles' ``ggx_gen_schlick_ior_s``); 0 without ``eta``.
    """
    alpha = max(alpha, 1e-7)
    u = (np.arange(n) + 0.5) / n
    u1, u2 = (a.ravel() for a in np.meshgrid(u, u, indexing="ij"))
    sinv = np.sqrt(max(1.0 - mu * mu, 0.0))
    lv = np.sqrt(alpha * alpha * sinv * sinv + mu * mu)
    vhx, vhz = alpha * sinv / lv, mu / lv
    r, phi = np.sqrt(u1), 2.0 * np.pi * u2
    t1, t2 = r * np.cos(phi), r * np.sin(phi)
    s_ = 0.5 * (1.0 + vhz)
    t2 = (1.0 - s_) * np.sqrt(1.0 - t1 * t1) + s_ * t2
    w = np.sqrt(np.maximum(0.0, 1.0 - t1 * t1 - t2 * t2))
    nx, ny, nz = -t2 * vhz + w * vhx, t1, t2 * vhx + w * vhz
    ex, ey, ez = alpha * nx, alpha * ny, np.maximum(nz, 0.0)
    ln = np.sqrt(ex * ex + ey * ey + ez * ez)
    hx, hz = ex / ln, ez / ln
    vh = sinv * hx + mu * hz
    lz = 2.0 * vh * hz - mu

    def lam(c: np.ndarray | float) -> np.ndarray:
        c = np.maximum(c, 1e-7)
        return 0.5 * (np.sqrt(1.0 + alpha * alpha * np.maximum(1.0 / (c * c) - 1.0, 0.0)) - 1.0)

    wt = np.where(lz > 0, (1.0 + lam(mu)) / (1.0 + lam(mu) + lam(lz)), 0.0)
    e = float(wt.mean())
    if eta is None:
        return e, 0.0
    c = np.abs(vh)
    g2 = eta * eta - 1.0 + c * c
    g = np.sqrt(np.maximum(g2, 0.0))
    a_ = (g - c) / (g + c)
    b_ = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    f = np.where(g2 > 0, 0.5 * a_ * a_ * (1.0 + b_ * b_), 1.0)
    f0 = ((eta - 1.0) / (eta + 1.0)) ** 2
    wf = np.clip((f - f0) / (1.0 - f0), 0.0, 1.0)
    return e, float((wt * wf).mean() / max(e, 1e-12))


def generate(n: int = 300) -> tuple[tuple[tuple[float, ...], ...], tuple[float, ...]]:
    """Recompute ``E`` and ``E_AVG``."""
    e = tuple(tuple(round(vndf_albedo(r * r, mu, n)[0], 5) for mu in MU_KNOTS)
              for r in R_KNOTS)
    x, wq = np.polynomial.legendre.leggauss(64)
    mus = 0.5 * (x + 1.0)
    avg = []
    for r in R_KNOTS:
        vals = np.array([vndf_albedo(r * r, float(m), max(n // 2, 50))[0] for m in mus])
        avg.append(round(float(np.sum(wq * 0.5 * 2.0 * vals * mus)), 5))
    return e, tuple(avg)


if __name__ == "__main__":  # pragma: no cover - regeneration tool
    table, average = generate()
    print("E = (")
    for row in table:
        vals = [f"{v:.5f}" for v in row]
        print("    (" + ", ".join(vals[:6]) + ",\n     " + ", ".join(vals[6:]) + "),")
    print(")")
    print("E_AVG = (" + ", ".join(f"{v:.5f}" for v in average) + ")")
