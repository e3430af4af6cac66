"""The bake: a scene snapshot to deep and indirect framebuffers (paper sections 3-5).

Steps, each timed (``timings``) and measured (``profile``: seconds and peak-RSS growth
per stage and per part of the visibility stage, ``stats.StageMeter``):

1. *compile*: every material a camera-visible triangle uses is lowered from its node tree
   and specialized for the editable inputs (``program.compile_material``); lights get
   their light programs;
2. *visibility*: the hider rasterises the passes, compositing transparent layers with
   each material's static opacity (evaluated at the hits with numpy), and dices or keeps
   hits as shading samples;
3. *IFB*: entries are coalesced, culled and ordered (grouped by material, each
   refinement level a prefix of each group);
4. *deep framebuffer*: each material's static program runs (numpy) over its samples,
   ``STATIC_CHUNK`` at a time, and the channels the dynamic part reads are compressed
   (constants inlined, duplicates merged) and packed;
5. *shadow geometry*: the casters' triangles and their BVH.

:class:`BakeResult` keeps everything in memory; ``cache_io`` writes and reads it.
Nothing is computed that the scene does not use: opaque scenes peel one layer, static
scenes sample no time, pinhole cameras no lens, materials without transparency skip the
opacity evaluation, and shadow geometry is built only when some light casts shadows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from .. import ir
from ..backends.numpy_backend import Env
from ..passes.split import ChannelLayout, rebind_channels
from ..program import CompiledMaterial, compile_material
from ..scene import SceneSnapshot
from ..stats import StageMeter
from .compress import ChannelStorage, Compression, apply_storage, choose_storage, \
    compress_channels
from .geometry import geometry_inputs
from .hider import HiderOptions, Visibility, run_hider
from .ifb import IndirectFramebuffer, build_ifb
from .options import BakeOptions, OptionError  # noqa: F401 - the schema, re-exported here

DEFAULT_MATERIAL = ""  # triangles with no material: Blender's default surface

Progress = Callable[[str, float], None]


class BakeError(RuntimeError):
    """The bake cannot go on; the message names the material, node or object."""


@dataclass
class MaterialBake:
    """One material's part of the bake."""

    name: str
    lowered: ir.Program  # the unspecialized lowered program (what the reference shades)
    static: ir.Program  # the caching program
    dynamic_params: frozenset[str]  # editable inputs that stayed dynamic
    dynamic: ir.Program  # the dynamic program after compression
    layout: ChannelLayout  # the channels it still reads
    compression: Compression
    channels: np.ndarray  # (samples, layout.scalars) float32 view, sample-major
    start: int  # first ordered shading sample of this material
    count: int
    prefix: list[int]  # samples of this material each refinement level needs
    opaque: bool
    diagnostics: list[str] = field(default_factory=list)
    # How each channel is stored in the cache (float16 or float32) and why; ``channels``
    # holds the float16 ones already rounded, so it equals the cache loaded back.
    storage: ChannelStorage = field(default_factory=ChannelStorage)


