"""``lightspeed reference``: the in-house reference hider, full unspecialized shading."""

from __future__ import annotations

import argparse
import time

from .common import EXIT_OK, CommandError, bake_options, bake_progress, emit


def cmd_reference(args: argparse.Namespace) -> int:
    """The in-house reference: full shading of the same samples, ray-traced shadows."""
    from lightspeed.compiler.bake import shade
    from lightspeed.compiler.bake.baker import BakeError, bake
    from lightspeed.compiler.blendfile import load_scene
    from lightspeed.compiler.imageio import write_image

    scene = load_scene(args.scene)
    t0 = time.perf_counter()
    try:
        result = bake(scene, bake_options(args), progress=bake_progress(args))
    except BakeError as exc:
        raise CommandError(str(exc)) from exc
    t1 = time.perf_counter()
    lights = shade.scene_lights(result.scene, args.light_samples, result.background,
                                args.world_samples)
    vis = shade.sample_visibility(result, lights)
    t2 = time.perf_counter()
    img = shade.gather(result, shade.reference_colors(result, lights, vis))
    t3 = time.perf_counter()
    write_image(args.output, img)
    timings = {"visibility_s": t1 - t0, "shadows_s": t2 - t1, "shading_s": t3 - t2}
    emit(args, {"command": "reference", "output": args.output, "timings": timings,
                 "stats": result.stats()},
          f"wrote {args.output} ({img.shape[1]}x{img.shape[0]}) in {t3 - t0:.2f} s")
    return EXIT_OK


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed reference`` (``parents`` carries the sampling flags)."""
    s = sub.add_parser("reference", parents=parents, help="in-house reference hider")
    s.add_argument("scene")
    s.add_argument("-o", "--output", required=True, help="OUT.exr")
    s.add_argument("--light-samples", type=int, default=64,
                   help="samples over each light's shape")
    s.add_argument("--world-samples", type=int, default=256)
    s.set_defaults(func=cmd_reference)
