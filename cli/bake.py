"""``lightspeed bake``: compile and bake a scene into a cache directory."""

from __future__ import annotations

import argparse
import os
import time

from .common import (EXIT_OK, CommandError, add_camera_argument, bake_options, bake_progress,
                     emit)


def cmd_bake(args: argparse.Namespace) -> int:
    """Compile and bake SCENE into the cache directory CACHE."""
    from lightspeed.compiler.bake.baker import BakeError, bake
    from lightspeed.compiler.gl_context import GLError
    from lightspeed.compiler.bake.cache_io import write_bake
    from lightspeed.compiler.blendfile import load_scene

    t0 = time.perf_counter()
    scene = _load(args.scene, args.camera, load_scene)
    t1 = time.perf_counter()
    try:
        result = bake(scene, bake_options(args), progress=bake_progress(args))
    except (BakeError, GLError) as exc:  # incl. a resolution the GL device cannot hold
        raise CommandError(str(exc)) from exc
    result.timings["load_s"] = t1 - t0
    t2 = time.perf_counter()
    write_bake(result, args.output)
    result.timings["write_s"] = time.perf_counter() - t2
    st = result.stats()
    out = {"command": "bake", "scene": args.scene, "cache": args.output, "stats": st,
           "timings": result.timings, "diagnostics": result.diagnostics}
    text = (f"baked {args.output}: {st['resolution'][0]}x{st['resolution'][1]}, "
            f"{st['passes']} passes, {st['shading_samples_kept']} shading samples "
            f"({st['shading_samples_diced']} diced), {st['ifb_entries']} IFB entries for "
            f"{st['subpixel_samples']} subpixel samples, {len(st['materials'])} materials "
            f"in {result.timings['total_s']:.2f} s")
    text += "".join(f"\nwarning: {d}" for d in result.diagnostics)
    emit(args, out, text)
    return EXIT_OK


def _load(path: str, camera: str | None, load_scene):
    """The scene at ``path``.  A USD stage is seen through ``camera`` (a prim path) when
    given, as ``lightspeed cycles --camera`` renders it, and refused without a camera,
    as Cycles refuses Blender's import of it (a default view would bake something the
    artist never framed)."""
    is_usd = os.path.splitext(path)[1].lower() in (".usd", ".usda", ".usdc", ".usdz")
    if camera is not None and not is_usd:
        raise CommandError(f"{path}: --camera applies to USD stages only")
    if not is_usd:
        return load_scene(path)
    if not os.path.exists(path):
        raise CommandError(f"{os.path.abspath(path)}: no such file")
    from lightspeed.compiler.usd import read_usd
    from lightspeed.compiler.usd.foreign import stage_camera

    if stage_camera(path, camera) is None:  # a --camera that is no camera raises here
        raise CommandError(f"{path}: the USD stage has no camera, so there is no view to "
                           f"bake; add a UsdGeom.Camera prim to the stage (its first "
                           f"camera, or the RenderSettings' camera, is used)")
    return read_usd(path, camera=camera)


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed bake`` (``parents`` carries the bake-options flags)."""
    s = sub.add_parser("bake", parents=parents, help="compile and bake a scene's caches")
    s.add_argument("scene")
    s.add_argument("-o", "--output", required=True, help="cache directory")
    add_camera_argument(s)
    s.set_defaults(func=cmd_bake)
