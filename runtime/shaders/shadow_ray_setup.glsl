#version 430
layout(local_size_x = ${local_size}) in;
// GpuLightRays.light_ray_batches: the shadow rays of u_samples light samples at the
// shading points, sample-major (ray s * u_n + i), written out for a CPU tracer (Embree)
// instead of traced here; shadow_ray_start.glsl is shadow_light.glsl's too, so both
// devices trace the same rays. A point's samples share its light's prepared part.
layout(std430, binding = 3) readonly buffer Light { float light_data[]; };
layout(std430, binding = 4) readonly buffer Points { float p_data[]; };
layout(std430, binding = 5) readonly buffer Normals { float ng_data[]; };
layout(std430, binding = 6) writeonly buffer Origins { float o_out[]; };
layout(std430, binding = 7) writeonly buffer Directions { float d_out[]; };
layout(std430, binding = 8) readonly buffer Index { uint index_data[]; };
layout(std430, binding = 9) writeonly buffer Tmax { float tmax_out[]; };
uniform uint u_n;
uniform uint u_first;
uniform int u_sample;        // the light sample of the dispatch's first rays
uniform int u_samples;       // samples per point: u_sample .. u_sample + u_samples - 1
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
    ${prep_struct} lp = ${prep}(P, Ng, 0);
    for (int k = 0; k < u_samples; ++k) {
        vec2 u = ls_sample_u(u_sample + k, gi);
        LightSample ls = ${sample}(lp, P, Ng, u);
        vec3 o;
        float tmax;
        shadow_ray_start(P, Ng, ls, o, tmax);
        uint r = uint(k) * u_n + i;
        o_out[3u * r] = o.x;
        o_out[3u * r + 1u] = o.y;
        o_out[3u * r + 2u] = o.z;
        d_out[3u * r] = ls.L.x;
        d_out[3u * r + 1u] = ls.L.y;
        d_out[3u * r + 2u] = ls.L.z;
        tmax_out[r] = tmax;
    }
}
