"""Dependence analysis (paper 3.1): which expressions depend on dynamic parameters.

The dependence graph has an edge from every node to each of its users, plus a *dynamic*
node joined to the dynamic sources: every light parameter, the light inputs and light
samples, uniforms, and the material inputs the user marked editable (names
``"Material.Node.Input"``).  An expression is dynamic iff the dynamic node reaches it;
since the graph is a DAG, one forward sweep in topological order computes reachability.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

from .. import ir
from ..ir import Node, Program
from .manager import PassContext

#: Label of the dependence graph's dynamic node (the root every dynamic value hangs from).
DYNAMIC_NODE = "<dynamic>"


def dynamic_source(node: Node, dynamic: Iterable[str] | set[str]) -> str | None:
    """The name of the dynamic source ``node`` is, or None if it is not one."""
    if node.op == "light":
        return f"light:{node.attr('name')}"
    if node.op == "light_sample":
        return "light_sample"
    if node.op == "param":
        kind, name = node.attr("kind"), node.attr("name")
        if kind in ("light", "uniform") or name in dynamic:
            return name
    return None


@dataclass
class DependenceGraph:
    """Users of every node and the set of dynamic nodes of one program."""

    program: Program
    dynamic_params: frozenset[str]
    users: dict[Node, list[Node]] = field(default_factory=dict)
    dynamic: set[Node] = field(default_factory=set)
    sources: dict[Node, str] = field(default_factory=dict)

    def is_dynamic(self, node: Node) -> bool:
        """True iff the dynamic node reaches ``node``."""
        return node in self.dynamic

    def dynamic_sources(self, node: Node) -> set[str]:
        """Every dynamic source ``node`` depends on."""
        found: set[str] = set()
        for n in ir.topo_order([node]):
            if n in self.sources:
                found.add(self.sources[n])
        return found

    def static_nodes(self) -> list[Node]:
        """The nodes the dynamic node does not reach, in topological order."""
        return [n for n in self.program.nodes if n not in self.dynamic]


def analyse(program: Program, dynamic: Iterable[str]) -> DependenceGraph:
    """Build the dependence graph of ``program`` for these dynamic parameter names."""
    names = frozenset(dynamic)
    g = DependenceGraph(program, names)
    for n in program.nodes:
        g.users.setdefault(n, [])
        for a in n.args:
            g.users.setdefault(a, []).append(n)
        src = dynamic_source(n, names)
        if src is not None:
            g.sources[n] = src
            g.dynamic.add(n)  # edge from the dynamic node
        elif any(a in g.dynamic for a in n.args):
            g.dynamic.add(n)
    return g


class DependenceAnalysis:
    """Store the dependence graph in ``ctx.analysis["dependence"]`` (no rewrites)."""

    name = "dependence"

    def run(self, program: Program, ctx: PassContext) -> Program:
        """See the class docstring."""
        ctx.analysis["dependence"] = analyse(program, ctx.dynamic)
        return program
