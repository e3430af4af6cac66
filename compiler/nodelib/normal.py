"""Normal Map, Bump, Fresnel and Layer Weight nodes, and Cycles' shading-normal fix-up
(svm_node_normal_map, svm_node_set_bump, svm_node_fresnel, svm_node_layer_weight,
ensure_valid_specular_reflection).

Conventions for the per-sample inputs the frontend provides (all world space, unit
length unless said otherwise):

* ``N``: the shading normal Cycles' ``sd->N`` (smooth normal, flipped to face the viewer
  on back faces); ``Ng``: the geometric normal ``sd->Ng`` (also flipped on back faces);
  ``I``: the direction towards the viewer, ``sd->wi``; ``backfacing``: 1.0 on back faces.

LibFuncs
--------
``ensure_valid_reflection(Ng, I, N) -> (N)``
    Cycles' ensure_valid_specular_reflection: tilts N towards Ng just enough that the
    mirror direction of I stays above the surface.  For closures (BSDF set-up); in
    Cycles 5.0 neither Normal Map nor Bump applies it to their output (measured).  Written
    from Cycles' algorithm but not checked against a render (no node outputs it): verify
    it through the BSDF tests before relying on it.
``normal_map(color, strength, tangent, tangent_sign, normal, N, backfacing, obj_row0,
obj_row1, obj_row2, space) -> (normal)``
    ShaderNodeNormalMap; ``space = NORMAL_MAP_SPACES[node.space]``.  TANGENT: ``tangent``
    and ``tangent_sign`` are the UV map's tangent attribute (Cycles' ``geom:tangent`` /
    ``geom:tangent_sign``), ``normal`` the un-normalised interpolated smooth normal (the
    un-flipped geometric normal for flat faces), all in world space (Cycles works in the
    mesh's space, which is world space for meshes whose transform it applies at sync: every
    non-instanced mesh).  OBJECT / BLENDER_OBJECT: ``obj_row0..2`` are the rows of the
    object's normal matrix (inverse transpose of its 3x3 world matrix; the identity
    rows for other spaces).
``bump(strength, distance, height, height_dx, height_dy, dPdx, dPdy, normal, invert)
-> (normal)``
    ShaderNodeBump; ``invert = int(node.invert)``; ``normal`` is the node's Normal input (N
    when unlinked).  ``height_dx`` / ``height_dy`` are the Height input evaluated at
    P + dPdx and P + dPdy: the frontend evaluates the height sub-graph three times, at P
    and at the two offset positions, with every position-dependent input (Texture
    Coordinate, Geometry Position, ...) shifted.  To match Cycles use
    ``bump_offsets(Ng, dP, filter_width)``: Cycles' compact differential reconstructed
    along make_orthonormals(Ng), scaled by the node's Filter Width (default 0.1; Cycles
    reads it as a constant and ignores a link into that socket); dP is the ray footprint
    at the hit (for an orthographic camera, the pixel size in world units).  The result
    does not depend on the offsets' scale otherwise (only the finite-difference
    approximation of the gradient does).
``bump_offsets(Ng, dP, filter_width) -> (dPdx, dPdy)``
    Cycles' differential_from_compact(Ng, dP) scaled by the filter width.
``fresnel(ior, normal, I, backfacing) -> (fac)``
    ShaderNodeFresnel.
``layer_weight(blend, normal, I, backfacing) -> (fresnel, facing)``
    ShaderNodeLayerWeight.
"""

from __future__ import annotations

import numpy as np

from . import LibFunc, register
from ._util import (F32, batch_size, const_int, cross3, dot3, errstate, len3, normalize,
                    out_scal, out_vec, safe_normalize, saturate, scal, stack3, vec)

NORMAL_MAP_SPACES: dict[str, int] = {"TANGENT": 0, "OBJECT": 1, "WORLD": 2,
                                     "BLENDER_OBJECT": 3, "BLENDER_WORLD": 4}


# ---------------------------------------------------------------------------- helpers
def _safe_sqrt(x):
    return np.sqrt(np.fmax(x, F32(0)))