@dataclass
class BakeResult:
    """Everything a bake produced, in memory."""

    scene: SceneSnapshot
    options: BakeOptions
    visibility_stats: dict[str, Any]
    ifb: IndirectFramebuffer
    materials: list[MaterialBake]
    sample_instance: np.ndarray  # per ordered shading sample: instance index
    sample_triangle: np.ndarray
    sample_bary: np.ndarray
    instances: tuple[str, ...]  # instance index -> name
    background: tuple[float, float, float]
    timings: dict[str, float] = field(default_factory=dict)
    diagnostics: list[str] = field(default_factory=list)
    tiles: list = field(default_factory=list)  # tiles.Tile; one tile: not tiled
    # Per stage: seconds and memory (``StageMeter.to_dict``); empty when loaded from a
    # cache (the manifest's stats keep it).
    profile: dict[str, Any] = field(default_factory=dict)
    # The translucency pass's static data (``translucency.Translucency``); None when no
    # visible material scatters below its surface.
    translucency: Any = None

    @property
    def width(self) -> int:
        """Image width."""
        return self.ifb.width

    @property
    def height(self) -> int:
        """Image height."""
        return self.ifb.height

    def stats(self) -> dict[str, Any]:
        """Figures 5 and 10: channels per material, samples and entries; and, for a
        fresh bake, ``profile``: time and memory per stage."""
        vs = self.visibility_stats
        out = {
            "resolution": [self.width, self.height],
            "subpixel_samples": vs["subpixel_samples"],
            "passes": vs["passes"],
            "layers": vs["layers"],
            "time_samples": bool(vs.get("uses_time", False)),
            "lens_samples": bool(vs.get("uses_lens", False)),
            "hits": vs["hits"],
            "shading_samples_diced": vs["diced_samples"],
            "shading_samples_kept": int(len(self.sample_triangle)),
            "ifb_entries_raw": vs["raw_entries"],
            "ifb_entries": self.ifb.entries,
            "ifb_entries_pruned": int(vs.get("ifb_pruned", 0)),
            "ifb_pruned_max_fraction": float(vs.get("ifb_pruned_max_fraction", 0.0)),
            "entries_per_subpixel": self.ifb.entries / max(vs["subpixel_samples"], 1),
            "colored_weights": self.ifb.colored,
            "level_prefix": list(self.ifb.prefix),
            "tiles": len(self.tiles),
            "materials": {m.name or "(default)": {
                "samples": m.count, "opaque": m.opaque,
                "channels_dynamic": m.compression.scalars_dynamic,
                "channels_varying": m.compression.scalars_varying,
                "channels_unique": m.compression.scalars_unique,
                "dynamic_params": sorted(m.dynamic_params),
                "ops_static": m.static.op_count(),
                "ops_dynamic": m.dynamic.op_count(),
            } for m in self.materials},
        }
        if vs.get("detail"):  # content-adaptive dicing: what it refined, per material
            out["detail"] = vs["detail"]
        if vs.get("adaptive"):  # adaptive antialiasing: the pixels that took more
            out["adaptive"] = vs["adaptive"]
        if self.profile:
            out["profile"] = self.profile
        return out


# --------------------------------------------------------------------------- scene setup


def with_resolution(scene: SceneSnapshot, res: tuple[int, int] | None) -> SceneSnapshot:
    """A shallow copy of ``scene`` rendering at ``res`` (width, height) exactly."""
    if not res:
        return scene
    import copy

    out = copy.copy(scene)
    out.render = copy.copy(scene.render)
    out.render.resolution_x, out.render.resolution_y = int(res[0]), int(res[1])
    out.render.resolution_percentage = 100
    return out


def instance_slots(scene: SceneSnapshot) -> dict[str, list[str]]:
    """Per instance, the material of each slot ("" for none)."""
    return {i.name: [m if m in scene.materials else DEFAULT_MATERIAL for m in i.materials]
            or [DEFAULT_MATERIAL] for i in scene.instances}


def sample_materials(scene: SceneSnapshot, instances: tuple[str, ...], inst_idx: np.ndarray,
                     tri: np.ndarray, names: list[str]) -> np.ndarray:
    """Index into ``names`` of the material of each (instance, triangle)."""
    slots = instance_slots(scene)
    lookup = {n: k for k, n in enumerate(names)}
    out = np.zeros(len(tri), dtype=np.int64)
    for k in np.unique(inst_idx):
        sel = inst_idx == k
        inst = scene.instance(instances[k])
        mi = scene.meshes[inst.mesh].material_index[tri[sel]]
        table = np.array([lookup[m] for m in slots[inst.name]], dtype=np.int64)
        out[sel] = table[np.clip(mi, 0, len(table) - 1)]
    return out


