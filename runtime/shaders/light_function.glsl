// The light function a shadow shader inlines: the shading kernel's LightSample
// struct (backends.glsl.light_struct), its helpers and libraries, and one light type's
// sampling function, which reads its record through ls_light from light_data.
float ls_light(int k) { return light_data[k]; }
${light_struct}${helpers}${libs}
${light}
