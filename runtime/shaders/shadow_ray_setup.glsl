#version 430
layout(local_size_x = ${local_size}) in;
// GpuShadowTracer.light_rays: the shadow rays of one light sample at the shading points,
// written out for a CPU tracer (Embree) instead of traced here; shadow_ray_start.glsl is
// shadow_light.glsl's too, so both devices trace the same rays.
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
${ray_start}
void main() {
    uint i = u_first + gl_GlobalInvocationID.x;
    if (i >= u_n) return;
    vec3 P = vec3(p_data[3u * i], p_data[3u * i + 1u], p_data[3u * i + 2u]);
    vec3 Ng = vec3(ng_data[3u * i], ng_data[3u * i + 1u], ng_data[3u * i + 2u]);
    uint gi = u_use_index != 0 ? index_data[i] : u_first_index + i;
    vec2 u = ls_sample_u(u_sample, gi);
    LightSample ls = ${function}(P, Ng, u, 0);
    vec3 o;
    float tmax;
    shadow_ray_start(P, Ng, ls, o, tmax);
    o_out[3u * i] = o.x;
    o_out[3u * i + 1u] = o.y;
    o_out[3u * i + 2u] = o.z;
    d_out[3u * i] = ls.L.x;
    d_out[3u * i + 1u] = ls.L.y;
    d_out[3u * i + 2u] = ls.L.z;
    tmax_out[i] = tmax;
}