def used_materials(scene: SceneSnapshot) -> list[str]:
    """Materials some camera-visible triangle uses, sorted ("" is the default)."""
    slots = instance_slots(scene)
    used: set[str] = set()
    for inst in scene.instances:
        if not inst.visible_camera:
            continue
        mi = np.unique(scene.meshes[inst.mesh].material_index)
        table = slots[inst.name]
        used.update(table[int(np.clip(k, 0, len(table) - 1))] for k in mi)
    return sorted(used)


def compile_scene_materials(scene: SceneSnapshot, names: list[str], dynamic: tuple[str, ...],
                            shader_cache=None) -> tuple[dict[str, CompiledMaterial], list[str]]:
    """Lower and specialize each material; diagnostics name material and node.

    ``shader_cache`` (a ``shader_cache.ShaderCache``) reuses materials compiled before;
    the result is the same with or without it."""
    from ..frontends.blender_nodes import lower_material

    def compile_one(snap, name: str, editable: frozenset[str]
                    ) -> tuple[CompiledMaterial, list[str]]:
        if name == DEFAULT_MATERIAL:
            from ..frontends.blender_nodes import default_surface

            prog, dg = default_surface("(default)"), []
        else:
            prog, dg = lower_material(snap, name, editable)
        try:
            return compile_material(prog, dynamic=editable), [str(d) for d in dg]
        except ir.IRError as exc:
            raise BakeError(f"material '{name}': {exc}") from exc

    out: dict[str, CompiledMaterial] = {}
    diags: list[str] = []
    for name in names:
        editable = frozenset(d for d in dynamic if d.split(".", 1)[0] == name)
        if shader_cache is None:
            cm, dg = compile_one(scene, name, editable)
        else:
            cm, dg = shader_cache.compile(scene, name, editable,
                                          lambda snap: compile_one(snap, name, editable))
        diags += dg + list(cm.warnings)
        out[name] = cm
    return out, diags


def _emits(cm: CompiledMaterial) -> bool:
    """Whether a material may emit light (its optimized emission is not constant black)."""
    prog = cm.optimized
    return prog.has_output("emission") and not _is_zero(prog.output("emission"))


def mesh_light_diagnostics(scene: SceneSnapshot, compiled: dict[str, CompiledMaterial]
                           ) -> list[str]:
    """Warnings for emissive meshes that other surfaces' BSDF rays can see.

    Lightspeed lights surfaces only with lights and the world; Cycles' direct lighting
    also counts emission that a diffuse, glossy or transmission ray hits, even with the
    material's emission sampling off (it is then found by BSDF sampling only).  Such an
    object glows in both renders but lights (and appears in reflections of) its
    neighbours in Cycles only.  Materials no camera-visible triangle uses are compiled
    here just for this check (skipped when they cannot be).
    """
    from ..frontends.blender_nodes import lower_material

    slots = instance_slots(scene)
    emits: dict[str, bool] = {}

    def emissive(name: str) -> bool:
        if name not in emits:
            cm = compiled.get(name)
            if cm is None and name != DEFAULT_MATERIAL:
                try:
                    cm = compile_material(lower_material(scene, name)[0])
                except Exception:  # noqa: BLE001 - only a diagnostic: never fail the bake
                    cm = None
            emits[name] = cm is not None and _emits(cm)
        return emits[name]

    out: list[str] = []
    for inst in scene.instances:
        rays = [k for k, on in (("diffuse", inst.visible_diffuse),
                                ("glossy", inst.visible_glossy),
                                ("transmission", inst.visible_transmission)) if on]
        if not rays:
            continue
        table = slots[inst.name]
        used = np.unique(np.clip(scene.meshes[inst.mesh].material_index, 0, len(table) - 1))
        mats = sorted({table[int(k)] for k in used if emissive(table[int(k)])})
        if mats:
            msg = (f"warning: object '{inst.object_name}': emissive material "
                   f"{', '.join(repr(m) for m in mats)} is visible to "
                   f"{'/'.join(rays)} rays: mesh light not modelled (Cycles lights and "
                   f"reflects other surfaces with it, Lightspeed does not); turn off its "
                   f"Ray Visibility for diffuse, glossy and transmission to match")
            if msg not in out:  # instances of one object: one warning
                out.append(msg)
    return out


