"""Specialization statistics per material and light combination (paper Figures 4 and 5).

For one compiled material and the light types it is combined with: IR op counts of the
whole (optimized) shader, of its static part, of its dynamic surface part and of the
light programs; the size of the combined GLSL kernel (characters and lines); and the
cached channels the analysis marks (the scalars per shading sample before compression:
Figure 5's "dynamic (caching analysis)" column).  :func:`material_stats` reads a compiled
material; :func:`baked_material_stats` a baked one, with ``varying`` and ``unique``
(Figure 5's columns after cache compression) filled from the bake's compression
(``bench/material_stats.py`` tabulates them for the bundled scenes).

:class:`StageMeter` measures a bake's stages: wall time and the growth of the process's
peak resident memory (``resource.getrusage`` ``ru_maxrss``) while each ran, nested stages
excluded from their parent's figures, so the stages partition the bake's time and its
peak-memory growth (the stage with the largest growth is the one that set the peak).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterator, Sequence

from .backends import glsl, glsl_kernel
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
                   kernel: glsl_kernel.GlslKernel | None = None) -> MaterialStats:
    """Statistics of ``compiled`` combined with ``light_programs`` (the kernel is built
    when not given)."""
    if kernel is None:
        surface = glsl.generate_glsl(compiled.dynamic, compiled.layout, compiled.name)
        kernel = glsl_kernel.build_kernel(surface, [glsl.generate_light_glsl(p)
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
                         kernel: glsl_kernel.GlslKernel | None = None) -> MaterialStats:
    """Statistics of a baked material combined with ``light_programs``: a bake keeps
    the lowered shader (not the optimized one), so ``ops_total`` counts that; the
    channel scalars are the analysis's before compression and ``varying`` / ``unique``
    what compression left.  The kernel (with shadows) is built when not given."""
    if kernel is None:
        surface = glsl.generate_glsl(baked.dynamic, baked.layout, baked.name or "m")
        kernel = glsl_kernel.build_kernel(surface, [glsl.generate_light_glsl(p)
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


# --------------------------------------------------------------------------- bake stages


def peak_rss_mb() -> float | None:
    """The process's peak resident memory so far, MiB (``ru_maxrss``); None without it."""
    try:
        import resource
    except ImportError:  # not POSIX
        return None
    peak = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    # Linux reports KiB, macOS bytes.
    return peak / 2 ** 20 if sys.platform == "darwin" else peak / 1024.0


def rss_mb() -> float | None:
    """The process's resident memory now, MiB (``/proc/self/statm``); None without it."""
    try:
        with open("/proc/self/statm", "rb") as f:
            pages = int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


class StageMeter:
    """Wall time and peak-RSS growth per stage of a bake.

    ``with meter.stage("visibility"):`` times what it wraps.  A stage opened inside
    another is a part of the outermost open one, named ``outer/part`` (two levels,
    however deep the nesting), and its time and growth are not counted again in the
    stages around it, so the stages' figures add up to the whole.  A stage entered many
    times (once per pass) accumulates.  Peak growth is exact for the process (``ru_maxrss`` is its
    high-water mark) but only shows where a stage raised the peak: a stage that
    allocates less than an earlier one freed shows 0 and its ``rss_mb`` (resident memory
    when it last ended) tells the rest.
    """

    def __init__(self) -> None:
        self.rss_start_mb = rss_mb()
        self.peak_start_mb = peak_rss_mb()
        self.stages: dict[str, dict[str, float]] = {}
        self._open: list[list[Any]] = []  # [name, t0, peak0, child seconds, child growth]

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Measure the ``with`` block as stage ``name`` (nested in the open stage)."""
        full = f"{self._open[0][0]}/{name}" if self._open else name
        self.stages.setdefault(full, {"s": 0.0, "peak_growth_mb": 0.0})  # parents first
        self._open.append([full, time.perf_counter(), peak_rss_mb() or 0.0, 0.0, 0.0])
        try:
            yield
        finally:
            _, t0, p0, child_s, child_mb = self._open.pop()
            seconds = time.perf_counter() - t0
            growth = (peak_rss_mb() or 0.0) - p0
            rec = self.stages[full]
            rec["s"] += seconds - child_s
            rec["peak_growth_mb"] += growth - child_mb
            now = rss_mb()
            if now is not None:
                rec["rss_mb"] = now
            if self._open:
                self._open[-1][3] += seconds
                self._open[-1][4] += growth

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready record: how memory was measured, resident memory at the start,
        the peak at the end, and the stages in the order they began (a list, so the
        order survives sorted JSON keys): name, seconds, peak growth and resident MiB."""
        return {"memory": "ru_maxrss", "rss_start_mb": self.rss_start_mb,
                "peak_start_mb": self.peak_start_mb, "peak_rss_mb": peak_rss_mb(),
                "stages": [{"name": k, **v} for k, v in self.stages.items()]}


def format_profile(profile: dict[str, Any]) -> list[str]:
    """Lines for ``lightspeed info``: one per bake stage, time and memory."""
    def mb(v: Any) -> str:
        return "-" if v is None else f"{v:.0f} MB"

    lines = [f"  stages (time, peak-RSS growth, RSS after; {profile.get('memory')}: "
             f"RSS {mb(profile.get('rss_start_mb'))} at the start, peak "
             f"{mb(profile.get('peak_rss_mb'))})"]
    for rec in profile.get("stages", []):
        name = str(rec.get("name", "?"))
        depth = name.count("/")
        label = ("  " * depth + name.rsplit("/", 1)[-1])[:26]
        lines.append(f"    {label:26} {rec.get('s', 0.0):9.3f} s "
                     f"{rec.get('peak_growth_mb', 0.0):+8.0f} MB  {mb(rec.get('rss_mb')):>8}")
    return lines
