"""Compiled programs: the specializing compiler's pipeline and its result.

``compile_material(program, dynamic=[...])`` runs, in order: closure lowering
(:func:`closures.lower_surface`), binding of non-editable inputs, constant folding, CSE,
dependence analysis, forcing cache-required ops static, folding/CSE again, DCE, and the
split into a static and a dynamic program (:func:`passes.split.split`).  The result,
:class:`CompiledMaterial`, holds both programs, the channel layout, the final set of
dynamic parameters, the rewrite trail and the warnings.  ``compile_light`` folds a
light program (lights are not split).  Set ``debug=True`` or
``LIGHTSPEED_DEBUG_PASSES=1`` to print the trail as the passes run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from . import ir
from .backends import numpy_backend
from .backends.numpy_backend import Env, LightInstance
from .closures import lower_surface, subsurface_terms
from .ir import Program
from .passes.bindparams import BindStaticParams
from .passes.constfold import ConstFold
from .passes.cse import CSE
from .passes.dce import DeadCodeElimination
from .passes.dependence import DependenceAnalysis, DependenceGraph
from .passes.forcestatic import ForceStatic
from .passes.manager import (CompileError, CompileOptions, PassContext, PassManager, Rewrite,
                             debug_enabled)
from .passes.split import ChannelLayout, split

__all__ = ["CompiledMaterial", "compile_material", "compile_light", "CompileError",
           "CompileOptions", "specialize_passes"]


def specialize_passes() -> list:
    """The pass sequence of :func:`compile_material` before the split (fresh instances)."""
    return [BindStaticParams(), ConstFold(), CSE(), DependenceAnalysis(), ForceStatic(),
            ConstFold(), CSE(), DeadCodeElimination(), DependenceAnalysis()]


@dataclass
class CompiledMaterial:
    """A material specialized for a set of dynamic parameters.

    ``lowered`` is the unspecialized lowered program (the reference the in-house hider
    shades with); ``optimized`` the same after the passes; ``static`` computes the
    ``layout`` channels (and the bake outputs) at bake time; ``dynamic`` reads them.
    """

    name: str
    source: Program
    lowered: Program
    optimized: Program
    static: Program
    dynamic: Program
    layout: ChannelLayout
    bake_outputs: tuple[str, ...]
    dynamic_params: frozenset[str]
    graph: DependenceGraph
    trail: list[Rewrite] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def bake(self, env: Env) -> dict[str, np.ndarray]:
        """Evaluate the static program (channels and bake outputs) with numpy."""
        return numpy_backend.evaluate(self.static, env)

    def channels(self, env: Env, storage: str = "sample_major") -> np.ndarray:
        """The packed channel array for the shading samples in ``env``."""
        values = numpy_backend.evaluate(self.static, env, self.layout.names)
        return self.layout.pack(values, env.n, storage)

    def shade(self, channels: Mapping[str, np.ndarray], n: int,
              lights: Sequence[LightInstance], params: Mapping[str, Any] | None = None,
              visibility: Sequence[np.ndarray | None] | None = None,
              normals: np.ndarray | None = None) -> np.ndarray:
        """The dynamic program on the CPU: RGB ``(n, 3)`` from channel values by name
        (``normals``: the shading samples' light normals, for a world light)."""
        env = Env(n=n, channels=channels, params=params or {})
        return numpy_backend.shade(self.dynamic, env, lights, visibility, normals=normals)


def compile_material(program: Program, dynamic: Iterable[str] = (), *,
                     options: CompileOptions | None = None, debug: bool | None = None,
                     validate: bool = True) -> CompiledMaterial:
    """Specialize a material (surface or already lowered) program; see the module doc."""
    ctx = PassContext(dynamic=set(dynamic), options=options or CompileOptions(),
                      debug=debug_enabled(debug), validate=validate)
    if validate:
        ir.validate(program)
    lowered = lower_surface(program) if program.kind == ir.SURFACE else program
    known = {n for n, p in lowered.params().items() if p.attr("kind") == "material"}
    sss = subsurface_terms(program) if program.kind == ir.SURFACE else None
    if sss is not None:  # Subsurface Radius, Scale...: the translucency pass reads them
        known |= {n for n, p in sss.params().items() if p.attr("kind") == "material"}
    for name in sorted(ctx.dynamic - known):
        ctx.warn(f"{program.name}: no editable input named '{name}'")
    optimized = PassManager(specialize_passes()).run(lowered, ctx)
    graph = ctx.analysis["dependence"]
    result = split(optimized, graph, ctx)
    if validate:
        ir.validate(result.static)
        ir.validate(result.dynamic, allow=set(ir.OPS) - {"geom", "light_sample", "tex2d"}
                    - ir.CLOSURE_OPS)
    return CompiledMaterial(program.name, program, lowered, optimized, result.static,
                            result.dynamic, result.layout, result.bake_outputs,
                            frozenset(ctx.dynamic & known), graph, ctx.trail, ctx.warnings)


def compile_light(light: Program, *, debug: bool | None = None) -> Program:
    """Fold and CSE a light program (lights are dynamic and not split)."""
    ctx = PassContext(debug=debug_enabled(debug))
    return PassManager([ConstFold(), CSE()]).run(light, ctx)