def ensure_valid_reflection_np(Ng, I, N):
    """numpy definition of ``ensure_valid_reflection``."""
    Ng, I, N = vec(Ng), vec(I), vec(N)
    n = batch_size(Ng, I, N)
    Ng, I, N = (np.broadcast_to(x, (n, 3)) for x in (Ng, I, N))
    with errstate():
        R = (F32(2) * dot3(N, I))[:, None] * N - I
        Iz = dot3(I, Ng)
        threshold = np.fmin(F32(0.9) * Iz, F32(0.01))
        ok = dot3(Ng, R) >= threshold
        X0 = N - dot3(N, Ng)[:, None] * Ng
        lx = len3(X0)
        X = np.where((lx != 0)[:, None], X0 / np.where(lx != 0, lx, F32(1))[:, None], N)
        Ix = dot3(I, X)
        a = Ix * Ix + Iz * Iz
        b = F32(2) * (a + Iz * threshold)
        c = (threshold + Iz) * (threshold + Iz)
        root = _safe_sqrt(b * b - F32(4) * a * c)
        Nz2 = np.where(Ix < 0, F32(0.25) * (b + root) / a, F32(0.25) * (b - root) / a)
        Nx = _safe_sqrt(F32(1) - Nz2)
        Nz = _safe_sqrt(Nz2)
        fixed = Nx[:, None] * X + Nz[:, None] * Ng
    return (out_vec(np.where(ok[:, None], N, fixed), n),)


_GLSL_VALID = """
vec3 ls_ensure_valid_reflection(vec3 Ng, vec3 I, vec3 N) {
  vec3 R = 2.0 * ls_dot(N, I) * N - I;
  float Iz = ls_dot(I, Ng);
  float threshold = min(0.9 * Iz, 0.01);
  if (ls_dot(Ng, R) >= threshold) return N;
  vec3 X0 = N - ls_dot(N, Ng) * Ng;
  float lx = ls_len(X0);
  vec3 X = (lx != 0.0) ? X0 / lx : N;
  float Ix = ls_dot(I, X);
  float a = Ix * Ix + Iz * Iz;
  float b = 2.0 * (a + Iz * threshold);
  float c = (threshold + Iz) * (threshold + Iz);
  float root = sqrt(max(b * b - 4.0 * a * c, 0.0));
  float Nz2 = (Ix < 0.0) ? 0.25 * (b + root) / a : 0.25 * (b - root) / a;
  float Nx = sqrt(max(1.0 - Nz2, 0.0));
  float Nz = sqrt(max(Nz2, 0.0));
  return Nx * X + Nz * Ng;
}
void ensure_valid_reflection(in vec3 Ng, in vec3 I, in vec3 N, out vec3 result) {
  result = ls_ensure_valid_reflection(Ng, I, N);
}
"""

register(LibFunc(
    name="ensure_valid_reflection",
    params=(("Ng", "vec3"), ("I", "vec3"), ("N", "vec3")),
    outputs=(("N", "vec3"),),
    numpy=ensure_valid_reflection_np,
    glsl=_GLSL_VALID,
    glsl_deps=("math",),
    doc="Cycles' ensure_valid_specular_reflection(Ng, wi, N).",
    ranges=(("Ng", -1.0, 1.0), ("I", -1.0, 1.0), ("N", -1.0, 1.0)),
))


# ---------------------------------------------------------------------------- normal map
def normal_map_np(color, strength, tangent, tangent_sign, normal, N, backfacing,
                  obj_row0, obj_row1, obj_row2, space):
    """numpy definition of ``normal_map``."""
    c, st, T, sg, nrm = vec(color), scal(strength), vec(tangent), scal(tangent_sign), vec(normal)
    N, bf = vec(N), scal(backfacing)
    r0, r1, r2 = vec(obj_row0), vec(obj_row1), vec(obj_row2)
    n = batch_size(c, st, T, sg, nrm, N, bf, r0, r1, r2)
    c, T, nrm, N, r0, r1, r2 = (np.broadcast_to(x, (n, 3)) for x in (
        c, T, nrm, N, r0, r1, r2))
    st, sg, bf = (np.broadcast_to(x, (n,)) for x in (st, sg, bf))
    sp = const_int(space, "space")
    back = (bf != 0)[:, None]
    with errstate():
        c = F32(2) * (c - F32(0.5))
        if sp == NORMAL_MAP_SPACES["TANGENT"]:
            cx, cy = c[:, 0] * st, c[:, 1] * st
            cz = F32(1) + saturate(st) * (c[:, 2] - F32(1))
            B = sg[:, None] * cross3(nrm, T)
            out = safe_normalize(cx[:, None] * T + cy[:, None] * B + cz[:, None] * nrm)
            out = np.where(back, -out, out)
        else:
            if sp in (NORMAL_MAP_SPACES["BLENDER_OBJECT"], NORMAL_MAP_SPACES["BLENDER_WORLD"]):
                c = stack3(c[:, 0], -c[:, 1], -c[:, 2])
            if sp in (NORMAL_MAP_SPACES["OBJECT"], NORMAL_MAP_SPACES["BLENDER_OBJECT"]):
                out = normalize(stack3(dot3(r0, c), dot3(r1, c), dot3(r2, c)))
            else:
                out = safe_normalize(c)
            out = np.where(back, -out, out)
            s = np.fmax(st, F32(0))[:, None]
            mixed = safe_normalize(N + (out - N) * s)
            out = np.where((st != 1)[:, None], mixed, out)
        # Cycles 5.0 returns the map's normal as is (measured: no reflection fix here),
        # N if it degenerates to zero.
        out = np.where(np.all(out == 0, axis=1)[:, None], N, out)
    return (out_vec(out, n),)


