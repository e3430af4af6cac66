"""``lightspeed export``: a scene to USD or a snapshot file."""

from __future__ import annotations

import argparse
import os
import time

from .common import EXIT_OK, emit, write_scene


def cmd_export(args: argparse.Namespace) -> int:
    """SCENE (.blend, USD or .lssnap) to USD or a snapshot file."""
    from lightspeed.compiler.blendfile import load_scene

    t0 = time.perf_counter()
    snap = load_scene(args.scene, frame=args.frame)
    t1 = time.perf_counter()
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    write_scene(snap, args.output)
    t2 = time.perf_counter()
    summary = snap.summary()
    result = {"command": "export", "scene": args.scene, "output": args.output,
              "summary": summary, "timings": {"load_s": t1 - t0, "write_s": t2 - t1}}
    lines = [f"wrote {args.output}: {summary['instances']} instances, "
             f"{summary['triangles']} triangles, {summary['lights']} lights, "
             f"{len(summary['materials'])} materials ({t1 - t0:.2f} s load, "
             f"{t2 - t1:.2f} s write)"]
    lines += [f"warning: {d}" for d in snap.diagnostics]
    emit(args, result, "\n".join(lines))
    return EXIT_OK


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed export``."""
    s = sub.add_parser("export", parents=parents,
                       help="export a .blend (or USD) to USD or a snapshot")
    s.add_argument("scene", help=".blend, .usd/.usda/.usdc or .lssnap")
    s.add_argument("-o", "--output", required=True, help="OUT.usd, .usda, .usdc or .lssnap")
    s.add_argument("--frame", type=int, default=None, help="frame to export")
    s.set_defaults(func=cmd_export)
