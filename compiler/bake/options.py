"""The one bake-options schema (DESIGN.md section 2): every knob of a bake, declared once.

:class:`BakeOptions` is the schema: each field carries an :class:`OptionSpec` (kind,
default, range, command-line flag, help text, label, and whether an artist sets it in
the add-on).  Everything else is derived from it:

* ``BakeOptions(...)`` validates every field and raises :class:`OptionError`, whose
  message names the option, the value and the range (``"spp: -3 is outside 1..4096"``);
* the command line's flags (generated in the application layer) take their
  names, types, ranges, defaults and help from :data:`SCHEMA`;
* the compiler service checks a job's options with :func:`check_options` (HTTP 400 with
  the same text);
* the add-on's PropertyGroup and its mapping (``addon/engine/settings.py``) offer the
  fields marked ``artist`` with the same defaults and ranges.

This module imports nothing but the standard library, so every layer may use it.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Iterable, Mapping


class OptionError(ValueError):
    """A bake option with a bad value: ``option`` names it, ``detail`` says what is wrong.

    ``str(err)`` is ``"<option>: <detail>"``, e.g. ``"spp: -3 is outside 1..4096"``.
    """

    def __init__(self, option: str, detail: str) -> None:
        super().__init__(f"{option}: {detail}")
        self.option = option
        self.detail = detail


def format_number(x: float) -> str:
    """A number as the messages and help show it: ``1``, ``0.0001``, ``1048576``."""
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, numbers.Integral):
        return str(int(x))
    return format(float(x), ".10g")


@dataclass(frozen=True)
class Range:
    """The values a numeric option takes; ``lo_open``/``hi_open`` exclude an end."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def __contains__(self, v: float) -> bool:
        if isinstance(v, float) and math.isnan(v):
            return False
        above = v > self.lo if self.lo_open else v >= self.lo
        below = v < self.hi if self.hi_open else v <= self.hi
        return above and below

    def text(self) -> str:
        """``1..4096`` for integers, ``[0, 64]`` or ``(0, 1]`` for real numbers."""
        if self.integer and not (self.lo_open or self.hi_open):
            return f"{int(self.lo)}..{int(self.hi)}"
        return (f"{'(' if self.lo_open else '['}{format_number(self.lo)}, "
                f"{format_number(self.hi)}{')' if self.hi_open else ']'}")

    def outside(self, v: Any) -> str:
        """The detail of an :class:`OptionError` for ``v`` (shared by every front end)."""
        return f"{format_number(v)} is outside {self.text()}"


#: The kinds of option and the Python value each holds.
KINDS = {"int": int, "float": float, "bool": bool, "inputs": tuple, "resolution": tuple}


@dataclass(frozen=True)
class OptionSpec:
    """One bake option: what it holds, its default and range, how front ends show it.

    ``range`` is the range of the value (of each side for ``resolution``); ``flag`` the
    command-line flag (``--half`` for a bool gives ``--half``/``--no-half``); ``label``
    the add-on's short name; ``artist``: the add-on offers it (fields it does not offer
    keep their defaults there); ``soft``: the range the add-on's slider spans.
    """

    kind: str
    default: Any
    help: str
    flag: str
    label: str
    range: Range | None = None
    artist: bool = False
    soft: tuple[float, float] | None = None
    metavar: str | None = None
    name: str = ""  # the BakeOptions field; filled in by SCHEMA

    @property
    def type(self) -> type:
        """The Python type of the value (``tuple`` for inputs and resolution)."""
        return KINDS[self.kind]

    @property
    def dest(self) -> str:
        """The argparse destination of :attr:`flag` (``--shading-rate`` -> shading_rate)."""
        return self.flag.lstrip("-").replace("-", "_")

    def check(self, v: Any) -> Any:
        """``v`` as this option holds it (ints as int, lists as tuples); OptionError if bad."""
        if self.kind == "bool":
            if not isinstance(v, bool):
                raise OptionError(self.name, f"expected true or false, got {v!r}")
            return v
        if self.kind == "int":
            return self._check_int(self.name, v)
        if self.kind == "float":
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise OptionError(self.name, f"expected a number, got {v!r}")
            v = float(v)
            if self.range is not None and v not in self.range:
                raise OptionError(self.name, self.range.outside(v))
            return v
        if self.kind == "inputs":
            if isinstance(v, str) or not isinstance(v, (list, tuple)):
                raise OptionError(self.name, f"expected a list of \"Material.Node.Input\" "
                                             f"strings, got {v!r}")
            for i, d in enumerate(v):
                if not isinstance(d, str) or d.count(".") < 2 or "" in d.split(".", 1):
                    raise OptionError(f"{self.name}[{i}]",
                                      f"{d!r} is not \"Material.Node.Input\"")
            return tuple(v)
        if self.kind == "resolution":
            if v is None:
                return None
            if isinstance(v, str) or not isinstance(v, (list, tuple)) or len(v) != 2:
                raise OptionError(self.name, f"expected [width, height] or null, got {v!r}")
            return (self._check_int(f"{self.name}[0]", v[0]),
                    self._check_int(f"{self.name}[1]", v[1]))
        raise AssertionError(f"unknown option kind {self.kind!r}")

    def _check_int(self, label: str, v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, numbers.Integral):
            raise OptionError(label, f"expected an integer, got {v!r}")
        v = int(v)
        if self.range is not None and v not in self.range:
            raise OptionError(label, self.range.outside(v))
        return v

    def help_text(self, default: Any = None, shown: str | None = None) -> str:
        """The help with the range and the default: ``shown`` when given, else
        ``default`` (this option's own when None)."""
        default = self.default if default is None else default
        parts = [self.help]
        if self.range is not None:
            side = " per side" if self.kind == "resolution" else ""
            parts.append(f"range {self.range.text()}{side}")
        if shown is not None:
            parts.append(f"default {shown}")
        elif self.kind == "resolution":
            parts.append("default " + (f"{default[0]}x{default[1]}"
                                       if isinstance(default, (list, tuple))
                                       else default or "the scene's"))
        elif self.kind == "bool":
            parts.append(f"default {'on' if default else 'off'}")
        elif self.kind != "inputs":
            parts.append(f"default {format_number(default)}")
        return "; ".join(parts)


