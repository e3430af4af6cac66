#version 430
layout(local_size_x = ${local_size}) in;
#define KIND ${kind}
// ShadowMaps.visibility: one light type's samples looked up in its map; KIND (the
// map's projection) is a constant so that the compiler drops the others.
layout(std430, binding = 0) readonly buffer Light { float light_data[]; };
layout(std430, binding = 1) readonly buffer Points { float p_data[]; };
layout(std430, binding = 2) readonly buffer Normals { float ng_data[]; };
layout(std430, binding = 3) readonly buffer Index { uint idx_data[]; };
layout(std430, binding = 4) readonly buffer Receivers { uint receivers[]; };
layout(std430, binding = 5) writeonly buffer Visibility { float vis[]; };
uniform sampler2D u_map;
uniform uint u_total;
uniform uint u_first;
uniform int u_samples;
uniform int u_use_index;
uniform int u_use_receivers;
uniform vec3 u_origin;
uniform mat3 u_basis;
uniform mat3 u_rot[6];
uniform int u_slot[6];
uniform int u_res;
uniform float u_near;
uniform float u_tan_half;
uniform vec2 u_half;
uniform vec3 u_axis;  // sun: toward the sun
uniform int u_taps;
uniform float u_stratum;
uniform int u_max_steps;
uniform float u_march_gap;
uniform float u_normal_offset;
uniform float u_depth_bias;
uniform float u_slope_bias;
uniform float u_max_slope;
${light_function}
// Project X into the map: atlas texel, X's distance as the map measures it, and the
// world size of a texel there.  False outside the map (nothing there casts).
bool project(vec3 X, out ivec2 texel, out float dist, out float tw) {
    vec3 v = X - u_origin;
    int f = 5;
    if (KIND == ${cube}) {
        vec3 l = u_basis * v;
        vec3 a = abs(l);
        int ax = (a.x >= a.y && a.x >= a.z) ? 0 : (a.y >= a.z ? 1 : 2);
        f = 2 * ax + (l[ax] < 0.0 ? 1 : 0);
    }
    int slot = u_slot[f];
    if (slot < 0) return false;
    vec3 e = u_rot[f] * v;
    float fwd = -e.z;
    vec2 ndc;
    if (KIND == ${ortho}) {
        if (fwd < 0.0) return false;  // above every caster
        ndc = e.xy / u_half;
        dist = fwd;
        tw = 2.0 * max(u_half.x, u_half.y) / float(u_res);
    } else {
        if (fwd <= u_near) return false;
        ndc = e.xy / (fwd * u_tan_half);
        dist = length(e);
        tw = 2.0 * u_tan_half * dist / float(u_res);
    }
    if (abs(ndc.x) > 1.0 || abs(ndc.y) > 1.0) return false;
    ivec2 t = clamp(ivec2(floor((ndc * 0.5 + 0.5) * float(u_res))), ivec2(0),
                    ivec2(u_res - 1));
    texel = t + ivec2(slot % 3, slot / 3) * u_res;
    return true;
}

float bias(float tw, float slope) { return tw * (u_depth_bias + u_slope_bias * slope); }

// What the map says about one point of a ray: its distance, the stored distance at its
// texel and the texel's world size (outside the map: nothing there, never behind).
struct Probe { float d; float stored; float tw; };

Probe probe(vec3 X) {
    ivec2 t;
    Probe p;
    if (!project(X, t, p.d, p.tw)) {
        p.d = 0.0;
        p.stored = ${far};
        p.tw = 0.0;
    } else {
        p.stored = texelFetch(u_map, t, 0).r;
    }
    return p;
}

// The biased test: farther from the light than the stored surface (constant +
// slope-scaled bias, the receiver's slope).
bool is_behind(Probe p, float slope) { return p.d - p.stored > bias(p.tw, slope); }

