"""The ``lightspeed`` command line (DESIGN.md section 4): the parser and the entry point.

Each command is its own module with ``add_parser(sub, parents)`` and its ``cmd_*``
function; this module only assembles them.  Every command takes ``--json`` and then prints
one JSON object on stdout.  Scene files are read through
:func:`lightspeed.compiler.blendfile.load_scene`, which runs Blender in a subprocess for
``.blend`` files, so the command line never imports bpy.
"""

from __future__ import annotations

import argparse
import json
import sys

from . import bake, bench, compare, cycles, demo, export, info, reference, render, serve
from .common import EXIT_ERROR, CommandError, sampling_parser

#: The command modules, in the order ``lightspeed --help`` lists them.
COMMANDS = (demo, export, bake, render, reference, cycles, compare, bench, serve, info)
#: Commands that bake, and so take the sampling flags.
BAKING = (bake, reference)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``lightspeed`` command."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--json", action="store_true",
                        help="print one machine-readable JSON object on stdout")
    sampling = sampling_parser()
    p = argparse.ArgumentParser(prog="lightspeed", description=(
        "Lightspeed for Blender: automatic interactive lighting preview."))
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.add_parser(sub, [common, sampling] if module in BAKING else [common])
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lightspeed`` console script."""
    from lightspeed.compiler.scene import SnapshotError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (CommandError, SnapshotError, OSError) as exc:
        msg = str(exc)
        if getattr(args, "json", False):
            print(json.dumps({"command": args.command, "error": msg}))
        else:
            print(f"lightspeed {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