register(LibFunc(
    name="normal_map",
    params=(("color", "color"), ("strength", "float"), ("tangent", "vec3"),
            ("tangent_sign", "float"), ("normal", "vec3"), ("N", "vec3"),
            ("backfacing", "float"), ("obj_row0", "vec3"), ("obj_row1", "vec3"),
            ("obj_row2", "vec3"), ("space", "int")),
    outputs=(("normal", "vec3"),),
    numpy=normal_map_np,
    glsl="""
void normal_map(in vec3 color, in float strength, in vec3 tangent, in float tangent_sign,
                in vec3 normal, in vec3 N, in float backfacing,
                in vec3 obj_row0, in vec3 obj_row1, in vec3 obj_row2, in int space,
                out vec3 result) {
  vec3 c = 2.0 * (color - 0.5);
  vec3 n;
  if (space == 0) {
    c.x *= strength;
    c.y *= strength;
    c.z = 1.0 + clamp(strength, 0.0, 1.0) * (c.z - 1.0);
    vec3 B = tangent_sign * cross(normal, tangent);
    n = ls_safe_normalize(c.x * tangent + c.y * B + c.z * normal);
    if (backfacing != 0.0) n = -n;
  } else {
    if (space == 3 || space == 4) c = vec3(c.x, -c.y, -c.z);
    if (space == 1 || space == 3) {
      vec3 t = vec3(ls_dot(obj_row0, c), ls_dot(obj_row1, c), ls_dot(obj_row2, c));
      n = t / ls_len(t);
    } else {
      n = ls_safe_normalize(c);
    }
    if (backfacing != 0.0) n = -n;
    if (strength != 1.0) n = ls_safe_normalize(N + (n - N) * max(strength, 0.0));
  }
  result = (n == vec3(0.0)) ? N : n;
}
""",
    glsl_deps=("math",),
    doc="ShaderNodeNormalMap: space = NORMAL_MAP_SPACES[node.space]; see module doc.",
    settings=(("space", tuple(NORMAL_MAP_SPACES.values())),),
    ranges=(("color", 0.0, 1.0), ("strength", 0.0, 2.0), ("tangent_sign", -1.0, 1.0),
            ("N", -1.0, 1.0), ("backfacing", 0.0, 1.0), ("tangent", -1.0, 1.0),
            ("normal", -1.0, 1.0)),
))


# ---------------------------------------------------------------------------- bump
def _signf(x):
    return np.where(x < 0, F32(-1), F32(1))


def bump_np(strength, distance, height, height_dx, height_dy, dPdx, dPdy, normal, invert):
    """numpy definition of ``bump`` (svm_node_set_bump)."""
    st, dist, hc, hx, hy = (scal(x) for x in (strength, distance, height, height_dx, height_dy))
    dx, dy, nin = (vec(x) for x in (dPdx, dPdy, normal))
    n = batch_size(st, dist, hc, hx, hy, dx, dy, nin)
    dx, dy, nin = (np.broadcast_to(x, (n, 3)) for x in (dx, dy, nin))
    with errstate():
        Rx = cross3(dy, nin)
        Ry = cross3(nin, dx)
        det = dot3(dx, Rx)
        surfgrad = (hx - hc)[:, None] * Rx + (hy - hc)[:, None] * Ry
        absdet = np.abs(det)
        if const_int(invert, "invert"):
            dist = -dist
        s = np.fmax(st, F32(0))
        out = safe_normalize(absdet[:, None] * nin
                             - (dist * _signf(det))[:, None] * surfgrad)
        zero = np.all(out == 0, axis=1)[:, None]
        mixed = normalize(s[:, None] * out + (F32(1) - s)[:, None] * nin)
        # No reflection fix-up in Cycles 5.0's bump (measured).
        out = np.where(zero, nin, mixed)
    return (out_vec(out, n),)


