"""What a scene needs, and what it paid for: the report ``lightspeed info`` prints.

DESIGN.md asks the bake to generate exactly what the scene needs ("no shadow pass for a
light that casts none, no transparency layers for an opaque scene, no time samples for a
static one").  :func:`scene_report` says, for every piece of work a bake or a session
can do, whether this scene needed it, why, and what it cost where that is known:

* ``passes``: visibility, transparency peeling, opacity evaluation, time and lens
  samples, the shadow pass of each light (the world included), the shadow geometry,
  the world light, light- and shadow-linking masks, coloured IFB weights, the
  translucency (subsurface) pass;
* ``channels``: per material, its cached scalars (dynamic / varying / unique), the
  bytes stored and their type (float16, float32, or mixed), and per channel whether it
  was stored (as float16 or float32, and why: ``compress.choose_storage``), inlined as a
  constant or merged into a duplicate; ``half_storage`` lists which channels went to
  float16, which stayed float32 and why, and the bytes saved against float32;
* ``shader_variants``: the GLSL kernel of each material and the light code of each
  light type (the world's included);
* ``sample_sets``: subpixel, time and lens samples, the samples of each light and of the
  world.

Every entry is ``{"needed": bool, "why": str, "cost": {...}}``; ``cost`` is empty for
work that was not done.  The report is plain JSON (it is stored in the cache manifest
under ``needs["report"]``); :func:`format_report` prints it as a table.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..lights import area_size_y, light_instance
from .compress import FLOAT, HALF
from ..scene import Light, SceneSnapshot

REPORT_FORMAT = 1
SECTIONS = ("passes", "channels", "shader_variants", "sample_sets")
WORLD = "World"  # the world light's name among a bake's lights (as bake.shade)
#: World-light samples a session takes unless told otherwise (``Session.world_samples``).
SESSION_WORLD_SAMPLES = 16


def entry(needed: bool, why: str, **cost: Any) -> dict[str, Any]:
    """One report entry; ``cost`` only when the work was done (else it must be empty)."""
    return {"needed": bool(needed), "why": why,
            "cost": {k: _plain(v) for k, v in cost.items() if v is not None} if needed
            else {}}


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float):
        return round(v, 6)
    return v


def _names(items: list[str]) -> str:
    return ", ".join(f"'{n}'" for n in items)


def _timing(result: Any, key: str) -> float | None:
    v = result.timings.get(key)
    return None if v is None else float(v)


# --------------------------------------------------------------------------- passes


def _passes(result: Any) -> dict[str, Any]:
    scene: SceneSnapshot = result.scene
    vs = result.visibility_stats
    out: dict[str, Any] = {}
    out["visibility"] = entry(True, "every bake rasterises its subpixel passes",
                              passes=vs["passes"], visibility_s=_timing(result, "visibility_s"))
    clear = [m.name or "(default)" for m in result.materials if not m.opaque]
    layers = int(vs["layers"])
    out["transparency_layers"] = entry(
        layers > 1,
        f"transparent materials {_names(clear)}: depth layers peeled" if layers > 1 else
        ("every material is opaque: one depth layer" if not clear else
         f"transparent materials {_names(clear)} hide nothing: one depth layer"),
        layers=layers, max_layers=result.options.max_layers)
    out["opacity_evaluation"] = entry(
        bool(clear), f"static opacity of {_names(clear)} evaluated at the hits" if clear
        else "no material has transparency: no opacity evaluated",
        materials=len(clear), opacity_s=_timing(result, "opacity_s"))
    moving = [i.name for i in scene.instances if i.has_motion]
    uses_time = bool(vs.get("uses_time", False))
    out["time_samples"] = entry(
        uses_time, f"motion blur on, moving: {_names(moving) or 'the camera'}" if uses_time
        else ("motion blur is off" if not scene.render.use_motion_blur
              else "motion blur is on but nothing moves over the shutter"),
        moving_instances=len(moving))
    uses_lens = bool(vs.get("uses_lens", False))
    out["lens_samples"] = entry(
        uses_lens, f"depth of field (f/{scene.camera.dof.fstop:g})" if uses_lens
        else "pinhole camera (depth of field off)", fstop=scene.camera.dof.fstop)
    world = max(result.background) > 0
    casters = [lt.name for lt in scene.lights if lt.cast_shadow] + ([WORLD] if world else [])
    tris = sum(scene.meshes[i.mesh].triangle_count for i in scene.instances if i.cast_shadow)
    out["shadow_geometry"] = entry(
        bool(casters), f"shadows of {_names(casters)}" if casters
        else "no light casts shadows (and the world is black): no BVH",
        triangles=tris)
    n = len(result.sample_triangle)
    for lt in scene.lights:
        samples = light_instance(lt, None).samples
        out[f"shadow:{lt.name}"] = entry(
            lt.cast_shadow, f"{lt.type.lower()} light casts shadows" if lt.cast_shadow
            else "cast_shadow is off: no shadow rays", rays=n * samples)
    if world:
        out[f"shadow:{WORLD}"] = entry(True, "the world lights the scene and is occluded",
                                       rays=n * SESSION_WORLD_SAMPLES)
    out["world_light"] = entry(
        world, f"background {tuple(round(c, 4) for c in result.background)} lights the "
        f"scene" if world else "the world is black: no world light",
        color=list(result.background))
    for kind, attr in (("light_linking", "receivers"), ("shadow_linking", "blockers")):
        linked = [lt.name for lt in scene.lights if getattr(lt, attr) is not None]
        out[kind] = entry(bool(linked), f"lights {_names(linked)} have "
                          f"{kind.replace('_', ' ')} sets" if linked
                          else f"no light uses {kind.replace('_', ' ')}",
                          masks=len(linked), mask_bytes=len(linked) * n)
    out["detail_refinement"] = _detail(result)
    out["adaptive_antialiasing"] = _adaptive(result)
    out["translucency"] = _translucency(result)
    colored = bool(result.ifb.colored)
    out["colored_ifb_weights"] = entry(
        colored, "coloured transparency: RGB weights per IFB entry" if colored
        else "no coloured transparency: one weight per IFB entry",
        weight_bytes=int(np.asarray(result.ifb.weight).nbytes))
    return out


def _translucency(result: Any) -> dict[str, Any]:
    """The subsurface pass (``bake.translucency``, issue #16): needed only when a
    visible material has a subsurface lobe of non-zero weight."""
    tr = getattr(result, "translucency", None)
    if tr is None:
        return entry(False, "no visible material scatters below its surface (subsurface "
                            "weight 0 everywhere): no irradiance points, no lookups")
    st = tr.stats
    return entry(True, f"subsurface scattering in {_names(sorted(tr.programs))}: irradiance "
                       f"points, their hierarchy and each sample's lookups",
                 points=st["points"], nodes=st["nodes"], samples=st["samples"],
                 lookups=st["lookups"], spacing=st["spacing"], d_min=st["d_min"],
                 translucency_s=_timing(result, "translucency_s"))


def _detail(result: Any) -> dict[str, Any]:
    """Content-adaptive dicing (``bake.detail``, issue #14): which materials' micro-
    polygons were refined to their hits, how many and why."""
    d = result.visibility_stats.get("detail")
    if not d:
        why = ("detail tolerance 0: fixed shading rate" if result.options.shading_rate > 0
               else "shading rate 0: every hit is a shading sample already")
        return entry(False, why)
    from .detail import REASONS

    shares = [(m, s) for m, s in d["materials"].items()
              if any(s.get(f"refined_{r}") for r in REASONS)]
    if not shares:
        return entry(False, "no micro-polygon has static detail, a narrow glossy lobe or "
                            "geometry close above it: every one at the floor rate")
    text = "; ".join(f"'{m}' " + " + ".join(f"{100 * s[f'refined_{r}']:.0f}% {r}"
                                           for r in REASONS if s.get(f"refined_{r}"))
                     for m, s in shares)
    return entry(True, f"micro-polygons refined to their hits: {text}",
                 hits_refined=d["hits_refined"], hits_finer=d["hits_finer"],
                 points_evaluated=d["evaluated_points"], tolerance=d["tolerance"])


def _adaptive(result: Any) -> dict[str, Any]:
    """Adaptive antialiasing (``hider.HiderOptions.adaptive_spp``, issue #14): which
    pixels took more subpixel samples than the others, and why."""
    a = result.visibility_stats.get("adaptive")
    spp = result.options.spp
    if not a:
        return entry(False, f"edge samples {result.options.adaptive_spp} <= samples {spp}: "
                            f"every pixel takes {spp}")
    if not a["pixels"]:
        return entry(False, f"no pixel's {spp} samples disagree (no silhouette, texture "
                            f"edge or small highlight): every pixel takes {spp}",
                     spp=a["spp"])
    return entry(True, f"{a['pixels']} pixels ({100 * a['share']:.1f}%) take {a['spp']} "
                       f"samples instead of {spp}: {a['edges']} on silhouettes, "
                       f"{a['detail']} on texture edges or highlights",
                 pixels=a["pixels"], spp=a["spp"], edges=a["edges"], detail=a["detail"])


# --------------------------------------------------------------------------- channels


def _channels(result: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    compressed = bool(getattr(result.options, "compress", True))
    half = bool(getattr(result.options, "half_channels", False))
    stored_bytes = [m.storage.nbytes(m.layout, m.count) for m in result.materials]
    float_bytes = sum(4 * m.count * m.layout.scalars for m in result.materials)
    half_ch = [f"{m.name or '(default)'}/{c}" for m in result.materials if m.count
               for c in m.storage.names(m.layout, HALF)]
    kept = {f"{m.name or '(default)'}/{c}": m.storage.why.get(c, "")
            for m in result.materials if m.count for c in m.storage.names(m.layout, FLOAT)}
    out["half_storage"] = entry(
        half, ("float16 channels asked for (BakeOptions.half_channels): float16 where it "
               "holds a channel, float32 where not (compress.choose_storage)") if half
        else "channels stored as float32", materials=[
            m.name or "(default)" for m in result.materials
            if m.count and m.storage.names(m.layout, HALF)],
        channels_float16=half_ch,
        channels_float32=kept, bytes=sum(stored_bytes),
        bytes_float32=float_bytes, bytes_saved=float_bytes - sum(stored_bytes))
    for k, m in enumerate(result.materials):
        name = m.name or "(default)"
        comp = m.compression
        stored = set(m.layout.names)
        per: dict[str, Any] = {}
        for cname in sorted(set(stored) | set(comp.constants) | set(comp.aliases)):
            if cname in stored:
                dtype = m.storage.dtype(cname)
                size = m.layout.channel(cname).size
                err = m.storage.half_error.get(cname)
                per[cname] = entry(True, f"varies over the frame: "
                                   f"{m.storage.why.get(cname, f'stored as {dtype}')}",
                                   scalars=size, dtype=dtype,
                                   bytes=m.count * size * (2 if dtype == HALF else 4),
                                   half_error=None if err is None else float(f"{err:.3g}"))
            elif cname in comp.constants:
                per[cname] = entry(False, "constant over the frame: inlined in the "
                                   "dynamic program")
            else:
                per[cname] = entry(False, f"equal to '{comp.aliases[cname]}': merged")
        why = (f"{m.count} shading samples read {m.layout.scalars} cached scalars"
               if m.count and m.layout.scalars else
               ("its dynamic part reads no cached value" if m.count
                else "no pixel shows it"))
        out[f"material:{name}"] = entry(
            m.count > 0 and m.layout.scalars > 0, why,
            samples=m.count, dynamic=comp.scalars_dynamic, varying=comp.scalars_varying,
            unique=comp.scalars_unique, stored=m.layout.scalars,
            bytes=stored_bytes[k], dtype=m.storage.kind(m.layout),
            scalars_float16=m.storage.scalars(m.layout, HALF),
            scalars_float32=m.storage.scalars(m.layout, FLOAT), compressed=compressed)
        out[f"material:{name}"]["channels"] = per
    return out


# --------------------------------------------------------------------------- shaders


def needed_light_types(scene: SceneSnapshot, background: tuple[float, ...]) -> list[str]:
    """The light types whose light code a scene's bake needs (``WORLD`` for a world
    light), sorted."""
    types = {lt.type for lt in scene.lights}
    if max(background) > 0:
        types.add("WORLD")
    return sorted(types)


def _shader_variants(result: Any) -> dict[str, Any]:
    from ..backends import glsl
    from ..backends.numpy_backend import has_irradiance, has_mis
    from ..closures import GLOSSY_ALPHA, LAMBERT
    from ..lights import light_program_for

    out: dict[str, Any] = {}
    types = needed_light_types(result.scene, result.background)
    for k, m in enumerate(result.materials):
        name = m.name or "(default)"
        lines = None
        if m.count:
            lines = glsl.generate_glsl(m.dynamic, m.layout, f"m{k}").lines
        out[f"kernel:{name}"] = entry(
            m.count > 0, f"shades {m.count} samples against light types "
            f"{', '.join(types) or 'none (emission only)'}" if m.count else "no pixel shows it",
            glsl_lines=lines, ops=m.dynamic.op_count(), light_types=types,
            lambert_per_light=m.dynamic.has_output(LAMBERT),
            glossy_samples_itself=m.dynamic.has_output(GLOSSY_ALPHA))
    for ltype in ("POINT", "SPOT", "AREA", "SUN", "WORLD"):
        present = ltype in types
        users = [lt.name for lt in result.scene.lights if lt.type == ltype]
        why = ("the world lights the scene" if ltype == "WORLD" else
               f"lights {_names(users)}") if present else \
            ("the world is black" if ltype == "WORLD" else f"no {ltype.lower()} light")
        prog = light_program_for(ltype)
        lines = glsl.generate_light_glsl(prog).source.count("\n") + 1 if present else None
        out[f"light:{ltype}"] = entry(present, why, glsl_lines=lines,
                                      closed_form_diffuse=has_irradiance(prog),
                                      combines_glossy_samples=has_mis(prog))
    return out


# --------------------------------------------------------------------------- samples


def _describe(lt: Light) -> str:
    """A light's kind and extent, in the report's words."""
    if lt.type == "AREA":
        return f"{lt.shape.lower()} area light {lt.size:g} x {area_size_y(lt):g}"
    if lt.type == "SUN":
        return f"sun of angle {math.degrees(lt.angle):.3g} deg"
    return f"{lt.type.lower()} light of radius {lt.radius:g}"


def _sample_sets(result: Any) -> dict[str, Any]:
    vs = result.visibility_stats
    out: dict[str, Any] = {}
    out["subpixel"] = entry(True, f"{result.options.spp} subpixel samples per pixel",
                            spp=result.options.spp, passes=vs["passes"],
                            subpixel_samples=vs["subpixel_samples"])
    uses_time = bool(vs.get("uses_time", False))
    out["time"] = entry(uses_time, "something moves over the shutter" if uses_time
                        else "static scene: every pass at the shutter centre",
                        strata=vs["passes"])
    uses_lens = bool(vs.get("uses_lens", False))
    out["lens"] = entry(uses_lens, "depth of field" if uses_lens
                        else "pinhole camera: every pass through the lens centre",
                        strata=vs["passes"])
    for lt in result.scene.lights:
        what, samples = _describe(lt), light_instance(lt, None).samples
        # Several samples where the light has an extent (lights.default_light_samples):
        # its penumbrae and its highlights' shape show it.
        needed = samples > 1
        why = f"{what}: {samples} samples over its shape" if needed else \
            f"{what}: one sample is exact"
        out[f"light:{lt.name}"] = entry(needed, why, samples=samples)
    world = max(result.background) > 0
    out[f"light:{WORLD}"] = entry(world, "the world lights the scene (sampled over the "
                                  "sphere)" if world else "the world is black",
                                  samples=SESSION_WORLD_SAMPLES)
    return out


# --------------------------------------------------------------------------- report


def scene_report(result: Any) -> dict[str, Any]:
    """The needs report of a bake (see the module docstring); JSON-able."""
    return {"format": REPORT_FORMAT, "passes": _passes(result),
            "channels": _channels(result), "shader_variants": _shader_variants(result),
            "sample_sets": _sample_sets(result)}


def absent(report: dict[str, Any], section: str, name: str) -> bool:
    """Whether an entry is not needed and cost nothing (missing entries count as absent)."""
    e = report.get(section, {}).get(name)
    return e is None or (not e["needed"] and not e["cost"])


def _cost_text(cost: dict[str, Any]) -> str:
    parts = []
    for k, v in cost.items():
        if isinstance(v, float):
            v = f"{v:.3g}"
        elif isinstance(v, list):
            v = ",".join(f"{x:.4g}" if isinstance(x, float) else str(x) for x in v) or "-"
        elif isinstance(v, dict):  # names -> details: the names (details are per channel)
            v = ",".join(str(x) for x in v) or "-"
        parts.append(f"{k}={v}")
    return " ".join(parts)


def format_report(report: dict[str, Any], width: int = 28) -> list[str]:
    """The report as table lines: section, entry, needed (yes/no), why, cost."""
    lines = [f"  {'what the scene pays for':{width}} {'needed':6}  why / cost"]
    for section in SECTIONS:
        entries = report.get(section, {})
        if not entries:
            continue
        lines.append(f"  [{section}]")
        for name, e in entries.items():
            cost = _cost_text(e["cost"])
            lines.append(f"    {name[:width - 2]:{width - 2}} {'yes' if e['needed'] else 'no':6}"
                         f"  {e['why']}" + (f"  ({cost})" if cost else ""))
            for cname, ce in e.get("channels", {}).items():  # names are long: own line
                lines.append(f"      channel {cname}: {'yes' if ce['needed'] else 'no'}, "
                             f"{ce['why']}")
    return lines
