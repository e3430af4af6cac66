#version 430
layout(local_size_x = ${local_size}) in;
// GpuShadowTracer.light_visibility: shadow rays of one light type's samples at the
// shading points, offset and shortened as the numpy tracer does (shadow_rays.py).
${traversal}
layout(std430, binding = 3) readonly buffer Light { float light_data[]; };
layout(std430, binding = 4) readonly buffer Points { float p_data[]; };
layout(std430, binding = 5) readonly buffer Normals { float ng_data[]; };
layout(std430, binding = 6) readonly buffer Receivers { uint receivers[]; };
layout(std430, binding = 7) writeonly buffer Visibility { float vis[]; };
layout(std430, binding = 8) readonly buffer Index { uint index_data[]; };
uniform uint u_n;
uniform uint u_rays;
uniform uint u_first;
uniform uint u_out_offset;
uniform int u_use_receivers;
uniform uint u_first_index;  // the bake index of point 0 (its light-sample rotation)
uniform int u_use_index;     // 1: the bake index of point i is index_data[i]
uniform uint u_first_sample; // light sample of the dispatch's first row (j counts from it)
${light_function}
${ray_start}
void main() {
    uint g = u_first + gl_GlobalInvocationID.x;
    if (g >= u_rays) return;
    uint j = g / u_n;  // sample-major: neighbouring invocations share a light sample
    uint i = g - j * u_n;
    float v = 1.0;
    if (u_use_receivers != 0 && receivers[i] == 0u) {
        v = 0.0;  // light linking: the light does not reach this point
    } else {
        vec3 P = vec3(p_data[3u * i], p_data[3u * i + 1u], p_data[3u * i + 2u]);
        vec3 Ng = vec3(ng_data[3u * i], ng_data[3u * i + 1u], ng_data[3u * i + 2u]);
        // The shading kernel's sample numbers (numpy_backend.light_sample_uv).
        uint gi = u_use_index != 0 ? index_data[i] : u_first_index + i;
        vec2 u = ls_sample_u(int(j + u_first_sample), gi);
        LightSample ls = ${function}(P, Ng, u, 0);
        vec3 o;
        float tmax;
        shadow_ray_start(P, Ng, ls, o, tmax);
        if (occluded_ray(o, ls.L, tmax)) v = 0.0;
    }
    vis[u_out_offset + g] = v;
}