def _is_zero(node: ir.Node) -> bool:
    if not ir.is_const(node):
        return False
    v = ir.const_value(node)
    return all(float(x) == 0.0 for x in (v if isinstance(v, (tuple, list)) else (v,)))


def material_is_opaque(cm: CompiledMaterial) -> bool:
    """True when the material has no transparency at all (checked on the optimized IR)."""
    prog = cm.optimized
    return not prog.has_output("transparency") or _is_zero(prog.output("transparency"))


def _geom_names(program: ir.Program) -> set[str]:
    return {n.attr("name") for n in program.nodes if n.op == "geom"}


def _images(program: ir.Program) -> set[str]:
    return {n.attr("image") for n in program.nodes if n.op == "tex2d"}


def load_images(scene: SceneSnapshot, names: set[str], cache: dict[str, np.ndarray]
                ) -> dict[str, np.ndarray]:
    """Texture arrays for ``tex2d`` (loaded once per bake)."""
    from ..frontends.textures import load_image

    for n in names - set(cache):
        try:
            cache[n] = load_image(scene, n)
        except (OSError, FileNotFoundError) as exc:
            raise BakeError(f"image '{n}': {exc}; fix the path or pack the image") from exc
    return {n: cache[n] for n in names}


def _transparency_program(cm: CompiledMaterial) -> ir.Program:
    prog = cm.optimized.with_outputs([("transparency", cm.optimized.output("transparency"))])
    dyn = [n for n in prog.nodes if n.op in ("param", "light") and
           (n.op == "light" or n.attr("kind") == "light" or
            n.attr("name") in cm.dynamic_params)]
    if dyn:
        raise BakeError(f"material '{cm.name}': its transparency depends on "
                        f"{ir.node_label(dyn[0])}, which can change after the bake; "
                        f"transparency must be static (do not mark it editable)")
    return prog


# --------------------------------------------------------------------------- bake


def bake(scene: SceneSnapshot, options: BakeOptions | None = None, ctx=None,
         progress: Progress | None = None, shader_cache=None) -> BakeResult:
    """Bake a scene (see the module docstring); ``ctx`` is a moderngl context (made here
    through EGL when None and released again); ``shader_cache`` a
    ``shader_cache.ShaderCache`` (default: the one ``$LIGHTSPEED_SHADER_CACHE`` names,
    else none)."""
    from ..service.shader_cache import from_env
    from ..gl_context import RASTER_VERSION, create_context

    if shader_cache is None:
        shader_cache = from_env()

    options = options or BakeOptions()
    options.validate()  # again: a field may have been set after construction
    scene = with_resolution(scene, options.resolution)
    scene.validate()
    own_ctx = ctx is None
    if own_ctx:
        ctx = create_context(require=RASTER_VERSION)
    try:
        check_resolution(ctx, scene)
        return _bake(scene, options, ctx, progress or (lambda what, frac: None),
                     shader_cache)
    finally:
        if own_ctx:
            ctx.release()


def check_resolution(ctx, scene: SceneSnapshot) -> None:
    """Refuse, before anything is allocated, a resolution the GL device cannot hold.

    The raster targets are the image plus the pixel filter's guard band on every side
    (as ``hider.run_hider`` makes them); BakeError names the resolution and the limit.
    """
    import math

    from .filters import pixel_filter
    from .raster import RasterError, check_target_size

    margin = int(math.ceil(pixel_filter(scene.render.filter_type,
                                        scene.render.filter_width).radius))
    try:
        check_target_size(ctx, scene.render.width, scene.render.height, margin)
    except RasterError as exc:
        raise BakeError(str(exc)) from None


