// BVH traversal of shadow rays, term by term as the numpy tracer (bake/bvh.py)
// computes it: included by shadow_rays.glsl and shadow_light.glsl.
#define INF uintBitsToFloat(0x7f800000u)
struct BvhNode { vec3 bmin; int miss; vec3 bmax; int leaf; };
struct Tri { vec3 v0; int object_id; vec3 e1; float pad1; vec3 e2; float pad2; };
layout(std430, binding = 0) readonly buffer Nodes { BvhNode nodes[]; };
layout(std430, binding = 1) readonly buffer Tris { Tri tris[]; };
layout(std430, binding = 2) readonly buffer Blockers { uint blockers[]; };
uniform int u_nodes;
uniform int u_use_blockers;
uniform float u_tmin;

// Moller-Trumbore, double-sided: numpy's _intersect term by term (cross products as
// np.cross, 3-term sums as ((a + b) + c), u and v and t scaled by 1 / det).
bool hit_triangle(vec3 o, vec3 d, Tri tr, float tmax) {
    vec3 e1 = tr.e1;
    vec3 e2 = tr.e2;
    precise vec3 p = vec3(d.y * e2.z - d.z * e2.y, d.z * e2.x - d.x * e2.z,
                          d.x * e2.y - d.y * e2.x);
    precise vec3 m = e1 * p;
    precise float det = (m.x + m.y) + m.z;
    if (!(abs(det) > ${eps})) return false;
    precise float inv = 1.0 / det;
    precise vec3 s = o - tr.v0;
    precise vec3 sp = s * p;
    precise float u = ((sp.x + sp.y) + sp.z) * inv;
    precise vec3 q = vec3(s.y * e1.z - s.z * e1.y, s.z * e1.x - s.x * e1.z,
                          s.x * e1.y - s.y * e1.x);
    precise vec3 dq = d * q;
    precise float v = ((dq.x + dq.y) + dq.z) * inv;
    precise vec3 eq = e2 * q;
    precise float t = ((eq.x + eq.y) + eq.z) * inv;
    precise float uv = u + v;
    return u >= 0.0 && v >= 0.0 && uv <= 1.0 && t > u_tmin && t < tmax;
}

// numpy's slab test of node nd (its ok for one ray).
bool hit_node(BvhNode nd, vec3 o, vec3 inv, bvec3 dz, float tmax) {
    precise vec3 dlo = nd.bmin - o;
    precise vec3 dhi = nd.bmax - o;
    precise vec3 lo = dlo * inv;
    precise vec3 hi = dhi * inv;
    // numpy's 0 * inf is NaN, then replaced: -inf in lo, +inf in hi.  Chosen explicitly
    // rather than relying on NaN arithmetic in the shader compiler.
    bvec3 nlo = bvec3(dz.x && dlo.x == 0.0, dz.y && dlo.y == 0.0, dz.z && dlo.z == 0.0);
    bvec3 nhi = bvec3(dz.x && dhi.x == 0.0, dz.y && dhi.y == 0.0, dz.z && dhi.z == 0.0);
    lo = vec3(nlo.x ? -INF : lo.x, nlo.y ? -INF : lo.y, nlo.z ? -INF : lo.z);
    hi = vec3(nhi.x ? INF : hi.x, nhi.y ? INF : hi.y, nhi.z ? INF : hi.z);
    vec3 a = min(lo, hi);
    vec3 b = max(lo, hi);
    float tn = max(max(a.x, a.y), a.z);
    float tf = min(min(b.x, b.y), b.z);
    return tf >= max(tn, u_tmin) && tn <= tmax;
}

// Any hit with u_tmin < t < tmax (numpy's occluded for one ray).  Nodes are stored in
// depth-first order with a miss link (the node after their subtree), so the walk needs
// no stack: a node that passes its slab test continues with its first child (the next
// node) or, for a leaf, its triangles then its miss link; one that fails jumps to its
// miss link.  A node is tested iff its parent passed, as in numpy, and an any-hit
// answer does not depend on the order.  (Measured 4 % faster on llvmpipe than a
// per-invocation stack: the demo's rays visit ~37 nodes and ~7 triangles each.)
bool occluded_ray(vec3 o, vec3 d, float tmax) {
    if (u_nodes == 0) return false;
    bvec3 dz = equal(d, vec3(0.0));
    // numpy: 1 / d where d != 0, else +inf.
    precise vec3 inv = vec3(dz.x ? INF : 1.0 / d.x, dz.y ? INF : 1.0 / d.y,
                            dz.z ? INF : 1.0 / d.z);
    int ni = 0;
    while (ni >= 0) {
        BvhNode nd = nodes[ni];
        if (!hit_node(nd, o, inv, dz, tmax)) {
            ni = nd.miss;
            continue;
        }
        if (nd.leaf < 0) {
            ++ni;  // the first child
            continue;
        }
        int first = nd.leaf >> ${leaf_bits};
        int count = nd.leaf & ${leaf_mask};
        for (int k = 0; k < count; ++k) {
            Tri tr = tris[first + k];
            if (u_use_blockers != 0 && blockers[tr.object_id] == 0u) continue;
            if (hit_triangle(o, d, tr, tmax)) return true;  // any hit: done
        }
        ni = nd.miss;
    }
    return false;
}
