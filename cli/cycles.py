"""``lightspeed cycles``: Cycles with settings matched to Lightspeed's."""

from __future__ import annotations

import argparse

from .common import EXIT_OK, CommandError, add_camera_argument, emit, parse_res


def cmd_cycles(args: argparse.Namespace) -> int:
    """Render SCENE with Cycles, settings matched to Lightspeed (direct lighting)."""
    from lightspeed.compiler.cycles import CyclesError, render_cycles

    try:
        report = render_cycles(args.scene, args.output, spp=args.spp,
                               res=parse_res(args.res), seed=args.seed, camera=args.camera)
    except CyclesError as exc:
        raise CommandError(str(exc)) from exc
    emit(args, {"command": "cycles", **report},
          f"wrote {report['output']}: {report['spp']} spp in {report['render_s']:.2f} s")
    return EXIT_OK


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed cycles``."""
    s = sub.add_parser("cycles", parents=parents, help="Cycles with matched settings")
    s.add_argument("scene")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--spp", type=int, default=64)
    s.add_argument("--res", help="WxH (default: the scene's)")
    s.add_argument("--seed", type=int, default=0)
    add_camera_argument(s)
    s.set_defaults(func=cmd_cycles)
