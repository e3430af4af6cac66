"""Common-subexpression elimination: structurally equal nodes become one object.

Nodes hash and compare structurally, so CSE is a dict lookup: rebuilding the program
bottom-up through one ``dict`` maps every duplicate onto the first node of its class.
"""

from __future__ import annotations

from .. import ir
from ..ir import Node, Program
from .manager import PassContext


def _objects(program: Program) -> list[Node]:
    """Every distinct node *object* reachable from the outputs, arguments first."""
    order: list[Node] = []
    seen: set[int] = set()
    for _, root in program.outputs:
        stack: list[tuple[Node, int]] = [(root, 0)]
        while stack:
            n, i = stack.pop()
            if i < len(n.args):
                stack.append((n, i + 1))
                if id(n.args[i]) not in seen:
                    stack.append((n.args[i], 0))
            elif id(n) not in seen:
                seen.add(id(n))
                order.append(n)
    return order


class CSE:
    """Merge structurally identical subexpressions (see module doc)."""

    name = "cse"

    def run(self, program: Program, ctx: PassContext) -> Program:
        """See the class docstring."""
        canon: dict[Node, Node] = {}
        for n in _objects(program):
            first = canon.setdefault(n, n)
            if first is not n:
                ctx.record(self.name, n, f"identical to {ir.node_label(first)}: merged")
        # ``rewrite`` memoizes structurally, so rebuilding alone maps every duplicate
        # onto the first object of its class.
        return ir.rewrite(program, lambda orig, node: node)