register(LibFunc(
    name="bump",
    params=(("strength", "float"), ("distance", "float"), ("height", "float"),
            ("height_dx", "float"), ("height_dy", "float"), ("dPdx", "vec3"), ("dPdy", "vec3"),
            ("normal", "vec3"), ("invert", "int")),
    outputs=(("normal", "vec3"),),
    numpy=bump_np,
    glsl="""
void bump(in float strength, in float distance, in float height, in float height_dx,
          in float height_dy, in vec3 dPdx, in vec3 dPdy, in vec3 normal, in int invert,
          out vec3 result) {
  vec3 Rx = cross(dPdy, normal);
  vec3 Ry = cross(normal, dPdx);
  float det = ls_dot(dPdx, Rx);
  vec3 surfgrad = (height_dx - height) * Rx + (height_dy - height) * Ry;
  float absdet = abs(det);
  if (invert != 0) distance = -distance;
  float s = max(strength, 0.0);
  vec3 n = ls_safe_normalize(absdet * normal - distance * ((det < 0.0) ? -1.0 : 1.0) * surfgrad);
  if (n == vec3(0.0)) n = normal;
  else { vec3 m = s * n + (1.0 - s) * normal; n = m / ls_len(m); }
  result = n;
}
""",
    glsl_deps=("math",),
    doc="ShaderNodeBump: invert = node.invert; height_dx/dy at P + dPdx / P + dPdy.",
    settings=(("invert", (0, 1)),),
    ranges=(("strength", 0.0, 1.5), ("distance", -1.0, 1.0), ("height", -1.0, 1.0),
            ("height_dx", -1.0, 1.0), ("height_dy", -1.0, 1.0), ("dPdx", -1.0, 1.0),
            ("dPdy", -1.0, 1.0), ("normal", -1.0, 1.0)),
))


