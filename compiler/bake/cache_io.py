"""A bake to and from its cache directory (``cache.py`` does the atomic, checked I/O).

What is stored (DESIGN.md section 3): the manifest (format, scene and option hashes,
camera, resolution, channel layouts and per-channel storage types, refinement prefixes,
statistics, timings, and what the scene needs), the deep framebuffer (per material its
float32 channels in ``dfb_k`` and, with half storage, its float16 channels in
``dfb_k_f16``; loading joins them into one float32 ``(n, k)`` array), the indirect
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
from .compress import FLOAT, HALF, ChannelStorage, Compression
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


def load_material_channels(path: str, x: dict[str, Any], layout: ChannelLayout,
                           arrays: dict[str, np.ndarray]
                           ) -> tuple[ChannelStorage, np.ndarray]:
    """A material's storage and its float32 ``(n, k)`` channel view from the cache
    (``x`` its manifest entry, ``arrays`` the cache's arrays); a mismatch raises
    :class:`CacheError` ("bake again").

    Caches written before per-channel storage have no ``channel_storage``: their one
    array ``dfb_k`` is all float32 or all float16 (``channel_dtype``), and loads as such.
    """
    k, n = x["index"], int(x["count"])
    where = f"{path}: material '{x['name'] or '(default)'}'"
    if f"dfb_{k}" not in arrays:
        raise CacheError(f"{where}: its channels (arrays/dfb_{k}.npy) are not listed; "
                         f"bake again")
    if "channel_storage" not in x:  # written before per-channel storage
        a = arrays[f"dfb_{k}"]
        dtype = str(a.dtype)
        if dtype not in (HALF, FLOAT) or a.shape != (n, layout.scalars):
            raise CacheError(f"{where}: channels are {dtype} {a.shape}, the layout needs "
                             f"{(n, layout.scalars)} float16 or float32; bake again")
        storage = ChannelStorage.uniform(layout, dtype, f"stored as {dtype} (cache written "
                                         f"before per-channel storage)")
        return storage, np.ascontiguousarray(a, dtype=np.float32)
    try:
        storage = ChannelStorage.from_json(x["channel_storage"])
        unknown = sorted(set(storage.dtypes) - set(layout.names))
        if unknown:
            raise ValueError(f"storage names channel '{unknown[0]}', not in the layout")
        half = arrays.get(f"dfb_{k}_f16", np.zeros((n, 0), np.float16))
        return storage, storage.join(layout, half, arrays[f"dfb_{k}"], n)
    except (KeyError, TypeError, ValueError) as exc:
        raise CacheError(f"{where}: channel storage does not match its arrays ({exc}); "
                         f"bake again") from exc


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
        # Per-channel storage: the float32 channels in ``dfb_k`` (all of them when half
        # storage is off, as before), the float16 ones in ``dfb_k_f16`` (only if any).
        half, full = m.storage.split(m.layout, m.channels)
        arrays[f"dfb_{k}"] = full
        if half.shape[1]:
            arrays[f"dfb_{k}_f16"] = half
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
            "channel_dtype": m.storage.kind(m.layout),
            "channel_storage": m.storage.to_json(), "diagnostics": m.diagnostics})
    for ltype in needed_light_types(result.scene, result.background):  # no unused types
        shaders[f"light_{ltype.lower()}"] = glsl.generate_light_glsl(
            light_program_for(ltype)).source
    translucency = None
    if getattr(result, "translucency", None) is not None:  # issue #16: only when needed
        from .translucency import to_cache

        t_arrays, t_docs, translucency = to_cache(result.translucency)
        arrays.update(t_arrays)
        docs.update(t_docs)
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
        "translucency": translucency,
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
        storage, channels = load_material_channels(path, x, layout, a)
        mats.append(MaterialBake(
            name=x["name"], lowered=ir_json.program_from_json(c.docs[f"material{k}_lowered"]),
            static=ir_json.program_from_json(c.docs[f"material{k}_static"]),
            dynamic_params=frozenset(x["dynamic_params"]),
            dynamic=ir_json.program_from_json(c.docs[f"material{k}_dynamic"]),
            layout=layout, compression=comp, channels=channels, start=x["start"],
            count=x["count"], prefix=list(x["prefix"]), opaque=x["opaque"],
            diagnostics=list(x.get("diagnostics", [])), storage=storage))
    scene = _snapshot_from(c.blobs["scene.lssnap"])
    opts = m["options"]
    opts = {"ifb_min_weight": 0.0, **opts}  # caches from before pruning are exact
    options_obj = BakeOptions(**{**opts, "dynamic": tuple(opts["dynamic"]),
                                 "resolution": tuple(opts["resolution"])
                                 if opts["resolution"] else None})
    vs = dict(m["stats"])
    vis_stats = {"subpixel_samples": vs["subpixel_samples"], "passes": vs["passes"],
                 "layers": vs["layers"], "hits": vs["hits"],
                 "uses_time": vs.get("time_samples", False),
                 "uses_lens": vs.get("lens_samples", False),
                 "diced_samples": vs["shading_samples_diced"],
                 "raw_entries": vs["ifb_entries_raw"],
                 "ifb_pruned": vs.get("ifb_entries_pruned", 0),
                 "ifb_pruned_max_fraction": vs.get("ifb_pruned_max_fraction", 0.0)}
    result = BakeResult(scene=scene, options=options_obj, visibility_stats=vis_stats,
                        ifb=ifb, materials=mats, sample_instance=a["sample_instance"],
                        sample_triangle=a["sample_triangle"], sample_bary=a["sample_bary"],
                        instances=tuple(m["instances"]), background=tuple(m["background"]),
                        timings=dict(m["timings"]), diagnostics=list(m["diagnostics"]),
                        profile=dict(m.get("stats", {}).get("profile", {})))
    from .tiles import Tile

    tl = m.get("tiles", [])
    result.tiles = [Tile(*t["rect"], a[f"tile{k}_samples"] if len(tl) > 1
                         else np.arange(len(a["sample_triangle"])), t["entries"])
                    for k, t in enumerate(tl)]
    from .translucency import from_cache

    result.translucency = from_cache(a, c.docs, m.get("translucency"))
    result.manifest = m  # type: ignore[attr-defined]
    result.shaders = c.shaders  # type: ignore[attr-defined]
    result.graph = c.graph  # type: ignore[attr-defined]
    return result