// The ray Po + (Q - Po) f is behind the map at fb and in front at ff.  Between them it
// leaves the shadow the map's surfaces cast from the centre either through a surface
// (it is blocked) or through a silhouette wall (it passes beside the caster).  Bisect
// to the transition and tell them apart by continuity: at a surface the point just
// behind is within the bracket's depth change (plus bias) of the stored distance; at
// a wall it lies far behind the caster whose silhouette it passes.
bool surface_between(vec3 Po, vec3 B, float fb, float ff, float slope) {
    Probe pb = probe(Po + B * fb);
    Probe pf = probe(Po + B * ff);
    for (int k = 0; k < ${bisect}; ++k) {
        float fm = 0.5 * (fb + ff);
        Probe pm = probe(Po + B * fm);
        if (is_behind(pm, slope)) { fb = fm; pb = pm; } else { ff = fm; pf = pm; }
    }
    float tol = abs(pb.d - pf.d) + bias(pb.tw, slope) + ${wall} * pb.tw;
    return pb.d - pb.stored <= tol;
}

// Where the segment Po + B f, f in [0, 1], first reaches distance r from the light's
// centre (the smaller root of |A + B f|^2 = r^2); -1 when it does not.
float crossing_local(vec3 Po, vec3 B, float r) {
    vec3 A = Po - u_origin;
    float a = dot(B, B);
    float b = dot(A, B);
    float c = dot(A, A) - r * r;
    float disc = b * b - a * c;
    if (a <= 0.0 || disc < 0.0) return -1.0;
    float f = (-b - sqrt(disc)) / a;
    return (f >= 0.0 && f <= 1.0) ? f : -1.0;
}

float crossing(vec3 Po, vec3 B, float r, float d0, bool ortho) {
    if (ortho) return (r >= 0.0 && r <= d0) ? (d0 - r) / d0 : -1.0;
    return crossing_local(Po, B, r);
}

// One ray from the (offset) shading point Po toward a light point: 1 lit, 0 blocked.
// Hard lights: the classical test at Po.  Soft lights: the ray is marched (points
// about one texel apart as the map sees them, at most u_max_steps) and blocked where
// it passes out of the map's shadow through a surface (surface_between).  A march
// point whose texel shows a surface between Po and the light names a depth the ray
// crosses: the ray is also probed just behind and just in front of that depth, which
// finds thin casters (a plane has no inside) that the march points step over.
float ray(vec3 Po, vec3 L, float dist, float slope) {
    Probe p0 = probe(Po);
    bool b0 = is_behind(p0, slope);
    if (u_max_steps <= 0) return b0 ? 0.0 : 1.0;
    if (p0.tw <= 0.0) return 1.0;  // outside the map: nothing casts there
    bool ortho = KIND == ${ortho};
    float d0 = p0.d;
    vec3 B;
    float t_end = 0.0;
    int steps;
    if (ortho) {
        float up = dot(L, u_axis);
        if (up <= 0.0) return b0 ? 0.0 : 1.0;
        float s_end = d0 / up;  // to the top plane, above every caster
        B = L * s_end;
        float side = s_end * sqrt(max(1.0 - up * up, 0.0));
        steps = min(int(ceil(side / p0.tw)), u_max_steps);
    } else {
        // Stop march_gap short of the light point; steps uniform in t = f / (1 - f)
        // (f: fraction of the way), about uniform in angle from the centre.
        float len = (isinf(dist) || dist > 1e29) ? 0.0 : dist;
        if (len <= u_march_gap) return b0 ? 0.0 : 1.0;
        B = L * len;
        float f_end = 1.0 - u_march_gap / len;
        vec3 e = Po + B * f_end - u_origin;
        float el = length(e);
        float ang = el > 0.0 ? acos(clamp(dot(normalize(Po - u_origin), e / el), -1.0, 1.0))
                             : 3.0;
        t_end = f_end / (1.0 - f_end);
        steps = min(int(ceil(ang / (2.0 * u_tan_half / float(u_res)))), u_max_steps);
    }
    steps = max(steps, 1);
    // Local lights: two merged sequences, uniform in t (map coverage, dense near the
    // light) and uniform in f (depth coverage, dense near the receiver), half each.
    int na = ortho ? steps : max(steps / 2, 1);
    int nb = ortho ? 0 : max(steps - na, 1);
    float f_end_b = ortho ? 1.0 : t_end / (1.0 + t_end);
    int ia = 1;
    int ib = 1;
    float f_prev = 0.0;
    bool b_prev = b0;
    float d_prev = d0;
    for (int m = 1; m <= na + nb; ++m) {
        float fa = 2.0;
        if (ia <= na) {
            if (ortho) {
                fa = float(ia) / float(na);
            } else {
                float tm = t_end * float(ia) / float(na);
                fa = tm / (1.0 + tm);
            }
        }
        float fb = ib <= nb ? f_end_b * float(ib) / float(nb + 1) : 2.0;
        float f;
        if (fa <= fb) { f = fa; ++ia; } else { f = fb; ++ib; }
        Probe p = probe(Po + B * f);
        bool b = is_behind(p, slope);
        if (b_prev && !b && surface_between(Po, B, f_prev, f, slope)) return 0.0;
        // The ray stepped over the depth of the surface this texel shows: probe it.
        if (!b && p.stored > p.d && p.stored < d_prev - bias(p0.tw, slope)) {
            float eps = 2.0 * bias(p.tw, slope) + p.tw;
            float fb = crossing(Po, B, p.stored + eps, d0, ortho);
            float ff = crossing(Po, B, max(p.stored - eps, 0.0), d0, ortho);
            if (fb >= 0.0 && ff > fb && is_behind(probe(Po + B * fb), slope)
                    && !is_behind(probe(Po + B * ff), slope)
                    && surface_between(Po, B, fb, ff, slope)) return 0.0;
        }
        f_prev = f;
        b_prev = b;
        d_prev = p.tw > 0.0 ? p.d : d_prev;
    }
    // Still behind at the march's end (near the light): blocked.
    return b_prev ? 0.0 : 1.0;
}

