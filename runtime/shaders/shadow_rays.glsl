#version 430
layout(local_size_x = ${local_size}) in;
// GpuShadowTracer.trace_rays: whether each ray hits a triangle (shadow_rays.py).
${traversal}
layout(std430, binding = 3) readonly buffer Origins { float origins[]; };
layout(std430, binding = 4) readonly buffer Directions { float directions[]; };
layout(std430, binding = 5) readonly buffer Tmax { float tmaxs[]; };
layout(std430, binding = 6) writeonly buffer Hits { uint hits[]; };
uniform uint u_rays;
uniform uint u_first;

void main() {
    uint r = u_first + gl_GlobalInvocationID.x;
    if (r >= u_rays) return;
    vec3 o = vec3(origins[3u * r], origins[3u * r + 1u], origins[3u * r + 2u]);
    vec3 d = vec3(directions[3u * r], directions[3u * r + 1u], directions[3u * r + 2u]);
    hits[r] = occluded_ray(o, d, tmaxs[r]) ? 1u : 0u;
}
