"""``lightspeed render``: relight a cache with edits and write one refinement level."""

from __future__ import annotations

import argparse

from .common import EXIT_OK, CommandError, add_light_samples_argument, emit, parse_set


def add_shadow_device_argument(p: argparse.ArgumentParser) -> None:
    """``--shadow-device auto|cpu|gpu`` (``Session(shadow_device=)``), for every
    relighting command."""
    p.add_argument("--shadow-device", choices=("auto", "cpu", "gpu"), default="auto",
                   help="where the GL backend traces shadow rays: cpu (Embree, else the "
                        "numpy BVH; the visibility is uploaded) or gpu (the GLSL tracer); "
                        "auto: cpu when the GL device is a software renderer such as "
                        "llvmpipe and Embree is installed, else gpu.  The numpy backend "
                        "always traces on the CPU")


def add_shadow_sampling_argument(p: argparse.ArgumentParser) -> None:
    """``--shadow-sampling adaptive|full`` (``compiler.bake.shadow_sampling.RULES``),
    for every command that traces shadows at the full level."""
    from lightspeed.compiler.bake.shadow_sampling import RULES

    p.add_argument("--shadow-sampling", choices=tuple(RULES), default=next(iter(RULES)),
                   help="adaptive: every light sample of a soft light only where its first "
                        "quarter disagrees, near such samples, or where the light "
                        "straddles the horizon (the others take the agreed value); full: "
                        "every sample everywhere (the unbiased check); default adaptive")


def cmd_render(args: argparse.Namespace) -> int:
    """Relight a cache with edits and write one refinement level."""
    from lightspeed.runtime.session import NeedsRebake, Session, SessionError

    from lightspeed.compiler.bake.cache import CacheError
    from lightspeed.compiler.imageio import write_image

    try:
        session = Session(args.cache, backend=args.backend, light_samples=args.light_samples,
                          shadow_mode=args.shadows, shadow_device=args.shadow_device,
                          adaptive_shadows=args.shadow_sampling == "adaptive")
    except (CacheError, SessionError) as exc:
        raise CommandError(str(exc)) from exc
    try:
        for text in args.set:
            owner, prop, val = parse_set(text)
            if owner in session.lights or "." not in owner:  # lights: "Name.prop"
                session.set_light(owner, **{prop: val})
            else:
                session.set_material_input(f"{owner}.{prop}", val)
        result = session.render(args.level)
    except (SessionError, NeedsRebake) as exc:
        raise CommandError(str(exc)) from exc
    finally:
        session.release()
    write_image(args.output, result.image)
    note = f"\nnote: {session.backend_note}" if session.backend_note else ""
    emit(args, {"command": "render", "output": args.output, "level": result.level,
                 "backend": session.backend, "backend_note": session.backend_note,
                 "shadows": args.shadows, "shadow_device": session.shadow_device,
                 "shadow_sampling": args.shadow_sampling,
                 "timings": result.timings,
                 "stats": session.stats, "nodes_run": session.graph.trail},
          f"wrote {args.output} (level {result.level}, {session.backend}, shadow rays on "
          f"the {session.shadow_device.upper()}) in "
          f"{result.timings['total_s'] * 1000:.1f} ms{note}")
    return EXIT_OK


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed render``."""
    s = sub.add_parser("render", parents=parents, help="relight from a cache")
    s.add_argument("cache")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--level", type=int, choices=range(4), default=3,
                   help="0: 4x4 blocks, 1: 2x2, 2: one entry per pixel, 3: full")
    s.add_argument("--set", action="append", default=[],
                   help='"Light.prop=value" or "Material.Node.Input=value" (repeatable)')
    s.add_argument("--backend", choices=("auto", "gl", "numpy"), default="auto",
                   help="auto: GL when an OpenGL 4.3 context can be made, else numpy")
    s.add_argument("--shadows", choices=("rays", "maps"), default="rays",
                   help="ray-traced shadows through the bake's BVH, or shadow maps")
    add_shadow_device_argument(s)
    add_shadow_sampling_argument(s)
    add_light_samples_argument(s)
    s.set_defaults(func=cmd_render)
