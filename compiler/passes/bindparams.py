"""Bind non-editable material inputs to their values (constants), so they fold away."""

from __future__ import annotations

from .. import ir
from ..ir import Node, Program
from .manager import PassContext


def is_bindable(node: Node, dynamic: set[str]) -> bool:
    """A material ``param`` the user did not mark editable (light/uniform params never)."""
    return node.op == "param" and node.attr("kind") == "material" \
        and node.attr("name") not in dynamic


def bind(node: Node) -> Node:
    """The constant a ``param`` node stands for: its default value."""
    return ir.const(node.attr("default"), node.type, origin=node.origin)


class BindStaticParams:
    """Replace every non-editable material ``param`` by a constant of its default."""

    name = "bindparams"

    def run(self, program: Program, ctx: PassContext) -> Program:
        """See the class docstring."""

        def fn(orig: Node, node: Node) -> Node:
            if is_bindable(node, ctx.dynamic):
                ctx.record(self.name, node, "material input not marked editable: bound to "
                                            f"its value {node.attr('default')!r}")
                return bind(node)
            return node

        return ir.rewrite(program, fn)
