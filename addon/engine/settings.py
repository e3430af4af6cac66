"""The add-on's bake settings: the one mapping between ``scene.lightspeed`` and bake options.

Both directions are derived from the bake-options schema
(``lightspeed.compiler.bake.options``):

* :func:`property_specs` describes the PropertyGroup's bake properties (one per option
  the schema marks ``artist``) with the schema's defaults, ranges, labels and help;
  ``ui/properties.py`` turns them into ``bpy.props``;
* :func:`settings_of` reads them back and :func:`bake_options` makes the service's
  options dict for a viewport or final bake.

Options the add-on does not offer keep the schema's defaults (the service fills them
in).  Values are checked where a bake starts (``bake_job.BakeJob``), so a value outside
its range, which a script can store past Blender's clamping, fails that bake with a
message naming the option.  This module does not import bpy.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

from lightspeed.compiler.bake.options import OptionSpec, artist_options

#: PropertyGroup attributes that differ from their option's name (kept, so files saved
#: before keep their values).
PROPERTY_NAMES = {"spp": "samples"}
#: Digits the panel shows after the point (presentation only).
_PRECISION = {"opacity_threshold": 3, "memory_budget_mb": 0, "shading_rate": 2}


@dataclass(frozen=True)
class PropertySpec:
    """One bake property of the PropertyGroup: the ``bpy.props`` call to make."""

    attr: str  # the PropertyGroup attribute
    option: str  # the BakeOptions field it sets
    kind: str  # "int", "float" or "bool": IntProperty, FloatProperty, BoolProperty
    kwargs: dict[str, Any] = field(default_factory=dict)


def property_name(option: str) -> str:
    """The PropertyGroup attribute of a bake option."""
    return PROPERTY_NAMES.get(option, option)


def _float32(x: float) -> float:
    """``x`` as Blender stores it (float32), written as the shortest decimal that does.

    So the default 0.996 reads back as 0.996, not 0.99599999..., and an add-on bake's
    options (and cache hash) equal those of the command line with the same values."""
    try:
        bits = struct.pack("<f", x)
    except (OverflowError, struct.error):  # beyond float32: keep it (the check says so)
        return float(x)
    f32 = struct.unpack("<f", bits)[0]
    for digits in range(1, 10):
        short = float(f"{f32:.{digits}g}")
        if struct.pack("<f", short) == bits:
            return short
    return f32


def _float32_above(x: float) -> float:
    """The smallest float32 greater than ``x``: the property's minimum for an open end."""
    (bits,) = struct.unpack("<I", struct.pack("<f", x))
    if x == 0.0:
        bits = 1
    else:
        bits = bits + 1 if x > 0 else bits - 1
    return struct.unpack("<f", struct.pack("<I", bits))[0]


def _description(spec: OptionSpec) -> str:
    return spec.help[:1].upper() + spec.help[1:]


def property_spec(spec: OptionSpec) -> PropertySpec:
    """The property that offers ``spec`` (same default, range and help)."""
    kw: dict[str, Any] = {"name": spec.label, "description": _description(spec),
                          "default": spec.default}
    if spec.kind in ("int", "float") and spec.range is not None:
        r = spec.range
        lo, hi = (int(r.lo), int(r.hi)) if spec.kind == "int" else (float(r.lo), float(r.hi))
        if spec.kind == "float" and r.lo_open:
            lo = _float32_above(lo)  # Blender's min is inclusive
        if spec.kind == "float" and r.hi_open:
            hi = -_float32_above(-hi)
        kw.update(min=lo, max=hi)
        if spec.soft is not None:
            cast = int if spec.kind == "int" else float
            kw.update(soft_min=max(lo, cast(spec.soft[0])), soft_max=min(hi, cast(spec.soft[1])))
    if spec.name in _PRECISION:
        kw["precision"] = _PRECISION[spec.name]
    if spec.kind not in ("int", "float", "bool"):
        raise ValueError(f"bake option '{spec.name}' ({spec.kind}) cannot be an add-on "
                         f"property")
    return PropertySpec(property_name(spec.name), spec.name, spec.kind, kw)


def property_specs() -> tuple[PropertySpec, ...]:
    """The PropertyGroup's bake properties: every option an artist sets."""
    return tuple(property_spec(s) for s in artist_options())


@dataclass(frozen=True)
class SceneBakeSettings:
    """``scene.lightspeed``'s bake knobs as plain values."""

    values: dict[str, Any]  # artist option name -> value (as stored, not yet checked)
    resolution_scale: float = 100.0  # percent of the render resolution, viewport only


def settings_from(group: Any) -> SceneBakeSettings:
    """The bake settings of a ``LightspeedSceneSettings`` (or any object with its
    attributes)."""
    values: dict[str, Any] = {}
    for p in property_specs():
        v = getattr(group, p.attr)
        values[p.option] = _float32(v) if p.kind == "float" and isinstance(v, float) else v
    return SceneBakeSettings(values, float(getattr(group, "resolution_scale", 100.0)))


def settings_of(scene: Any) -> SceneBakeSettings:
    """``scene.lightspeed`` as plain :class:`SceneBakeSettings`."""
    return settings_from(scene.lightspeed)


def bake_options(settings: SceneBakeSettings, dynamic: list[str],
                 render_size: tuple[int, int], preview: bool) -> dict[str, Any]:
    """The service's options dict (BakeOptions fields) for a viewport or final bake.

    ``render_size`` is the render resolution after its percentage.  The viewport
    (``preview``) bakes at ``resolution_scale`` percent of it; a final render always
    at 100 % (``resolution`` None: the scene's own).  Not checked here: the bake checks
    it (``bake_job.BakeJob``) and reports a bad value as a failed bake.
    """
    res = None
    if preview and settings.resolution_scale < 100.0:
        s = settings.resolution_scale / 100.0
        res = [max(1, int(round(render_size[0] * s))), max(1, int(round(render_size[1] * s)))]
    return {**settings.values, "dynamic": sorted(dynamic), "resolution": res}
