"""A bake to and from its cache directory (``cache.py`` does the atomic, checked I/O).

What is stored (DESIGN.md section 3): the manifest (format, scene and option hashes,
camera, resolution, channel layouts, refinement prefixes, statistics, timings, and what
the scene needs), the deep framebuffer (one array per material), the indirect
framebuffer (CSR arrays and the coarse levels), the per-pixel coverage and background
weights as OpenEXR images, every material's dynamic and lowered programs as IR JSON and
its generated GLSL, the light GLSL, the computation graph, and the scene snapshot (so
the reference and the shadow geometry can be rebuilt from the cache alone).
"""

from __future__ import annotations

import tempfile
from typing import Any

import numpy as np

from .. import ir_json
from ..backends import glsl
from ..lights import light_program_for
from ..passes.split import ChannelLayout
from ..scene import SceneSnapshot
from .baker import BakeOptions, BakeResult, MaterialBake
from .cache import CacheContents, CacheError, options_hash, read_cache, write_cache
from .compress import Compression
from .graphgen import scene_graph
from .ifb import LEVELS, IndirectFramebuffer
from .needs import needed_light_types, scene_report


def _image(a: np.ndarray, w: int, h: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    return a.reshape(h, w, 1) if a.ndim == 1 else a.reshape(h, w, a.shape[-1])


def _snapshot_bytes(scene: SceneSnapshot) -> bytes:
    with tempfile.NamedTemporaryFile(suffix=".lssnap") as f:
        scene.save(f.name)
        return open(f.name, "rb").read()


def _snapshot_from(data: bytes) -> SceneSnapshot:
    with tempfile.NamedTemporaryFile(suffix=".lssnap") as f:
        f.write(data)
        f.flush()
        return SceneSnapshot.load(f.name)


def needs(result: BakeResult) -> dict[str, Any]:
    """What the scene needed, pass by pass (and so what was computed and stored)."""
    scene = result.scene
    vs = result.visibility_stats
    shadow_lights = [lt.name for lt in scene.lights if lt.cast_shadow]
    return {
        "transparency_layers": vs["layers"] > 1,
        "colored_transparency": result.ifb.colored,
        "time_samples": bool(vs.get("uses_time", False)),
        "lens_samples": bool(vs.get("uses_lens", False)),
        "shadow_passes": shadow_lights,
        "no_shadow_pass": [lt.name for lt in scene.lights if not lt.cast_shadow],
        "light_linking": [lt.name for lt in scene.lights if lt.receivers is not None],
        "shadow_linking": [lt.name for lt in scene.lights if lt.blockers is not None],
        "world_light": max(result.background) > 0,
        "materials": [m.name or "(default)" for m in result.materials],
        "textures": sorted({n.attr("image") for m in result.materials for n in m.static.nodes
                            if n.op == "tex2d"}),
        # Per pass, channel, shader variant and sample set: needed or not, why, cost.
        "report": scene_report(result),
    }


def write_bake(result: BakeResult, path: str) -> None:
    """Write a bake's cache directory atomically."""
    w, h = result.width, result.height
    ifb = result.ifb
    arrays: dict[str, np.ndarray] = {
        "ifb_offsets": ifb.offsets, "ifb_sample": ifb.sample, "ifb_weight": ifb.weight,
        "sample_instance": result.sample_instance, "sample_triangle": result.sample_triangle,
        "sample_bary": result.sample_bary,
    }
    for k in range(LEVELS - 1):
        arrays[f"level{k}_sample"] = ifb.level_sample[k]
        arrays[f"level{k}_weight"] = ifb.level_weight[k]
        arrays[f"level{k}_background"] = ifb.level_background[k]
    docs: dict[str, Any] = {}
    shaders: dict[str, str] = {}
    if len(result.tiles) > 1:  # only oversized caches are tiled
        for k, t in enumerate(result.tiles):
            arrays[f"tile{k}_samples"] = t.samples
    tiles = [{"rect": [t.x0, t.y0, t.x1, t.y1], "entries": t.entries,
              "samples": int(len(t.samples))} for t in result.tiles]
    materials = []
    for k, m in enumerate(result.materials):
        arrays[f"dfb_{k}"] = m.channels
        docs[f"material{k}_dynamic"] = ir_json.program_to_json(m.dynamic)
        docs[f"material{k}_lowered"] = ir_json.program_to_json(m.lowered)
        docs[f"material{k}_static"] = ir_json.program_to_json(m.static)
        module = glsl.generate_glsl(m.dynamic, m.layout, f"m{k}")
        shaders[f"material{k}"] = module.source
        materials.append({
            "index": k, "name": m.name, "layout": m.layout.to_json(), "start": m.start,
            "count": m.count, "prefix": m.prefix, "opaque": m.opaque,
            "dynamic_params": sorted(m.dynamic_params),
            "compression": {"constants": m.compression.constants,
                            "aliases": m.compression.aliases, **m.compression.report()},
            "channel_dtype": str(m.channels.dtype), "diagnostics": m.diagnostics})
    for ltype in needed_light_types(result.scene, result.background):  # no unused types
        shaders[f"light_{ltype.lower()}"] = glsl.generate_light_glsl(
            light_program_for(ltype)).source
    scene_hash = result.scene.content_hash()
    manifest = {
        "kind": "lightspeed-bake",
        "scene_hash": scene_hash,
        "options": result.options.to_json(),
        "options_hash": options_hash(result.options.to_json()),
        "resolution": [w, h],
        "film_transparent": bool(result.scene.render.film_transparent),
        "camera": {"name": result.scene.camera.name, "type": result.scene.camera.type,
                   "matrix_world": np.asarray(result.scene.camera.matrix_world).tolist()},
        "background": list(result.background),
        "instances": list(result.instances),
        "materials": materials,
        "lights": [lt.name for lt in result.scene.lights],
        "ifb": {"entries": ifb.entries, "colored": ifb.colored, "prefix": ifb.prefix},
        "tiles": tiles,
        "stats": result.stats(),
        "needs": needs(result),
        "timings": result.timings,
        "diagnostics": result.diagnostics,
    }
    images = {"alpha": _image(1.0 - (ifb.background if ifb.background.ndim == 1
                                      else ifb.background.mean(axis=1)), w, h),
              "background_weight": _image(ifb.background, w, h)}
    write_cache(path, CacheContents(manifest=manifest, arrays=arrays, images=images,
                                    shaders=shaders, docs=docs,
                                    blobs={"scene.lssnap": _snapshot_bytes(result.scene)},
                                    graph=scene_graph(result)))


def load_bake(path: str, scene_hash: str | None = None,
              options: BakeOptions | None = None) -> BakeResult:
    """Load a cache written by :func:`write_bake` (stale or damaged caches raise)."""
    want_opt = options_hash(options.to_json()) if options is not None else None
    c: CacheContents = read_cache(path, scene_hash=scene_hash, options_hash=want_opt)
    m = c.manifest
    if m.get("kind") != "lightspeed-bake":
        raise CacheError(f"{path}: not a Lightspeed bake cache")
    w, h = m["resolution"]
    a = c.arrays
    bg = c.images["background_weight"].reshape(w * h, -1)
    bg = bg[:, 0] if bg.shape[1] == 1 else bg
    ifb = IndirectFramebuffer(
        width=w, height=h, offsets=a["ifb_offsets"], sample=a["ifb_sample"],
        weight=a["ifb_weight"], background=bg,
        level_sample=[a[f"level{k}_sample"] for k in range(LEVELS - 1)],
        level_weight=[a[f"level{k}_weight"] for k in range(LEVELS - 1)],
        level_background=[a[f"level{k}_background"] for k in range(LEVELS - 1)],
        prefix=list(m["ifb"]["prefix"]), order=np.arange(len(a["sample_triangle"])),
        group_offsets=np.array([x["start"] for x in m["materials"]]
                               + [len(a["sample_triangle"])], dtype=np.int64),
        group_prefix=np.array([x["prefix"] for x in m["materials"]], dtype=np.int64)
        .reshape(len(m["materials"]), LEVELS))
    mats = []
    for x in m["materials"]:
        k = x["index"]
        comp = Compression(constants=x["compression"]["constants"],
                           aliases=x["compression"]["aliases"],
                           scalars_dynamic=x["compression"]["dynamic"],
                           scalars_varying=x["compression"]["varying"],
                           scalars_unique=x["compression"]["unique"])
        layout = ChannelLayout.from_json(x["layout"])
        comp.kept = list(layout.names)
        mats.append(MaterialBake(
            name=x["name"], lowered=ir_json.program_from_json(c.docs[f"material{k}_lowered"]),
            static=ir_json.program_from_json(c.docs[f"material{k}_static"]),
            dynamic_params=frozenset(x["dynamic_params"]),
            dynamic=ir_json.program_from_json(c.docs[f"material{k}_dynamic"]),
            layout=layout, compression=comp, channels=a[f"dfb_{k}"], start=x["start"],
            count=x["count"], prefix=list(x["prefix"]), opaque=x["opaque"],
            diagnostics=list(x.get("diagnostics", []))))
    scene = _snapshot_from(c.blobs["scene.lssnap"])
    opts = m["options"]
    options_obj = BakeOptions(**{**opts, "dynamic": tuple(opts["dynamic"]),
                                 "resolution": tuple(opts["resolution"])
                                 if opts["resolution"] else None})
    vs = dict(m["stats"])
    vis_stats = {"subpixel_samples": vs["subpixel_samples"], "passes": vs["passes"],
                 "layers": vs["layers"], "hits": vs["hits"],
                 "uses_time": vs.get("time_samples", False),
                 "uses_lens": vs.get("lens_samples", False),
                 "diced_samples": vs["shading_samples_diced"],
                 "raw_entries": vs["ifb_entries_raw"]}
    result = BakeResult(scene=scene, options=options_obj, visibility_stats=vis_stats,
                        ifb=ifb, materials=mats, sample_instance=a["sample_instance"],
                        sample_triangle=a["sample_triangle"], sample_bary=a["sample_bary"],
                        instances=tuple(m["instances"]), background=tuple(m["background"]),
                        timings=dict(m["timings"]), diagnostics=list(m["diagnostics"]))
    from .tiles import Tile

    tl = m.get("tiles", [])
    result.tiles = [Tile(*t["rect"], a[f"tile{k}_samples"] if len(tl) > 1
                         else np.arange(len(a["sample_triangle"])), t["entries"])
                    for k, t in enumerate(tl)]
    result.manifest = m  # type: ignore[attr-defined]
    result.shaders = c.shaders  # type: ignore[attr-defined]
    result.graph = c.graph  # type: ignore[attr-defined]
    return result

