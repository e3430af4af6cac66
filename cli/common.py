"""What every ``lightspeed`` command shares: exit codes, the user-facing error, output
(text or ``--json``), and the parsing of resolution and ``--set`` values."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2  # a bad flag or value (argparse's own code)


class CommandError(Exception):
    """A user-facing failure: printed as one line, exit status 1."""


def emit(args: argparse.Namespace, result: dict[str, Any], text: str) -> None:
    """Print ``result`` as one JSON object (``--json``) or ``text``."""
    if getattr(args, "json", False):
        print(json.dumps(result, indent=None, sort_keys=True, default=str))
    else:
        print(text)


def parse_res(text: str | None) -> tuple[int, int] | None:
    """``"WxH"`` -> (width, height); None for an empty value (CommandError otherwise)."""
    if not text:
        return None
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError as exc:
        raise CommandError(f"--res {text!r}: expected WxH, e.g. 960x540") from exc


def parse_set(text: str) -> tuple[str, str, object]:
    """``"Light.prop=value"`` or ``"Material.Node.Input=value"`` -> (owner, prop, value)."""
    if "=" not in text:
        raise CommandError(f"--set {text!r}: expected NAME.PROPERTY=VALUE")
    lhs, value = text.split("=", 1)
    if "." not in lhs:
        raise CommandError(f"--set {text!r}: expected NAME.PROPERTY=VALUE")
    owner, prop = lhs.rsplit(".", 1)
    parts = [p.strip() for p in value.split(",")]
    try:
        val: object = float(parts[0]) if len(parts) == 1 else tuple(float(p) for p in parts)
    except ValueError:
        val = value.strip()
    return owner, prop, val


def write_scene(snapshot: Any, out: str) -> None:
    """Write a snapshot as USD or ``.lssnap`` by the suffix of ``out``."""
    suffix = Path(out).suffix.lower()
    if suffix in (".usd", ".usda", ".usdc"):
        from lightspeed.compiler.usd import write_usd

        write_usd(snapshot, out)
    elif suffix == ".lssnap":
        snapshot.save(out)
    else:
        raise CommandError(f"{out}: unknown output type '{suffix}' (use .usd, .usda, "
                           f".usdc or .lssnap)")


def bake_progress(args: argparse.Namespace):
    """A bake progress callback printing to stderr (None with ``--json``)."""
    if getattr(args, "json", False):
        return None
    return lambda what, frac: print(f"  [{frac * 100:3.0f}%] {what}", file=sys.stderr)


def bake_options(args: argparse.Namespace):
    """BakeOptions from the sampling flags."""
    from lightspeed.compiler.bake.baker import BakeOptions

    return BakeOptions(spp=args.spp, shading_rate=args.shading_rate, seed=args.seed,
                       max_layers=args.max_layers,
                       opacity_threshold=args.opacity_threshold,
                       dynamic=tuple(args.dynamic or ()), resolution=parse_res(args.res),
                       half_channels=getattr(args, "half", False),
                       memory_budget_mb=args.memory_budget,
                       ifb_min_weight=args.ifb_min_weight)


def sampling_parser() -> argparse.ArgumentParser:
    """The bake's sampling flags, shared by every command that bakes."""
    sampling = argparse.ArgumentParser(add_help=False)
    sampling.add_argument("--res", help="WxH (default: the scene's)")
    sampling.add_argument("--spp", type=int, default=16, help="subpixel samples (passes)")
    sampling.add_argument("--shading-rate", type=float, default=1.0,
                          help="pixels per micro-polygon edge; 0: one sample per hit")
    sampling.add_argument("--max-layers", type=int, default=8, help="transparency depth")
    sampling.add_argument("--opacity-threshold", type=float, default=0.996)
    sampling.add_argument("--seed", type=int, default=0)
    sampling.add_argument("--dynamic", action="append", default=[],
                          help='editable material input "Mat.Node.Input" (repeatable)')
    sampling.add_argument("--memory-budget", type=float, default=1024.0,
                          help="MB; larger caches are cut into screen tiles")
    sampling.add_argument("--ifb-min-weight", type=float, default=1e-4,
                          help="prune IFB entries lighter than this share of their "
                               "pixel's weight (0: exact)")
    return sampling
