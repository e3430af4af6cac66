"""GLSL kernel assembly: one surface module and light modules as one compute shader.

:func:`build_kernel` combines a :class:`~.glsl.GlslModule` (one material's dynamic
program) with :class:`~.glsl.GlslLightModule` objects into the compute kernel (local
size :data:`LOCAL_SIZE`) that loops over lights and light samples: the visibility
reads, the Lambertian ratio estimator's sums and the glossy lobe's own directions
(multiple importance sampling, :func:`glossy_sampler_glsl`) are this module's;
:class:`GlslKernel` knows the buffer bindings and packs light records
(:meth:`GlslKernel.pack_lights`); :func:`visibility_rows` lays out the shadow buffer.

Buffers (std430 float arrays): binding 0 the cached channels, 1 the light records, 2 the
output RGB (3 floats per sample), 3 the optional shadow terms, 4 a base image (light
cache updates), 5 an index of bake samples, 6 the rows' light normals.  Channel storage
is sample-major (``ch[i * C + k]``) by default.  Measured on llvmpipe (Mesa 22.3, 2
cores, 300k samples, one point light, a light-weight shader summing C cached scalars;
median of 20 dispatches): C = 30: 26.5 ms sample-major vs 26.9 ms channel-major
(``ch[k * N + i]``); C = 78: 28.0 vs 36.6 ms; C = 198: 62 vs 75 ms.  With a
compute-heavy shader (55 scalars, 188 dynamic ops, 2 lights) both took 44 ms.  A GPU
would rather coalesce channel-major, so ``storage="channel_major"`` stays available.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Mapping, Sequence

import numpy as np

from .. import ir
from ..ir import Node
from ..nodelib import glsl_source
from ..closures import INV_PI, MIS_LIGHT_SAMPLES_PER_DIRECTION, glossy_pdf, glossy_sampler
from .glsl import (HELPERS, GlslError, GlslLightModule, GlslModule, _Emitter, _where,
                   float_literal, light_struct)
from .numpy_backend import LightInstance

LOCAL_SIZE = 256
STORAGES = ("sample_major", "channel_major")
DEFAULT_STORAGE = "sample_major"  # measured faster on llvmpipe (module doc)


@dataclass(frozen=True)
class GlslKernel:
    """A complete compute shader: one surface module and the light types it can see.

    Light records are ``[type index, samples, params...]`` padded to ``record_size``
    floats; :meth:`pack_lights` builds them from :class:`LightInstance` objects.
    """

    source: str
    surface: GlslModule
    lights: tuple[GlslLightModule, ...]
    record_size: int
    storage: str
    shadows: bool
    local_size: int = LOCAL_SIZE
    normals: bool = False  # reads the rows' light normals (binding 6): see light modules

    @property
    def lines(self) -> int:
        """Number of source lines."""
        return self.source.count("\n") + 1

    def light_index(self, light: LightInstance) -> int:
        """The type index of a light instance (matched by its light program)."""
        for k, m in enumerate(self.lights):
            if m.program == light.program:
                return k
        raise GlslError(f"light '{light.name}' has a light program this kernel lacks")

    def pack_lights(self, lights: Sequence[LightInstance]) -> np.ndarray:
        """Light records for these lights, concatenated (float32)."""
        out = np.zeros((max(len(lights), 1), self.record_size), np.float32)
        for row, light in zip(out, lights):
            k = self.light_index(light)
            row[0] = k
            row[1] = light.samples
            vals = self.lights[k].pack(light.params)
            row[2:2 + len(vals)] = vals
        return out.reshape(-1)

    def pack_channels(self, values: Mapping[str, np.ndarray], n: int) -> np.ndarray:
        """Channel values by name, packed in this kernel's storage order."""
        return self.surface.layout.pack(values, n, self.storage)


