// shade.shadow_rays in double, as numpy computes it, so that the float32 ray equals
// numpy's bit for bit given the same L: the origin lifted off the surface along the
// geometric normal facing L, moved tnear (shade.RAY_TNEAR) along the ray, and tmax just
// short of the light, shortened by the same tnear.
void shadow_ray_start(vec3 P, vec3 Ng, LightSample ls, out vec3 origin, out float tmax) {
    dvec3 Pd = dvec3(P);
    dvec3 Nd = dvec3(Ng);
    precise dvec3 nl = Nd * dvec3(ls.L);
    precise double side_dot = (nl.x + nl.y) + nl.z;
    double side = side_dot < 0.0LF ? -1.0LF : 1.0LF;
    dvec3 ap = abs(Pd);
    precise double scale = max(1.0e-5LF, 1.0e-6LF * max(max(ap.x, ap.y), ap.z));
    precise dvec3 lifted = Pd + (Nd * side) * scale;
    dvec3 al = abs(lifted);
    precise double tn = ${tnear} * max(max(al.x, al.y), al.z);
    precise dvec3 od = lifted + dvec3(ls.L) * tn;
    float dist = ls.distance;
    bool finite = (floatBitsToUint(dist) & 0x7f800000u) != 0x7f800000u;
    precise double dd = (finite ? double(dist) : 1.0e30LF) * ${shorten} - tn;
    origin = vec3(od);
    tmax = float(dd);
}
