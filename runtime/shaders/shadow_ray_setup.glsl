#version 430
layout(local_size_x = ${local_size}) in;
// GpuShadowTracer.light_rays: the shadow rays of one light sample at the shading points,
// written out for a CPU tracer (Embree) instead of traced here. The same arithmetic as
// shadow_light.glsl, so both devices trace the same rays.
layout(std430, binding = 3) readonly buffer Light { float light_data[]; };
layout(std430, binding = 4) readonly buffer Points { float p_data[]; };
layout(std430, binding = 5) readonly buffer Normals { float ng_data[]; };
layout(std430, binding = 6) writeonly buffer Origins { float o_out[]; };
layout(std430, binding = 7) writeonly buffer Directions { float d_out[]; };
layout(std430, binding = 8) readonly buffer Index { uint index_data[]; };
layout(std430, binding = 9) writeonly buffer Tmax { float tmax_out[]; };
uniform uint u_n;
uniform uint u_first;
uniform int u_sample;        // the light sample j of every ray of this dispatch
uniform uint u_first_index;  // the bake index of point 0 (its light-sample rotation)
uniform int u_use_index;     // 1: the bake index of point i is index_data[i]
${light_function}
void main() {
    uint i = u_first + gl_GlobalInvocationID.x;
    if (i >= u_n) return;
    vec3 P = vec3(p_data[3u * i], p_data[3u * i + 1u], p_data[3u * i + 2u]);
    vec3 Ng = vec3(ng_data[3u * i], ng_data[3u * i + 1u], ng_data[3u * i + 2u]);
    uint gi = u_use_index != 0 ? index_data[i] : u_first_index + i;
    vec2 u = ls_sample_u(u_sample, gi);
    LightSample ls = ${function}(P, u, 0);
    dvec3 Pd = dvec3(P);
    dvec3 Nd = dvec3(Ng);
    precise dvec3 nl = Nd * dvec3(ls.L);
    precise double side_dot = (nl.x + nl.y) + nl.z;
    double side = side_dot < 0.0LF ? -1.0LF : 1.0LF;
    dvec3 ap = abs(Pd);
    precise double scale = max(1.0e-5LF, 1.0e-6LF * max(max(ap.x, ap.y), ap.z));
    precise dvec3 lifted = Pd + (Nd * side) * scale;
    dvec3 al = abs(lifted);
    precise double tn = ${tnear} * max(max(al.x, al.y), al.z);  // shade.RAY_TNEAR
    precise dvec3 od = lifted + dvec3(ls.L) * tn;
    float dist = ls.distance;
    bool finite = (floatBitsToUint(dist) & 0x7f800000u) != 0x7f800000u;
    precise double dd = (finite ? double(dist) : 1.0e30LF) * ${shorten} - tn;
    vec3 o = vec3(od);
    o_out[3u * i] = o.x;
    o_out[3u * i + 1u] = o.y;
    o_out[3u * i + 2u] = o.z;
    d_out[3u * i] = ls.L.x;
    d_out[3u * i + 1u] = ls.L.y;
    d_out[3u * i + 2u] = ls.L.z;
    tmax_out[i] = float(dd);
}
