"""``lightspeed reference``: the in-house reference hider, full unspecialized shading."""

from __future__ import annotations

import argparse
import time

from .common import (EXIT_OK, CommandError, add_light_samples_argument, bake_options,
                     bake_progress, emit)
from .render import add_shadow_sampling_argument


TRACERS = ("auto", "gpu", "cpu")
#: ``compiler.reference.WORLD_SAMPLES`` for the help text (the CLI starts without numpy;
#: tests/cli/test_render_reference.py checks the two agree).
HELP_WORLD_SAMPLES = 16


def cmd_reference(args: argparse.Namespace) -> int:
    """The in-house reference: full shading of the same samples, ray-traced shadows.

    Bakes SCENE with the sampling flags, then renders ``compiler.reference.render_reference``
    with the session's light and world sample counts unless ``--light-samples`` /
    ``--world-samples`` say otherwise.  Shadows: ``--tracer auto`` picks what a session
    would (``runtime.gl_device.resolve_shadow_device``: the GLSL tracer on a hardware
    GPU, the CPU tracer, Embree, on a software renderer or without GL), so render and
    reference trace the same rays; lights the GPU tracer cannot trace (transparent
    shadows) always go to the CPU.  The JSON names both.
    """
    from lightspeed.compiler.bake.baker import BakeError, bake
    from lightspeed.compiler.blendfile import load_scene
    from lightspeed.compiler.gl_context import GLError, create_context
    from lightspeed.compiler.imageio import write_image
    from lightspeed.compiler.bake.shadow_sampling import RULES
    from lightspeed.compiler.reference import WORLD_SAMPLES, CpuTracer, render_reference

    for flag, value in (("--light-samples", args.light_samples),
                        ("--world-samples", args.world_samples)):
        if value is not None and value < 1:
            raise CommandError(f"{flag} must be at least 1, got {value}")
    scene = load_scene(args.scene)
    notes: list[str] = []
    ctx = None
    try:
        ctx = create_context()
    except GLError as exc:
        if args.tracer == "gpu":
            raise CommandError(f"--tracer gpu needs an OpenGL 4.3 context: {exc}") from exc
        notes.append(f"no OpenGL 4.3 context ({exc})")
    tracer = None
    try:
        t0 = time.perf_counter()
        try:
            result = bake(scene, bake_options(args), ctx=ctx, progress=bake_progress(args))
        except BakeError as exc:
            raise CommandError(str(exc)) from exc
        t1 = time.perf_counter()
        if ctx is None:
            tracer = CpuTracer.for_bake(result)
        else:
            from lightspeed.runtime.shadow_rays import ShadowRayError
            from lightspeed.runtime.tracers import tracer_for

            try:
                tracer, why = tracer_for(ctx, result, args.tracer)
            except ShadowRayError as exc:  # e.g. a BVH deeper than the shader's stack
                raise CommandError(f"the GPU tracer cannot trace this scene: {exc}") from exc
            notes += why
        stats: dict = {}
        world_samples = args.world_samples if args.world_samples is not None \
            else WORLD_SAMPLES
        img = render_reference(result, result.scene.lights, tracer,
                               light_samples=args.light_samples,
                               world_samples=world_samples, stats=stats,
                               shadow_rule=RULES[args.shadow_sampling])
        t2 = time.perf_counter()
    finally:
        if tracer is not None:
            tracer.release()
        if ctx is not None:
            ctx.release()
    write_image(args.output, img)
    timings = {"visibility_s": t1 - t0, "shadows_s": stats["shadows_s"],
               "shading_s": stats["shading_s"], "total_s": t2 - t0}
    fell_back = sorted(n for n, t in stats["tracers"].items() if t != tracer.name)
    if fell_back:
        notes.append(f"{tracer.name} tracer cannot trace transparent shadows: "
                     f"{', '.join(fell_back)} traced by numpy")
    emit(args, {"command": "reference", "output": args.output, "timings": timings,
                "tracer": tracer.name, "tracers": stats["tracers"],
                "light_samples": args.light_samples,
                "world_samples": world_samples, "shadow_sampling": args.shadow_sampling,
                "shadow_rays": stats["shadow_rays"],
                "shadow_uncertain": stats["shadow_uncertain"],
                "notes": notes, "stats": result.stats()},
         f"wrote {args.output} ({img.shape[1]}x{img.shape[0]}, {tracer.name} tracer) in "
         f"{t2 - t0:.2f} s" + "".join(f"\nnote: {n}" for n in notes))
    return EXIT_OK


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed reference`` (``parents`` carries the sampling flags)."""
    s = sub.add_parser(
        "reference", parents=parents, help="in-house reference hider",
        description="Bake SCENE with the sampling flags and render the in-house reference "
                    "(full, unspecialized shading, ray-traced shadows).  It uses the same "
                    "light and world sample counts as `lightspeed bake` / `lightspeed "
                    "render` unless told otherwise, so `lightspeed render CACHE` (level 3, "
                    "no edit) of a bake with the same flags agrees with it to 1e-4 of the "
                    "image max.")
    s.add_argument("scene")
    s.add_argument("-o", "--output", required=True, help="OUT.exr")
    add_light_samples_argument(s, "; the session's, so `lightspeed render` of a bake with "
                                  "the same flags agrees with this to 1e-4 of the image max")
    s.add_argument("--world-samples", type=int, default=None,
                   help=f"samples of the world light (default: the session's, "
                        f"{HELP_WORLD_SAMPLES})")
    s.add_argument("--tracer", choices=TRACERS, default="auto",
                   help="shadow rays: gpu (the GLSL tracer), cpu (Embree, else the numpy "
                        "BVH), or auto: what `lightspeed render` picks (gpu on a hardware "
                        "GPU, cpu on a software renderer such as llvmpipe or without GL); "
                        "transparent shadows always on the CPU")
    add_shadow_sampling_argument(s)
    s.set_defaults(func=cmd_reference)