def make_orthonormals(N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cycles' make_orthonormals(N) -> (a, b)."""
    x, y, z = N[:, 0], N[:, 1], N[:, 2]
    same = (x == y) & (x == z)
    a = np.where(same[:, None], stack3(z - y, x + z, -y - x), stack3(z - y, x - z, y - x))
    a = normalize(a)
    return a, cross3(N, a)


def bump_offsets_np(Ng, dP, filter_width):
    """numpy definition of ``bump_offsets``: differential_from_compact(Ng, dP) * width."""
    Ng, dP, w = vec(Ng), scal(dP), scal(filter_width)
    n = batch_size(Ng, dP, w)
    Ng = np.broadcast_to(Ng, (n, 3))
    a, b = make_orthonormals(Ng)
    k = (np.broadcast_to(dP, (n,)) * np.broadcast_to(w, (n,)))[:, None]
    return out_vec(a * k, n), out_vec(b * k, n)


register(LibFunc(
    name="bump_offsets",
    params=(("Ng", "vec3"), ("dP", "float"), ("filter_width", "float")),
    outputs=(("dPdx", "vec3"), ("dPdy", "vec3")),
    numpy=bump_offsets_np,
    glsl="""
void bump_offsets(in vec3 Ng, in float dP, in float filter_width, out vec3 dPdx, out vec3 dPdy) {
  vec3 a = (Ng.x != Ng.y || Ng.x != Ng.z) ? vec3(Ng.z - Ng.y, Ng.x - Ng.z, Ng.y - Ng.x)
                                          : vec3(Ng.z - Ng.y, Ng.x + Ng.z, -Ng.y - Ng.x);
  a = a / ls_len(a);
  vec3 b = cross(Ng, a);
  dPdx = a * (dP * filter_width);
  dPdy = b * (dP * filter_width);
}
""",
    glsl_deps=("math",),
    doc="Offsets at which the frontend evaluates the Bump node's height (Cycles' "
        "differential_from_compact(Ng, dP) * Filter Width).",
    ranges=(("Ng", -1.0, 1.0), ("dP", 0.0, 1.0), ("filter_width", 0.0, 1.0)),
))


# ---------------------------------------------------------------------------- fresnel
def fresnel_dielectric_cos(cosi: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Cycles' fresnel_dielectric_cos (unpolarised dielectric Fresnel reflectance)."""
    c = np.abs(cosi)
    g = eta * eta - F32(1) + c * c
    with errstate():
        gs = np.sqrt(np.fmax(g, F32(0)))
        A = (gs - c) / (gs + c)
        B = (c * (gs + c) - F32(1)) / (c * (gs - c) + F32(1))
        r = F32(0.5) * A * A * (F32(1) + B * B)
    return np.where(g > 0, r, F32(1)).astype(np.float32)


_GLSL_FRESNEL = """
float ls_fresnel_dielectric_cos(float cosi, float eta) {
  float c = abs(cosi);
  float g = eta * eta - 1.0 + c * c;
  if (g > 0.0) {
    g = sqrt(g);
    float A = (g - c) / (g + c);
    float B = (c * (g + c) - 1.0) / (c * (g - c) + 1.0);
    return 0.5 * A * A * (1.0 + B * B);
  }
  return 1.0;
}
void fresnel(in float ior, in vec3 normal, in vec3 I, in float backfacing, out float fac) {
  float eta = max(ior, 1e-5);
  eta = (backfacing != 0.0) ? 1.0 / eta : eta;
  fac = ls_fresnel_dielectric_cos(ls_dot(I, normal), eta);
}
"""


def fresnel_np(ior, normal, I, backfacing):
    """numpy definition of ``fresnel``."""
    ior, nrm, I, bf = scal(ior), vec(normal), vec(I), scal(backfacing)
    n = batch_size(ior, nrm, I, bf)
    eta = np.fmax(ior, F32(1e-5))
    eta = np.where(bf != 0, F32(1) / eta, eta)
    return (out_scal(fresnel_dielectric_cos(dot3(np.broadcast_to(I, (n, 3)),
                                                 np.broadcast_to(nrm, (n, 3))), eta), n),)


register(LibFunc(
    name="fresnel",
    params=(("ior", "float"), ("normal", "vec3"), ("I", "vec3"), ("backfacing", "float")),
    outputs=(("fac", "float"),),
    numpy=fresnel_np,
    glsl=_GLSL_FRESNEL,
    glsl_deps=("math",),
    doc="ShaderNodeFresnel (IOR, Normal; N when unlinked).",
    ranges=(("ior", 0.5, 3.0), ("normal", -1.0, 1.0), ("I", -1.0, 1.0), ("backfacing", 0.0, 1.0)),
))


def layer_weight_np(blend, normal, I, backfacing):
    """numpy definition of ``layer_weight``."""
    bl, nrm, I, bf = scal(blend), vec(normal), vec(I), scal(backfacing)
    n = batch_size(bl, nrm, I, bf)
    bl = np.broadcast_to(bl, (n,))
    cosi = dot3(np.broadcast_to(I, (n, 3)), np.broadcast_to(nrm, (n, 3)))
    eta = np.fmax(F32(1) - bl, F32(1e-5))
    eta = np.where(bf != 0, eta, F32(1) / eta)
    fres = fresnel_dielectric_cos(cosi, eta)
    f = np.abs(cosi)
    with errstate():
        b = np.clip(bl, F32(0), F32(1) - F32(1e-5))
        b = np.where(b < F32(0.5), F32(2) * b, F32(0.5) / (F32(1) - b))
        fp = np.power(f, b)
    facing = F32(1) - np.where(bl != F32(0.5), fp, f)
    return out_scal(fres, n), out_scal(facing, n)


register(LibFunc(
    name="layer_weight",
    params=(("blend", "float"), ("normal", "vec3"), ("I", "vec3"), ("backfacing", "float")),
    outputs=(("fresnel", "float"), ("facing", "float")),
    numpy=layer_weight_np,
    glsl="""
void layer_weight(in float blend, in vec3 normal, in vec3 I, in float backfacing,
                  out float fresnel_out, out float facing) {
  float cosi = ls_dot(I, normal);
  float eta = max(1.0 - blend, 1e-5);
  eta = (backfacing != 0.0) ? eta : 1.0 / eta;
  fresnel_out = ls_fresnel_dielectric_cos(cosi, eta);
  float f = abs(cosi);
  if (blend != 0.5) {
    float b = clamp(blend, 0.0, 1.0 - 1e-5);
    b = (b < 0.5) ? 2.0 * b : 0.5 / (1.0 - b);
    f = (f == 0.0) ? ((b == 0.0) ? 1.0 : 0.0) : pow(f, b);
  }
  facing = 1.0 - f;
}
""",
    glsl_deps=("fresnel",),
    doc="ShaderNodeLayerWeight (Blend, Normal; N when unlinked).",
    ranges=(("blend", 0.0, 1.0), ("normal", -1.0, 1.0), ("I", -1.0, 1.0),
            ("backfacing", 0.0, 1.0)),
))
