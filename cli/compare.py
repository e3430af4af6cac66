"""``lightspeed compare``: error metrics between two images, and a heat map."""

from __future__ import annotations

import argparse

from .common import EXIT_OK, CommandError, emit


def cmd_compare(args: argparse.Namespace) -> int:
    """Error metrics of image A against reference B, and an optional heat map."""
    from lightspeed.compiler.imageio import read_image, write_image
    from lightspeed.compiler.metrics import compare_images, heatmap

    a, b = read_image(args.a), read_image(args.b)
    try:
        result = compare_images(a, b)
    except ValueError as exc:
        raise CommandError(f"{args.a} vs {args.b}: {exc}") from exc
    if args.heatmap:
        write_image(args.heatmap, heatmap(a, b, args.heatmap_scale))
        result["heatmap"] = args.heatmap
    text = "  ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}"
                     for k, v in result.items())
    emit(args, {"command": "compare", "a": args.a, "b": args.b, **result}, text)
    return EXIT_OK


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed compare``."""
    s = sub.add_parser("compare", parents=parents, help="error metrics between images")
    s.add_argument("a")
    s.add_argument("b")
    s.add_argument("--heatmap", help="write the 8-bit error heat map (PNG)")
    s.add_argument("--heatmap-scale", type=float, default=10.0,
                   help="error (percent of 8-bit max) shown as white")
    s.set_defaults(func=cmd_compare)
