#version 430
// ShadowMaps: a light's map stores distance and object id (the fragment stage).
in vec3 v_eye;
flat in int v_obj;
layout(std430, binding = 0) readonly buffer Blockers { uint blockers[]; };
uniform int u_use_blockers;
uniform int u_ortho;
uniform float u_far;
layout(location = 0) out vec2 out_map;
void main() {
    if (u_use_blockers != 0 && blockers[v_obj] == 0u) discard;  // shadow linking
    float d = u_ortho != 0 ? -v_eye.z : length(v_eye);
    out_map = vec2(d, float(v_obj));
    gl_FragDepth = clamp(d / u_far, 0.0, 1.0);  // linear: even precision with distance
}