def build_kernel(surface: GlslModule, lights: Sequence[GlslLightModule], *,
                 storage: str = DEFAULT_STORAGE, shadows: bool = False,
                 local_size: int = LOCAL_SIZE) -> GlslKernel:
    """Combine a surface module and light modules into one compute shader."""
    if storage not in STORAGES:
        raise GlslError(f"storage must be one of {STORAGES}")
    record = 2 + max([m.size for m in lights] + [0])
    record = (record + 3) // 4 * 4
    nch = max(surface.layout.scalars, 1)
    ch_index = "k * int(u_n) + int(i)" if storage == "channel_major" else f"int(i) * {nch} + k"
    libs = sorted(set(surface.lib_funcs).union(*[m.lib_funcs for m in lights]))
    dispatch = []
    for k, m in enumerate(lights):
        kw = "if" if k == 0 else "else if"
        # The light's prepared part is made at its first sample not in full shadow.
        dispatch.append(f"                {kw} (type == {k}) {{\n"
                        f"                    if (!prepped) {{ lp{k} = {m.prep_function}(P, Ng, "
                        f"base + 2); prepped = true; }}\n"
                        f"                    ls = {m.sample_function}(lp{k}, P, Ng, u);\n"
                        f"                }}")
    preps = "".join(f"        {m.prep_struct} lp{k};\n" for k, m in enumerate(lights))
    # The lights' normal per row, as the channels (binding 6), only when one reads it.
    normals = any(m.reads_normal for m in lights)
    normal_decl = ("layout(std430, binding = 6) readonly buffer LightNormals "
                   "{ float ln_data[]; };\n" if normals else "")
    normal_read = ("vec3(ln_data[3u * i], ln_data[3u * i + 1u], ln_data[3u * i + 2u])"
                   if normals else "vec3(0.0)")
    # Visibility is stored per light sample: row (u_vis_first + samples of the lights
    # before this one + j), one value per shading sample; or, when u_vis_row_size > 0,
    # per shading sample: row u_vis_row0 + i holds its light samples' values (a
    # runtime's array uploaded as it is, without a transpose).
    vis = ("shadow_data[u_vis_row_size != 0u ? (u_vis_row0 + i) * u_vis_row_size + "
           "uint(vrow + j) : uint((vrow + j) * int(u_vis_stride) + int(i))]"
           if shadows else "1.0")
    shadow_decl = ("layout(std430, binding = 3) readonly buffer Shadow { float shadow_data[]; };\n"
                   if shadows else "")
    s = surface
    loop = _light_loop(s, lights, dispatch, preps, vis, record)
    src = f"""#version 430
layout(local_size_x = {local_size}) in;
layout(std430, binding = 0) readonly buffer Channels {{ float ch_data[]; }};
layout(std430, binding = 1) readonly buffer Lights {{ float light_data[]; }};
layout(std430, binding = 2) writeonly buffer Output {{ float out_rgb[]; }};
{shadow_decl}{normal_decl}layout(std430, binding = 4) readonly buffer Base {{ float base_rgb[]; }};
layout(std430, binding = 5) readonly buffer Index {{ uint index_data[]; }};
uniform uint u_n;
uniform uint u_first_row;   // rows below it are not this dispatch's (0: all of 0..u_n)
uniform uint u_out_offset;  // output (and base) sample of row 0
uniform uint u_first_index;  // the bake index of this dispatch's first shading sample
uniform int u_use_index;     // 1: the bake index of sample i is index_data[i] instead
uniform int u_light_first;
uniform int u_light_count;
uniform int u_vis_first;
uniform uint u_vis_stride;  // shading samples per row of the shadow buffer
uniform uint u_vis_row_size;  // 0, or light samples per row of a per-sample buffer
uniform uint u_vis_row0;      // that buffer's row of this dispatch's row 0
uniform int u_emission;
uniform int u_use_base;     // out = base + u_scale * shading (light cache updates)
uniform float u_scale;
float ls_ch(uint i, int k) {{ return ch_data[{ch_index}]; }}
float ls_light(int k) {{ return light_data[k]; }}
{light_struct()}{HELPERS}{glsl_source(libs) if libs else ''}
{''.join(m.source for m in lights)}
{glossy_sampler_glsl() if s.glossy and any(m.mis for m in lights) else ''}
{s.source}
void main() {{
    uint i = gl_GlobalInvocationID.x + u_first_row;
    if (i >= u_n) return;
    {s.struct} s = {s.prepare}(i);
    vec3 P = position_{s.name}(s);
    vec3 Ng = {normal_read};
    vec3 rgb = vec3(0.0);
    int vrow = u_vis_first;
    uint gi = u_use_index != 0 ? index_data[i] : u_first_index + i;  // its light samples
{loop}    if (u_emission != 0) rgb += {s.emission}(s);
    uint o = u_out_offset + i;
    if (u_use_base != 0) {{
        rgb = vec3(base_rgb[3u * o], base_rgb[3u * o + 1u], base_rgb[3u * o + 2u]) + u_scale * rgb;
    }}
    out_rgb[3u * o] = rgb.x;
    out_rgb[3u * o + 1u] = rgb.y;
    out_rgb[3u * o + 2u] = rgb.z;
}}
"""
    return GlslKernel(src, surface, tuple(lights), record, storage, shadows, local_size,
                      normals)