void main() {
    uint g = u_first + gl_GlobalInvocationID.x;
    if (g >= u_total) return;
    uint i = g / uint(u_samples);  // point-major: (n, samples) as the session stores it
    int j = int(g - i * uint(u_samples));
    uint p = u_use_index != 0 ? idx_data[i] : i;
    float v = 0.0;
    if (u_use_receivers == 0 || receivers[p] != 0u) {
        vec3 P = vec3(p_data[3u * p], p_data[3u * p + 1u], p_data[3u * p + 2u]);
        vec3 Ng = vec3(ng_data[3u * p], ng_data[3u * p + 1u], ng_data[3u * p + 2u]);
        vec3 toward = KIND == ${ortho} ? u_axis : normalize(u_origin - P);
        float c = dot(Ng, toward);
        float side = c < 0.0 ? -1.0 : 1.0;
        float cosine = clamp(abs(c), 1e-4, 1.0);
        float sine = sqrt(max(1.0 - cosine * cosine, 0.0));
        float slope = min(sine / cosine, u_max_slope);
        ivec2 t;
        float d0, tw;
        vec3 Po = P;
        if (project(P, t, d0, tw)) Po = P + Ng * (side * u_normal_offset * tw * sine);
        // The shading kernel's sample numbers (numpy_backend.light_sample_uv).
        vec2 uj = ls_sample_u(j, p);
        ${prep_struct} lp = ${prep}(P, Ng, 0);  // what the taps share
        float acc = 0.0;
        for (int k = 0; k < u_taps; ++k) {
            vec2 u = uj;
            if (k > 0) {
                vec2 o = vec2(0.5) + float(k) * ${r2};
                o = o - floor(o) - vec2(0.5);
                u = uj + o * u_stratum;
                u = u - floor(u);
            }
            LightSample ls = ${sample}(lp, P, Ng, u);
            acc += ray(Po, ls.L, ls.distance, slope);
        }
        v = acc / float(u_taps);
    }
    vis[g] = v;
}
