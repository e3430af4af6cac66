"""``lightspeed serve``: the compiler service, whose flags and server live in
:mod:`lightspeed.compiler.service.server` (defined once there)."""

from __future__ import annotations

import argparse

from .common import CommandError


def cmd_serve(args: argparse.Namespace) -> int:
    """Run the compiler service (loopback only) until it is shut down."""
    from lightspeed.compiler.service.client import ServiceError
    from lightspeed.compiler.service.server import serve

    try:
        return serve(args.host, args.port, args.shader_cache, args.max_jobs,
                     getattr(args, "watch_stdin", False))
    except ServiceError as exc:
        raise CommandError(str(exc)) from exc


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed serve`` with the service's own flags."""
    from lightspeed.compiler.service.server import add_arguments

    s = sub.add_parser("serve", parents=parents, help="the compiler service (loopback)")
    add_arguments(s)
    s.set_defaults(func=cmd_serve)