@lru_cache(maxsize=None)
def glossy_sampler_glsl() -> str:
    """The GLSL of ``closures.glossy_sampler`` and ``glossy_pdf`` (the same IR as numpy's):
    ``vec4 ls_glossy_sample(vec3 N, vec3 V, float alpha, vec2 u)`` (direction, pdf),
    ``float ls_glossy_pdf(vec3 N, vec3 V, float alpha, vec3 Wi)`` and
    ``float ls_glossy_active(vec3 N, vec3 V, float alpha)``."""
    names = {"N": "N", "I": "V", "Wi": "Wi"}

    def leaf(n: Node) -> tuple[str, bool]:
        if n.op == "geom" and n.attr("name") in names:
            return names[n.attr("name")], False
        if n.op == "param" and n.attr("name") == "alpha":
            return "alpha", False
        if n.op == "light_sample":
            return "u", False
        raise GlslError(f"unexpected leaf '{n.op}' in the glossy sampler{_where(n)}")

    out = []
    sampler, pdf = glossy_sampler(), glossy_pdf()
    for fn, args, prog, keys, ret in (
            ("ls_glossy_sample", "vec2 u", sampler, ("Wi", "pdf"), "vec4({0}, {1})"),
            ("ls_glossy_pdf", "vec3 Wi", pdf, ("pdf",), "{0}"),
            ("ls_glossy_active", "", sampler, ("active",), "{0}")):
        em = _Emitter(leaf, "g")
        roots = [prog.output(k) for k in keys]
        em.emit(ir.topo_order(roots))
        if em.libs:
            raise GlslError("the glossy sampler uses library functions")
        head = "vec4" if fn == "ls_glossy_sample" else "float"
        sig = "vec3 N, vec3 V, float alpha" + (f", {args}" if args else "")
        out.append(f"{head} {fn}({sig}) {{\n" + "\n".join(em.lines)
                   + f"\n    return {ret.format(*(em.expr[r] for r in roots))};\n}}\n")
    return "".join(out)