def _bake(scene: SceneSnapshot, options: BakeOptions, ctx, progress: Progress,
          shader_cache=None) -> BakeResult:
    timings: dict[str, float] = {}
    meter = StageMeter()
    t0 = time.perf_counter()
    with meter.stage("compile"):
        progress("compile", 0.0)
        names = used_materials(scene)
        compiled, diagnostics = compile_scene_materials(scene, names, tuple(options.dynamic),
                                                        shader_cache)
        diagnostics = list(scene.diagnostics) + diagnostics + mesh_light_diagnostics(scene,
                                                                                     compiled)
    timings["compile_s"] = time.perf_counter() - t0

    # ---- visibility
    t1 = time.perf_counter()
    with meter.stage("visibility"):
        progress("visibility", 0.1)
        instances = tuple(i.name for i in scene.instances if i.visible_camera)
        opaque = {n: material_is_opaque(compiled[n]) for n in names}
        image_cache: dict[str, np.ndarray] = {}
        opacity = None
        if not all(opaque.values()):
            tprog = {n: _transparency_program(compiled[n]) for n in names if not opaque[n]}
            timings["opacity_s"] = 0.0  # part of visibility_s; only transparent scenes pay it

            def opacity(inst_idx: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
                t_op = time.perf_counter()
                mat = sample_materials(scene, instances, inst_idx, tri, names)
                out = np.ones((len(tri), 3))
                for k in np.unique(mat):
                    name = names[k]
                    if opaque[name]:
                        continue
                    sel = np.nonzero(mat == k)[0]
                    prog = tprog[name]
                    geom = geometry_inputs(scene, instances, inst_idx[sel], tri[sel], bary[sel],
                                           _geom_names(prog))
                    env = Env(n=len(sel), geom=geom,
                              images=load_images(scene, _images(prog), image_cache))
                    from ..backends.numpy_backend import evaluate, full

                    t = full(np.asarray(evaluate(prog, env)["transparency"], np.float64),
                             len(sel)).reshape(len(sel), -1)
                    out[sel] = 1.0 - np.clip(t, 0.0, 1.0)
                timings["opacity_s"] += time.perf_counter() - t_op
                return out

        detail = None  # content-adaptive dicing (issue #14): only where diced
        contact, shadows = None, None
        if options.detail_tolerance > 0 and options.shading_rate > 0:
            from .detail import material_values

            contact, shadows = _contact_probe(scene)
            detail = material_values(scene, instances, names, compiled, image_cache,
                                     light=_light_probe(scene, shadows)
                                     if options.light_edges else None)
        try:
            vis: Visibility = run_hider(ctx, scene, HiderOptions(
                spp=options.spp, shading_rate=options.shading_rate,
                max_layers=options.max_layers, opacity_threshold=options.opacity_threshold,
                seed=options.seed, detail_tolerance=options.detail_tolerance,
                adaptive_spp=options.adaptive_spp),
                opacity=opacity, meter=meter, detail=detail, detail_groups=names,
                contact=contact)
        finally:
            if shadows is not None:
                shadows.release()  # the render builds its own from the cache
    timings["visibility_s"] = time.perf_counter() - t1
    if len(vis.sample_triangle) == 0:
        # Nothing to relight: say so instead of failing inside the IFB or channel packing.
        cam = scene.camera.name or "the scene camera"
        raise BakeError(f"camera '{cam}' sees no geometry at {vis.width}x{vis.height} "
                        f"(every pixel is background): aim it at the scene or make the "
                        f"objects in view visible to the camera, then bake again")

    # ---- IFB
    t2 = time.perf_counter()
    with meter.stage("ifb"):
        progress("ifb", 0.5)
        s_mat = sample_materials(scene, vis.instances, vis.sample_instance.astype(np.int64),
                                 vis.sample_triangle.astype(np.int64), names)
        ifb = build_ifb(vis.width, vis.height, vis.entry_pixel, vis.entry_sample,
                        vis.entry_weight, vis.background_weight, len(vis.sample_triangle),
                        groups=s_mat, n_groups=len(names), min_weight=options.ifb_min_weight,
                        stats=vis.stats)
        # The IFB holds the entries now: free the hider's before the deep framebuffer.
        vis = replace(vis, entry_pixel=vis.entry_pixel[:0].copy(),
                      entry_sample=vis.entry_sample[:0].copy(),
                      entry_weight=vis.entry_weight[:0].copy())
        order = ifb.order
        s_inst = vis.sample_instance[order]
        s_tri = vis.sample_triangle[order]
        s_bary = vis.sample_bary[order]
    timings["ifb_s"] = time.perf_counter() - t2

    # ---- deep framebuffer
    t3 = time.perf_counter()
    with meter.stage("deep_framebuffer"):
        progress("deep framebuffer", 0.6)
        mats: list[MaterialBake] = []
        for g, name in enumerate(names):
            cm = compiled[name]
            a, b = int(ifb.group_offsets[g]), int(ifb.group_offsets[g + 1])
            vals = static_values(cm, scene, vis.instances, s_inst[a:b], s_tri[a:b],
                                 s_bary[a:b], image_cache)
            comp = compress_channels(vals, list(cm.layout.names),
                                     {c.name: c.size for c in cm.layout.channels})
            if options.compress:
                dyn, layout = rebind_channels(cm.dynamic, cm.layout, comp.constants,
                                              comp.aliases)
            else:
                dyn, layout = cm.dynamic, cm.layout
            packed = layout.pack({n: vals[n] for n in layout.names}, b - a)
            bad = ~np.isfinite(packed)
            if bad.any():
                row, col = np.argwhere(bad)[0]
                chan = next(c.name for c in layout.channels if c.offset <= col < c.offset + c.size)
                raise BakeError(f"material '{name}': cached channel '{chan}' is not finite at "
                                f"{int(bad.any(axis=1).sum())} shading samples (NaN or Inf in a "
                                f"texture or an input); fix the input")
            # Per-channel storage (compress.choose_storage): float16 only where it holds the
            # channel; ``packed`` stays the float32 view, float16 channels rounded as stored.
            storage = choose_storage(layout, packed, options.half_channels)
            diagnostics += storage.diagnostics(name)
            packed = apply_storage(layout, packed, storage)
            mats.append(MaterialBake(
                name=name, lowered=cm.lowered, static=cm.static,
                dynamic_params=frozenset(cm.dynamic_params), dynamic=dyn, layout=layout,
                compression=comp, channels=packed, start=a, count=b - a,
                prefix=[int(x) for x in ifb.group_prefix[g]], opaque=opaque[name],
                storage=storage))
    timings["deep_framebuffer_s"] = time.perf_counter() - t3

    with meter.stage("tiles"):
        background = world_background(scene, diagnostics)
        from .tiles import plan_tiles

        per_sample = np.zeros(len(s_tri), dtype=np.int64)
        for m in mats:
            per_sample[m.start:m.start + m.count] = m.channels.itemsize * m.layout.scalars
        tiles = plan_tiles(ifb, per_sample, int(options.memory_budget_mb * 2 ** 20))
    result = BakeResult(scene=scene, options=options, visibility_stats=vis.stats, ifb=ifb,
                        materials=mats, sample_instance=s_inst, sample_triangle=s_tri,
                        sample_bary=s_bary, instances=vis.instances, background=background,
                        timings=timings, diagnostics=diagnostics, tiles=tiles)
    # Translucency (issue #16): only a bake with a visible subsurface material pays.
    from .translucency import build_translucency, subsurface_programs

    if subsurface_programs({n: compiled[n].source for n in names}):
        t4 = time.perf_counter()
        with meter.stage("translucency"):
            result.translucency = build_translucency(
                result, {n: compiled[n].source for n in names})
        if result.translucency is not None:
            timings["translucency_s"] = time.perf_counter() - t4
            diagnostics += result.translucency.diagnostics
    timings["total_s"] = time.perf_counter() - t0
    progress("done", 1.0)
    result.profile = meter.to_dict()
    return result


#: A contact probe resolves contact only where its rays' origins are lifted off the
#: surface by less than this share of its reach (1/CONTACT_LIFT_SHARE): at 1e5 m the
#: lift (``shade.ray_offset``: 1e-6 |P|) is 0.1 m, beyond a centimetre micro-triangle's
#: reach, and refining there by noise made the far stress scene differ from the one at
#: the origin by 2.1 % (bound 2 %).
CONTACT_LIFT_SHARE = 4.0


def _probe_origin(scene: SceneSnapshot) -> np.ndarray:
    """Where the dicing's probes work from: the camera.  Probes reach a few
    micro-polygons, which float32 world coordinates far from the origin cannot resolve
    (the image must not depend on where the scene sits)."""
    return np.asarray(scene.camera.matrix_world, np.float64)[:3, 3]


def _contact_probe(scene: SceneSnapshot) -> tuple[Callable | None, Any]:
    """The contact criterion's ray probe (``detail.ContactFn``) over the scene's shadow
    casters through the CPU tracer (one shadow context, built here: the bake has no
    other), and that context, to release after the hider; (None, None) when there is no
    shadow geometry.  The probe ignores lights (they move after the bake) and treats
    transparent casters as opaque."""
    from . import shade

    origin = _probe_origin(scene)
    shadows = shade.shadow_context(scene, world=True, origin=origin)
    if shadows is None or shadows.geometry.triangle_count == 0:
        return None, None

    def contact(P: np.ndarray, Ng: np.ndarray, D: np.ndarray, distance: np.ndarray
                ) -> np.ndarray:
        P = np.asarray(P, np.float64) - origin
        o, d, tmax = shade.shadow_rays(P, Ng, D, distance)
        # Far from the origin the rays' lift (float32 precision of P) outgrows the
        # reach: such a probe cannot tell contact, and does not refine.
        lift = np.linalg.norm(o.astype(np.float64) - P, axis=1)
        resolved = lift * CONTACT_LIFT_SHARE < distance
        return resolved & (shadows.rays().transmittance(o, d, tmax) < 0.5)

    return contact, shadows


def _light_probe(scene: SceneSnapshot, shadows: Any) -> Callable | None:
    """The light criterion's probe (``detail.LightFn``): each of the bake's lights (not
    the world: it has no edge) at its first, unrotated sample on a white diffuse
    surface, linear, shadowed through the contact probe's tracer (``shadows``; None:
    nothing casts, every light reaches), all relative to the camera.  Light linking
    and transparency are ignored: the criterion only says where to shade finer, never
    what a sample is worth.  None when the scene has no lights."""
    from ..backends import numpy_backend as nb
    from . import shade

    origin = _probe_origin(scene)  # lights in float32 at world positions would not do
    lights = [li if "location" not in li.params else nb.LightInstance(
        li.program, {**li.params, "location": tuple(
            np.asarray(li.params["location"], np.float64) - origin)}, li.samples, li.name)
        for li in shade.scene_lights(scene)]
    if not lights:
        return None
    casts = {lt.name: bool(getattr(lt, "cast_shadow", True)) for lt in scene.lights}

    def light(P: np.ndarray, N: np.ndarray, Ng: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(P)
        P = np.asarray(P, np.float64) - origin
        out = np.zeros((n, len(lights)))
        lit = np.ones((n, len(lights)), bool)
        nn = N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
        for k, li in enumerate(lights):
            lo = nb.evaluate_light(li, P.astype(np.float32), 0, None, Ng.astype(np.float32))
            L = np.asarray(nb.full(lo["L"], n), np.float64).reshape(n, 3)
            rad = np.asarray(nb.full(lo["radiance"], n), np.float64).reshape(n, 3)
            cos = np.maximum(np.einsum("ij,ij->i", nn, L), 0.0)
            e = rad @ np.array([0.2126, 0.7152, 0.0722]) * cos / np.pi
            e = np.nan_to_num(e, nan=0.0, posinf=1.0)
            seen = np.flatnonzero(e > 1e-4)  # dark points have no edge to find
            if shadows is not None and casts.get(li.name, True) and len(seen):
                dist = np.asarray(nb.full(lo["distance"], n), np.float64).reshape(n)
                o, d, tmax = shade.shadow_rays(P[seen], Ng[seen], L[seen], dist[seen])
                lit[seen, k] = shadows.rays().transmittance(o, d, tmax) >= 0.5
            out[:, k] = np.where(lit[:, k], e, 0.0)
        return out, lit

    return light


#: Shading samples a static program evaluates at once: its intermediate arrays are the
#: bake's largest transient memory (4.5 GB for the demo at 1920x1080 all at once).
STATIC_CHUNK = 1 << 17


def static_values(cm: CompiledMaterial, scene: SceneSnapshot, instances: tuple[str, ...],
                  inst: np.ndarray, tri: np.ndarray, bary: np.ndarray,
                  image_cache: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The values of a material's cached channels at its shading samples, ``(n, size)``
    per channel, the static program evaluated ``STATIC_CHUNK`` samples at a time (it
    works sample by sample, so the values are those of one evaluation over all)."""
    from ..backends.numpy_backend import full

    n = len(tri)
    if not n:
        return {c.name: np.zeros((0, c.size)) for c in cm.layout.channels}
    names = _geom_names(cm.static)
    images = load_images(scene, _images(cm.static), image_cache)
    parts: dict[str, list[np.ndarray]] = {c.name: [] for c in cm.layout.channels}
    for s0 in range(0, n, STATIC_CHUNK):
        s1 = min(n, s0 + STATIC_CHUNK)
        geom = geometry_inputs(scene, instances, inst[s0:s1], tri[s0:s1], bary[s0:s1], names)
        values = cm.bake(Env(n=s1 - s0, geom=geom, images=images))
        for c in cm.layout.channels:
            parts[c.name].append(full(np.asarray(values[c.name]), s1 - s0))
        del values, geom
    return {k: v[0] if len(v) == 1 else np.concatenate(v) for k, v in parts.items()}


def world_background(scene: SceneSnapshot, diagnostics: list[str]) -> tuple[float, float, float]:
    """The background colour camera rays see (a uniform world)."""
    from ..frontends.blender_nodes import lower_world

    prog, dg = lower_world(scene)
    diagnostics += [str(d) for d in dg]
    node = prog.output("surface")
    col = node.args[0] if node.args else None
    if col is not None and ir.is_const(col):
        v = ir.const_value(col)
        return (float(v[0]), float(v[1]), float(v[2]))
    from ..backends.numpy_backend import evaluate

    env = Env(n=1, geom={"I": np.array([[0.0, 0.0, -1.0]]), "P": np.zeros((1, 3)),
                         "N": np.array([[0.0, 0.0, 1.0]])})
    if any(n.op in ("geom", "tex2d") for n in ir.topo_order([col])):
        diagnostics.append(f"world '{scene.world.name if scene.world else ''}': a varying "
                           f"background (textures, directions) is approximated by one "
                           f"colour")
    try:
        v = np.asarray(evaluate(prog.with_outputs([("c", col)]), env)["c"]).reshape(-1)
        return (float(v[0]), float(v[1]), float(v[2]))
    except Exception:  # noqa: BLE001 - a world we cannot evaluate is shown black
        return (0.0, 0.0, 0.0)
