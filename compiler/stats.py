"""Specialization statistics per material and light combination (paper Figures 4 and 5).

For one compiled material and the light types it is combined with: IR op counts of the
whole (optimized) shader, of its static part, of its dynamic surface part and of the
light programs; the size of the combined GLSL kernel (characters and lines); and the
cached channels the analysis marks (the scalars per shading sample before compression:
Figure 5's "dynamic (caching analysis)" column).  :func:`material_stats` reads a compiled
material; :func:`baked_material_stats` a baked one, with ``varying`` and ``unique``
(Figure 5's columns after cache compression) filled from the bake's compression
(``bench/material_stats.py`` tabulates them for the bundled scenes).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

from .backends import glsl
from .ir import Program
from .program import CompiledMaterial

if TYPE_CHECKING:
    from .bake.baker import MaterialBake


@dataclass(frozen=True)
class MaterialStats:
    """Figures 4/5-style numbers for one material with a set of light types."""

    material: str
    lights: tuple[str, ...]
    ops_total: int  # the optimized, unsplit shader
    ops_static: int  # the static (caching) program
    ops_dynamic: int  # the dynamic surface program
    ops_lights: int  # the light programs together
    glsl_chars: int  # the combined kernel (surface + lights)
    glsl_lines: int
    channels: int  # cached channels
    channel_scalars: int  # scalars per shading sample marked by the analysis
    dynamic_params: int  # editable material inputs
    varying_scalars: int | None = None  # after dropping channels constant over the frame
    unique_scalars: int | None = None  # after merging identical channels

    def with_compression(self, varying: int, unique: int) -> "MaterialStats":
        """These statistics with the cache-compression columns filled in."""
        return dataclasses.replace(self, varying_scalars=varying, unique_scalars=unique)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (for the cache manifest and ``lightspeed info``)."""
        d = dataclasses.asdict(self)
        d["lights"] = list(self.lights)
        return d


def material_stats(compiled: CompiledMaterial, light_programs: Sequence[Program],
                   kernel: glsl.GlslKernel | None = None) -> MaterialStats:
    """Statistics of ``compiled`` combined with ``light_programs`` (the kernel is built
    when not given)."""
    if kernel is None:
        surface = glsl.generate_glsl(compiled.dynamic, compiled.layout, compiled.name)
        kernel = glsl.build_kernel(surface, [glsl.generate_light_glsl(p)
                                             for p in light_programs])
    return MaterialStats(
        material=compiled.name,
        lights=tuple(str(p.get_meta("light_type", p.name)) for p in light_programs),
        ops_total=compiled.optimized.op_count(),
        ops_static=compiled.static.op_count(),
        ops_dynamic=compiled.dynamic.op_count(),
        ops_lights=sum(p.op_count() for p in light_programs),
        glsl_chars=len(kernel.source),
        glsl_lines=kernel.lines,
        channels=len(compiled.layout.channels),
        channel_scalars=compiled.layout.scalars,
        dynamic_params=len(compiled.dynamic_params),
    )


def baked_material_stats(baked: "MaterialBake", light_programs: Sequence[Program],
                         kernel: glsl.GlslKernel | None = None) -> MaterialStats:
    """Statistics of a baked material combined with ``light_programs``: a bake keeps
    the lowered shader (not the optimized one), so ``ops_total`` counts that; the
    channel scalars are the analysis's before compression and ``varying`` / ``unique``
    what compression left.  The kernel (with shadows) is built when not given."""
    if kernel is None:
        surface = glsl.generate_glsl(baked.dynamic, baked.layout, baked.name or "m")
        kernel = glsl.build_kernel(surface, [glsl.generate_light_glsl(p)
                                             for p in light_programs], shadows=True)
    comp = baked.compression
    return MaterialStats(
        material=baked.name or "(default)",
        lights=tuple(str(p.get_meta("light_type", p.name)) for p in light_programs),
        ops_total=baked.lowered.op_count(),
        ops_static=baked.static.op_count(),
        ops_dynamic=baked.dynamic.op_count(),
        ops_lights=sum(p.op_count() for p in light_programs),
        glsl_chars=len(kernel.source),
        glsl_lines=kernel.lines,
        channels=len(baked.layout.channels),
        channel_scalars=comp.scalars_dynamic,
        dynamic_params=len(baked.dynamic_params),
        varying_scalars=comp.scalars_varying,
        unique_scalars=comp.scalars_unique,
    )


def format_table(rows: Sequence[MaterialStats]) -> str:
    """A plain-text table of statistics, one row per material and light combination."""
    head = ("material", "lights", "IR ops", "static", "dynamic", "light ops", "GLSL lines",
            "GLSL chars", "channels", "scalars", "varying", "unique")
    body = [(r.material, "+".join(r.lights) or "-", r.ops_total, r.ops_static, r.ops_dynamic,
             r.ops_lights, r.glsl_lines, r.glsl_chars, r.channels, r.channel_scalars,
             "-" if r.varying_scalars is None else r.varying_scalars,
             "-" if r.unique_scalars is None else r.unique_scalars) for r in rows]
    cols = [head] + [tuple(str(x) for x in row) for row in body]
    widths = [max(len(row[i]) for row in cols) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in cols]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
