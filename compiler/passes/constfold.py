"""Constant folding with the numpy backend's own op table, plus exact identities.

Folding evaluates an op whose arguments are all constants with
:func:`backends.numpy_backend.fold` (the same table, the same float32 arithmetic), so a
folded program computes bit-for-bit what the unfolded one does.  The algebraic rewrites
are only the exact ones: ``x*1``, ``1*x``, ``x/1``, ``x-(+0)``, ``x+(-0)``, ``--x`` and
``select`` with a constant condition (``x+0`` is not: it turns -0 into +0).
"""

from __future__ import annotations

import math
from typing import Any

from .. import ir
from ..backends import numpy_backend
from ..ir import Node, Program
from .manager import PassContext


def _all(v: Any, pred) -> bool:
    return all(pred(x) for x in (v if isinstance(v, tuple) else (v,)))


def _is(node: Node, pred) -> bool:
    return ir.is_const(node) and _all(ir.const_value(node), pred)


def _one(x: Any) -> bool:
    return not isinstance(x, bool) and x == 1


def _pos_zero(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x == 0 \
        and math.copysign(1.0, x) > 0


def _neg_zero(x: Any) -> bool:
    return isinstance(x, float) and x == 0 and math.copysign(1.0, x) < 0


def identity(node: Node) -> tuple[Node, str] | None:
    """An exact simplification of ``node`` and its reason, or None."""
    a = node.args

    def keep(x: Node) -> Node | None:
        return x if x.type == node.type else None  # a broadcast changes the type

    rules = {
        "mul": lambda: (keep(a[0]) if _is(a[1], _one) else None)
        or (keep(a[1]) if _is(a[0], _one) else None),
        "div": lambda: keep(a[0]) if _is(a[1], _one) else None,
        "sub": lambda: keep(a[0]) if _is(a[1], _pos_zero) else None,
        "add": lambda: (keep(a[0]) if _is(a[1], _neg_zero) else None)
        or (keep(a[1]) if _is(a[0], _neg_zero) else None),
        "neg": lambda: a[0].args[0] if a[0].op == "neg" else None,
        "select": lambda: (a[1] if ir.const_value(a[0]) else a[2]) if ir.is_const(a[0])
        else None,
    }
    rule = rules.get(node.op)
    if rule is None:
        return None
    out = rule()
    if out is None:
        return None
    reasons = {"select": "constant condition selects one branch"}
    return out, reasons.get(node.op, f"exact identity of {node.op}")


class ConstFold:
    """Fold constant subexpressions and apply exact identities (see module doc)."""

    name = "constfold"

    def run(self, program: Program, ctx: PassContext) -> Program:
        """See the class docstring."""

        def fn(orig: Node, node: Node) -> Node:
            spec = ir.OPS[node.op]
            if spec.leaf or spec.category == "closure" or node.op == "lib":
                return node
            if node.op == "extract":
                lib = node.args[0]
                if all(ir.is_const(x) for x in lib.args):
                    out = numpy_backend.fold_extract(node, lib.args)
                    if out is not None:
                        ctx.record(self.name, node, f"library op {lib.attr('func')} over "
                                                    f"constants = {ir.const_value(out)!r}")
                        return out
                return node
            if node.args and all(ir.is_const(x) for x in node.args):
                out = numpy_backend.fold(node, node.args)
                if out is not None:
                    ctx.record(self.name, node,
                               f"constant arguments: folded to {ir.const_value(out)!r}")
                    return out
            simplified = identity(node)
            if simplified is not None:
                out, reason = simplified
                ctx.record(self.name, node, f"{reason}: replaced by {ir.node_label(out)}")
                return out
            return node

        return ir.rewrite(program, fn)