def _light_loop(s: GlslModule, lights: Sequence[GlslLightModule], dispatch: list[str],
                preps: str, vis: str, record: int) -> str:
    """The kernel's loop over lights and their samples (``rgb +=`` each light's light).

    A sample in full shadow adds 0 (numpy: 0 x a finite value): its light function and
    lobes are skipped (shadowed regions, light-linking non-receivers).  With Lambertian
    outputs (``s.lambert``) the loop also sums, per light, what the Lambertian lobes get
    from each sample, ``w = max(N.L, 0) diffuse_factor radiance``: visible (``lam_sum``,
    and ``w_vis`` of ``|w|``) and, where the light's closed form is exact, every
    sample's ``|w|`` (``w_all``: shadowed samples then run their light function, though
    not the lobes); ``closures.lambert_estimate`` says what is made of them.  A point
    whose samples are all in shadow skips the light before its closed form."""
    samples = "\n".join(dispatch) if dispatch else "                ls.L = vec3(0.0);"
    lam = s.lambert
    closed = [(k, m) for k, m in enumerate(lights) if m.irradiance] if lam else []
    irr = "".join(f"        {'if' if i == 0 else 'else if'} (type == {k}) "
                  f"irr = {m.irradiance_function}(P, lam_n, base + 2);\n"
                  for i, (k, m) in enumerate(closed))
    f = f"vis_j * lambert_shadow_{s.name}(s, ls)" if s.lambert_shadow else "vis_j"
    head = (f"    vec3 lam_w = lambert_{s.name}(s);\n"
            f"    vec3 lam_n = lambert_normal_{s.name}(s);\n") if lam else ""
    per_light = f"""        vec3 lam_sum = vec3(0.0);
        float w_vis = 0.0;
        float w_all = 0.0;
        bool lit = false;
        for (int j = 0; j < ns && !lit; ++j) lit = {vis} != 0.0;
        if (!lit) {{ vrow += ns; continue; }}
        vec4 irr = vec4(0.0);
{irr}        bool exact = irr.w > 0.5;
""" if lam else ""
    skip = "vis_j == 0.0 && !exact" if lam else "vis_j == 0.0"
    weigh = f"""            vec3 w = (max(dot(lam_n, ls.L), 0.0) * ls.diffuse_factor) * ls.radiance;
            float w_sum = w.x + w.y + w.z;
            w_all += w_sum;
            if (vis_j == 0.0) continue;
""" if lam else ""
    gather = f"""            float f = {f};
            lam_sum += f * w;
            w_vis += f * w_sum;
""" if lam else ""
    close = f"""        vec3 lam_avg = exact && w_all > 0.0 ? irr.xyz * (w_vis / w_all) : lam_sum / float(ns);
        rgb += lam_w * {float_literal(INV_PI)} * lam_avg;
""" if lam else ""
    mis = [(k, m) for k, m in enumerate(lights) if m.mis] if s.glossy else []
    if mis:
        head += (f"    float g_alpha = glossy_alpha_{s.name}(s);\n"
                 f"    vec3 g_n = glossy_normal_{s.name}(s);\n"
                 f"    vec3 g_v = glossy_view_{s.name}(s);\n"
                 f"    bool g_active = ls_glossy_active(g_n, g_v, g_alpha) > 0.5;\n")
        which = "".join(f"            {'if' if i == 0 else 'else if'} (type == {k}) "
                        f"r_mis = {m.mis_function}(P, Ng, base + 2);\n"
                        for i, (k, m) in enumerate(mis))
        evals = "".join(f"                {'if' if i == 0 else 'else if'} (type == {k}) "
                        f"le = {m.eval_function}(P, Ng, wi, base + 2);\n"
                        for i, (k, m) in enumerate(mis))
        mis_head = f"""        float r_mis = 0.0;
        int nbm = ns / {MIS_LIGHT_SAMPLES_PER_DIRECTION};  // closures.mis_samples
        if (g_active && nbm > 0) {{
{which}            r_mis = r_mis > 0.5 ? float(nbm) / float(ns) : 0.0;
        }}
        float v_sum = 0.0;
        float df_mis = 0.0;
        float sf_mis = 0.0;
"""
        mis_count = "            v_sum += vis_j;\n"
        mis_weigh = """            if (r_mis > 0.0) ls.radiance *= ls.pdf / (ls.pdf + r_mis * ls_glossy_pdf(g_n, g_v, g_alpha, ls.L));
            df_mis = ls.diffuse_factor;
            sf_mis = ls.specular_factor;
"""
        # The lobe's own directions (numpy_backend._glossy_directions).
        mis_tail = f"""        if (r_mis > 0.0 && v_sum > 0.0) {{
            float v_bar = v_sum / float(ns);
            for (int b = 0; b < nbm; ++b) {{
                vec4 gs = ls_glossy_sample(g_n, g_v, g_alpha, ls_sample_u(ns + b, gi));
                vec3 wi = gs.xyz;
                vec4 le = vec4(0.0);
{evals}                if (!(gs.w > 0.0 && le.w > 0.0)) continue;
                LightSample lb;
                lb.L = wi;
                lb.radiance = le.xyz / (le.w + r_mis * gs.w);
                lb.distance = 1e30;
                lb.diffuse_factor = df_mis;
                lb.specular_factor = sf_mis;
                lb.pdf = le.w;
                lb.visibility = v_bar;
                acc += {s.shade}(s, lb);
            }}
        }}
"""
    else:
        mis_head = mis_count = mis_weigh = mis_tail = ""
    return f"""{head}    for (int l = u_light_first; l < u_light_first + u_light_count; ++l) {{
        int base = l * {record};
        int type = int(light_data[base]);
        int ns = int(light_data[base + 1]);
        vec3 acc = vec3(0.0);
{per_light}{mis_head}        bool prepped = false;
{preps}        for (int j = 0; j < ns; ++j) {{
            float vis_j = {vis};
{mis_count}            if ({skip}) continue;
            vec2 u = ls_sample_u(j, gi);
            LightSample ls;
{samples}
{weigh}{mis_weigh}            ls.visibility = vis_j;
{gather}            acc += {s.shade}(s, ls);
        }}
        vrow += ns;
{mis_tail}        rgb += acc / float(ns);
{close}    }}
"""


def visibility_rows(lights: Sequence[LightInstance],
                    visibility: Sequence[np.ndarray | None] | None, n: int) -> np.ndarray:
    """The kernel's shadow buffer: one row per light sample, ``(sum samples, n)``.

    ``visibility[k]`` is ``(n,)`` (one value for every sample of light ``k``),
    ``(n, samples)`` (per light sample) or None (fully visible).
    """
    rows = np.ones((max(sum(li.samples for li in lights), 1), n), np.float32)
    r = 0
    for k, li in enumerate(lights):
        v = None if visibility is None or k >= len(visibility) else visibility[k]
        if v is not None:
            v = np.asarray(v, np.float32)
            rows[r:r + li.samples] = v.T if v.ndim == 2 else v[None, :]
        r += li.samples
    return rows
