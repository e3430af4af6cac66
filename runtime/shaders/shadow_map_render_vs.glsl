#version 430
// ShadowMaps: a light's map, one face at a time (the vertex stage).
in vec3 in_pos;
in float in_obj;
uniform mat3 u_rot;
uniform vec3 u_origin;
uniform int u_ortho;
uniform float u_tan_half;
uniform vec2 u_half;
uniform float u_near;
uniform float u_far;
out vec3 v_eye;
flat out int v_obj;
void main() {
    vec3 e = u_rot * (in_pos - u_origin);
    v_eye = e;
    v_obj = int(in_obj + 0.5);
    float fwd = -e.z;
    if (u_ortho != 0) {
        gl_Position = vec4(e.xy / u_half, 2.0 * fwd / u_far - 1.0, 1.0);
    } else {
        float a = (u_far + u_near) / (u_far - u_near);
        float b = 2.0 * u_far * u_near / (u_far - u_near);
        gl_Position = vec4(e.xy / u_tan_half, a * fwd - b, fwd);
    }
}
