"""Force cache-required ops static (paper 3.1, "Cache-required code").

An op is cache-required when the GPU cannot run it: a LibFunc with ``gpu=False``
or without GLSL, ``tex2d`` (the GLSL backend binds no images yet, so texture lookups
are always baked), or any op the GLSL table lacks.  Such ops are evaluated at bake
time.  When one depends on a dynamic source:

* on an editable *material* input: that input is demoted to static (bound to its
  value) with a warning naming the op, its origin and the input -- the paper's choice,
  "computing the values statically at cache time often provides usable preview
  results"; with ``CompileOptions(demote_cache_required=False)`` it is an error instead;
* on a light (its parameters, light inputs or samples) or a uniform: a
  :class:`CompileError` naming material and node, since those cannot be frozen.
"""

from __future__ import annotations

from .. import ir
from ..backends import glsl
from ..ir import Node, Program
from ..nodelib import LIBRARY
from .bindparams import bind
from .dependence import analyse
from .manager import CompileError, CompileOptions, PassContext


def cache_required(node: Node, options: CompileOptions | None = None) -> str | None:
    """Why ``node`` must be computed at bake time, or None if the GPU can run it."""
    if node.op in ir.CLOSURE_OPS or ir.OPS[node.op].leaf:
        return None
    if node.op == "lib":
        func = LIBRARY.get(node.attr("func"))
        if func is None or not func.gpu:
            return f"library op '{node.attr('func')}' has no GPU implementation (gpu=False)"
        if not func.glsl.strip():
            return f"library op '{node.attr('func')}' has no GLSL source"
        return None
    if node.op == "tex2d":
        return "texture lookups need an image binding the GPU backend does not provide"
    if not glsl.supports(node):
        return f"the GLSL backend has no op '{node.op}'"
    return None


def _where(node: Node) -> str:
    return node.origin.label() if node.origin and node.origin.label() else "<unknown origin>"


class ForceStatic:
    """Keep cache-required ops static, demoting editable inputs or failing (module doc)."""

    name = "forcestatic"

    def run(self, program: Program, ctx: PassContext) -> Program:
        """See the class docstring."""
        graph = ctx.analysis.get("dependence")
        if graph is None or graph.program is not program:
            graph = analyse(program, ctx.dynamic)
        params = program.params()
        demote: set[str] = set()
        for n in program.nodes:
            reason = cache_required(n, ctx.options)
            if reason is None:
                continue
            if not graph.is_dynamic(n):
                ctx.record(self.name, n, f"cache-required ({reason}): computed at bake time")
                continue
            sources = graph.dynamic_sources(n)
            fixed = sorted(s for s in sources
                           if s not in params or params[s].attr("kind") != "material")
            if fixed or not ctx.options.demote_cache_required:
                raise CompileError(
                    f"{_where(n)}: '{n.op}' is cache-required ({reason}) but depends on "
                    f"{', '.join(sorted(sources))}, which cannot be computed at bake time")
            ctx.warn(f"{_where(n)}: '{n.op}' is cache-required ({reason}); editable "
                     f"input(s) {', '.join(sorted(sources))} demoted to static: editing them "
                     f"will not change the preview")
            ctx.record(self.name, n, f"cache-required but dynamic: demoting "
                                     f"{sorted(sources)}")
            demote |= sources
        if not demote:
            return program
        ctx.dynamic -= demote

        def fn(orig: Node, node: Node) -> Node:
            if node.op == "param" and node.attr("name") in demote:
                ctx.record(self.name, node, "editable input demoted to static: bound to its "
                                            "value")
                return bind(node)
            return node

        out = ir.rewrite(program, fn)
        ctx.analysis["dependence"] = analyse(out, ctx.dynamic)
        return out
