"""Dead-code elimination from the output nodes (paper 3.1: outputs join an *output* node).

A program is the set of nodes reachable from its outputs, so removing an output removes
every node only it used; this pass keeps the requested outputs and records what died.
"""

from __future__ import annotations

from typing import Iterable

from .. import ir
from ..ir import Program
from .manager import PassContext


class DeadCodeElimination:
    """Keep only the outputs ``keep`` (all when None) and the nodes they reach."""

    name = "dce"

    def __init__(self, keep: Iterable[str] | None = None):
        self.keep = tuple(keep) if keep is not None else None

    def run(self, program: Program, ctx: PassContext) -> Program:
        """See the class docstring."""
        names = [n for n in program.output_names if self.keep is None or n in self.keep]
        out = program.with_outputs((n, program.output(n)) for n in names)
        live = set(out.nodes)
        dropped = [n for n in program.output_names if n not in names]
        for node in program.nodes:
            if node not in live and not ir.OPS[node.op].leaf:
                ctx.record(self.name, node, f"not reachable from the outputs {names} "
                                            f"(dropped outputs {dropped})")
        return out