def option(kind: str, default: Any, help: str, flag: str, label: str, *,  # noqa: A002
           range: Range | None = None, artist: bool = False,  # noqa: A002
           soft: tuple[float, float] | None = None, metavar: str | None = None) -> Any:
    """A BakeOptions field declared with its :class:`OptionSpec` (in the field metadata)."""
    spec = OptionSpec(kind=kind, default=default, help=help, flag=flag, label=label,
                      range=range, artist=artist, soft=soft, metavar=metavar)
    return field(default=default, metadata={"option": spec})


def _ints(lo: int, hi: int) -> Range:
    return Range(lo, hi, integer=True)


@dataclass
class BakeOptions:
    """The knobs of a bake (their hash is part of the cache's identity); the schema.

    Every field is checked on construction (:class:`OptionError` names the bad one).
    """

    spp: int = option(
        "int", 16, "subpixel samples per pixel (visibility passes: antialiasing, motion "
        "blur, depth of field, transparency)", "--spp", "Samples",
        range=_ints(1, 4096), artist=True, soft=(1, 1024), metavar="N")
    # Adaptive antialiasing (hider, issue #14): where the first spp samples of a pixel's
    # filter footprint disagree (two surfaces, a surface and the background, a texture
    # edge the dicing refined), the pixel takes this many in all.  64 measured at
    # 160x90 against 2048-spp Cycles (docs/performance.md): what 64 samples in every
    # pixel give, within 0.05 mean, on 14-80 % of the pixels (fine_geometry 1.07 / 5.88
    # -> 0.66 / 3.53 at 1.81x the shading samples, the most).
    adaptive_spp: int = option(
        "int", 64, "subpixel samples of the pixels whose first samples disagree "
        "(silhouettes, texture edges, small highlights); at most Samples: off",
        "--adaptive-spp", "Edge Samples", range=_ints(0, 4096), artist=True,
        soft=(0, 1024), metavar="N")
    shading_rate: float = option(
        "float", 1.0, "pixels per micro-polygon edge of the diced shading samples "
        "(smaller: finer shading, bigger cache); 0: one shading sample per hit",
        "--shading-rate", "Shading Rate", range=Range(0.0, 64.0), artist=True,
        soft=(0.05, 16.0), metavar="R")
    # Content-adaptive dicing (hider + detail, issue #14): the shading rate is the floor,
    # micro-polygons whose static shading is not linear across them, or whose glossy
    # highlight is narrower than their reflection spread, are refined (coalesced).
    # 0.1 measured at 160x90 (bench/detail_bench.py, every bundled scene): the issue's
    # cost bound is 2x the fixed rate's samples; textured, the worst, takes 2.02x (0.98 /
    # 5.88 against 1.87 / 15.7 fixed), where 0.05 gives 0.73 / 4.71 at 2.54x and 0.02
    # 0.59 / 4.31 at 4.3x (and triples the demo's 960x540 bake); detail_textures 0.82 /
    # 5.49 at 1.34x (0.02: 0.76 / 5.10 at 1.65x).
    detail_tolerance: float = option(
        "float", 0.1, "content-adaptive dicing: refine micro-polygons whose static "
        "shading varies across them by more than this (display-space units, 1 = full "
        "8-bit range) or whose glossy highlight is narrower than them; 0: fixed shading "
        "rate", "--detail-tolerance", "Detail", range=Range(0.0, 1.0), artist=True,
        soft=(0.0, 0.2), metavar="T")
    light_edges: bool = option(
        "bool", False, "content-adaptive dicing also refines where the bake's lights "
        "have an edge (shadow, spot cone, terminator): sharper edges at the baked "
        "lighting, up to a quarter more shading samples", "--light-edges", "Light Edges",
        artist=True)
    max_layers: int = option(
        "int", 8, "transparency depth: most transparent surfaces seen through per "
        "subpixel sample", "--max-layers", "Transparency Depth", range=_ints(1, 64),
        artist=True, metavar="N")
    opacity_threshold: float = option(
        "float", 0.996, "accumulated opacity at which a subpixel sample stops looking "
        "through", "--opacity-threshold", "Opacity Threshold",
        range=Range(0.0, 1.0, lo_open=True), artist=True, soft=(0.5, 1.0), metavar="A")
    seed: int = option(
        "int", 0, "sampling pattern seed", "--seed", "Seed", range=_ints(0, 2 ** 31 - 1),
        artist=True, soft=(0, 1000), metavar="N")
    # Editable material inputs; the add-on takes them from each material's own list.
    dynamic: tuple[str, ...] = option(
        "inputs", (), 'editable material input "Material.Node.Input" (repeatable), relit '
        "live instead of baked", "--dynamic", "Editable Inputs", metavar="MAT.NODE.INPUT")
    # Overrides the scene's (after its percentage); the add-on bakes the render size.
    resolution: tuple[int, int] | None = option(
        "resolution", None, "bake resolution WxH", "--res", "Resolution",
        range=_ints(1, 65536), metavar="WxH")
    half_channels: bool = option(
        "bool", False, "store the deep-framebuffer channels as float16 where float16 holds "
        "them (half the memory, small error)", "--half", "Half-Float Cache", artist=True)
    compress: bool = option(
        "bool", True, "compress the cache (constants inlined, duplicate channels merged)",
        "--compress", "Compress Cache")
    memory_budget_mb: float = option(
        "float", 1024.0, "memory budget in MB: larger caches are cut into screen tiles",
        "--memory-budget", "Memory Budget", range=Range(0.0, float(1 << 20), lo_open=True),
        artist=True, soft=(16.0, 65536.0), metavar="MB")
    # IFB entries lighter than this share of their pixel's surface weight are pruned
    # (ifb.prune; the filter's far tails: ~38% of entries on the demo, each pixel
    # keeping >= 99.9% of its weight); 0 keeps the IFB exact.
    ifb_min_weight: float = option(
        "float", 1e-4, "prune IFB entries lighter than this share of their pixel's "
        "weight; 0: exact", "--ifb-min-weight", "IFB Pruning", range=Range(0.0, 0.1),
        metavar="W")

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check (and normalise: lists to tuples, ints to floats) every field."""
        for spec in SCHEMA:
            setattr(self, spec.name, spec.check(getattr(self, spec.name)))

    def to_json(self) -> dict[str, Any]:
        """JSON-able form (for the manifest and the options hash)."""
        d = asdict(self)
        d["dynamic"] = sorted(self.dynamic)
        d["resolution"] = list(self.resolution) if self.resolution else None
        if not self.light_edges:  # off bakes what caches before it baked: same hash
            del d["light_edges"]
        return d

    @classmethod
    def from_json(cls, options: Mapping[str, Any]) -> "BakeOptions":
        """BakeOptions from a JSON object of some of its fields (unknown: OptionError)."""
        return cls(**check_options(options))


#: Every option's spec, in field order (the one place front ends read them from).
SCHEMA: tuple[OptionSpec, ...] = tuple(replace(f.metadata["option"], name=f.name)
                                       for f in fields(BakeOptions))
SPECS: dict[str, OptionSpec] = {s.name: s for s in SCHEMA}


def artist_options() -> tuple[OptionSpec, ...]:
    """The options the add-on offers an artist."""
    return tuple(s for s in SCHEMA if s.artist)


def check_options(options: Mapping[str, Any], known: Iterable[str] | None = None
                  ) -> dict[str, Any]:
    """Check some options by name; returns them normalised (tuples, floats).

    ``known`` limits the accepted names (default: every field).  Raises
    :class:`OptionError` naming the first unknown or bad option.
    """
    if not isinstance(options, Mapping):
        raise OptionError("options", f"expected an object, got {type(options).__name__}")
    names = tuple(known) if known is not None else tuple(SPECS)
    unknown = sorted(set(options) - set(names))
    if unknown:
        raise OptionError(str(unknown[0]), f"unknown option (known: {', '.join(names)})")
    return {k: SPECS[k].check(v) for k, v in options.items()}
