"""What every ``lightspeed`` command shares: exit codes, the user-facing error, output
(text or ``--json``), and the parsing of resolution and ``--set`` values."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping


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


def parse_res(text: str | tuple[int, int] | None) -> tuple[int, int] | None:
    """``"WxH"`` -> (width, height); None for an empty value (CommandError otherwise).

    A resolution the flags already parsed (a pair) is returned as it is."""
    if not text:
        return None
    if isinstance(text, (tuple, list)):
        return int(text[0]), int(text[1])
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError as exc:
        raise CommandError(f"--res {text!r}: expected WxH, e.g. 960x540") from exc


def add_camera_argument(parser: argparse.ArgumentParser) -> None:
    """``--camera PRIM``, the scene camera of a USD stage (the one definition of the
    option, shared by every command that reads a stage through its camera)."""
    parser.add_argument("--camera", metavar="PRIM",
                        help="USD stages: the camera's prim path (default: the "
                             "RenderSettings' camera, else the stage's first camera)")


def add_light_samples_argument(parser: argparse.ArgumentParser, note: str = "") -> None:
    """``--light-samples N``, samples over each light's shape (the one definition of the
    option; its default is ``compiler.lights.default_light_samples``)."""
    from lightspeed.compiler.lights import LIGHT_SAMPLES_HELP

    parser.add_argument("--light-samples", type=int, default=None,
                        help=LIGHT_SAMPLES_HELP + note)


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


def _flag_type(spec: Any) -> Callable[[str], Any]:
    """An argparse ``type=`` for one schema option: parses and range-checks the text, so
    a bad value exits 2 with the schema's message (``argument --spp: -3 is outside
    1..4096``)."""
    from lightspeed.compiler.bake.options import OptionError

    def parse(text: str) -> Any:
        try:
            if spec.kind == "int":
                try:
                    value: Any = int(text)
                except ValueError:
                    raise argparse.ArgumentTypeError(
                        f"expected an integer, got {text!r}") from None
            elif spec.kind == "float":
                try:
                    value = float(text)
                except ValueError:
                    raise argparse.ArgumentTypeError(
                        f"expected a number, got {text!r}") from None
            elif spec.kind == "resolution":
                try:
                    w, h = text.lower().split("x")
                    value = (int(w), int(h))
                except ValueError:
                    raise argparse.ArgumentTypeError(
                        f"expected WxH, e.g. 960x540, got {text!r}") from None
            else:  # one "Material.Node.Input" of a repeatable flag
                return spec.check((text,))[0]
            return spec.check(value)
        except OptionError as exc:
            raise argparse.ArgumentTypeError(exc.detail) from None

    return parse


def add_bake_arguments(parser: argparse.ArgumentParser, only: Iterable[str] | None = None,
                       defaults: Mapping[str, Any] | None = None,
                       shown: Mapping[str, str] | None = None) -> None:
    """Add the bake's flags, generated from the bake-options schema, to ``parser``.

    ``only`` limits them to those option names; ``defaults`` replaces some defaults (a
    command's preset: demo's 4 spp), ``shown`` the default some help texts state.
    Names, types, ranges and help come from ``compiler/bake/options.py``.
    """
    from lightspeed.compiler.bake.options import SCHEMA

    defaults = dict(defaults or {})
    shown = dict(shown or {})
    wanted = set(only) if only is not None else None
    for spec in SCHEMA:
        if wanted is not None and spec.name not in wanted:
            continue
        default = defaults.get(spec.name, spec.default)
        # argparse formats help with %
        text = spec.help_text(default, shown.get(spec.name)).replace("%", "%%")
        if spec.kind == "bool":
            parser.add_argument(spec.flag, action=argparse.BooleanOptionalAction,
                                default=default, help=text)
        elif spec.kind == "inputs":
            parser.add_argument(spec.flag, action="append", type=_flag_type(spec),
                                default=list(default), metavar=spec.metavar, help=text)
        else:
            parser.add_argument(spec.flag, type=_flag_type(spec), default=default,
                                metavar=spec.metavar, help=text)


def bake_options(args: argparse.Namespace, **overrides: Any):
    """BakeOptions from the flags :func:`add_bake_arguments` added (options without a
    flag on this command keep the schema's defaults); ``overrides`` win."""
    from lightspeed.compiler.bake.options import SCHEMA, BakeOptions, OptionError

    kw: dict[str, Any] = {}
    for spec in SCHEMA:
        if hasattr(args, spec.dest):
            value = getattr(args, spec.dest)
            if value is None and spec.kind != "resolution":
                continue  # a preset's "not given": the schema's default
            if spec.kind == "inputs":
                value = tuple(value or ())
            elif spec.kind == "resolution":
                value = parse_res(value)
            kw[spec.name] = value
    kw.update(overrides)
    try:
        return BakeOptions(**kw)
    except OptionError as exc:  # only values set outside argparse get here
        raise CommandError(str(exc)) from exc


def sampling_parser() -> argparse.ArgumentParser:
    """The bake's flags (every schema option), shared by every command that bakes."""
    sampling = argparse.ArgumentParser(add_help=False)
    add_bake_arguments(sampling)
    return sampling
