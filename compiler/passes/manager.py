"""Pass manager: runs passes in order, validates between them, keeps the rewrite trail.

Every rewrite a pass makes is recorded as a :class:`Rewrite` ``(pass, node, reason)`` in
``PassContext.trail``.  With ``debug=True`` (or ``LIGHTSPEED_DEBUG_PASSES=1`` in the
environment) the trail of each pass is printed to stderr as it runs.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from typing import Any, Iterable, Protocol, TextIO

from .. import ir
from ..ir import Node, Program


class CompileError(ir.IRError):
    """The program cannot be specialized as asked; the message names material and node."""


@dataclass(frozen=True)
class Rewrite:
    """One recorded rewrite: which pass, which node (a label), and why."""

    pass_name: str
    node: str
    reason: str

    def __str__(self) -> str:
        return f"[{self.pass_name}] {self.node}: {self.reason}"


@dataclass(frozen=True)
class CompileOptions:
    """Choices of the specializing compiler.

    ``demote_cache_required``: a cache-required op that depends on an editable material
    parameter demotes that parameter to static with a warning (True, the paper's choice)
    instead of failing.
    """

    demote_cache_required: bool = True


@dataclass
class PassContext:
    """State shared by the passes of one compilation.

    ``dynamic`` holds the names of the dynamic parameters (light parameters are always
    dynamic and need not be listed); ``analysis`` holds results such as the dependence
    graph (``analysis["dependence"]``).
    """

    dynamic: set[str] = field(default_factory=set)
    options: CompileOptions = field(default_factory=CompileOptions)
    trail: list[Rewrite] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    analysis: dict[str, Any] = field(default_factory=dict)
    debug: bool = False
    validate: bool = True
    stream: TextIO | None = None

    def record(self, pass_name: str, node: Node | str, reason: str) -> None:
        """Add one rewrite to the trail (printed at once in debug mode)."""
        label = node if isinstance(node, str) else ir.node_label(node)
        rw = Rewrite(pass_name, label, reason)
        self.trail.append(rw)
        if self.debug:
            print(f"lightspeed: {rw}", file=self.stream or sys.stderr)

    def warn(self, message: str) -> None:
        """Add a user-facing warning (and print it in debug mode)."""
        self.warnings.append(message)
        if self.debug:
            print(f"lightspeed: warning: {message}", file=self.stream or sys.stderr)


class Pass(Protocol):
    """A program-to-program transformation; ``name`` labels its trail entries."""

    name: str

    def run(self, program: Program, ctx: PassContext) -> Program:
        """Return the transformed program, recording every rewrite in ``ctx``."""
        ...


def debug_enabled(flag: bool | None = None) -> bool:
    """``flag`` if given, else whether ``LIGHTSPEED_DEBUG_PASSES`` is set to a true value."""
    if flag is not None:
        return flag
    return os.environ.get("LIGHTSPEED_DEBUG_PASSES", "") not in ("", "0", "false", "no")


class PassManager:
    """Runs a sequence of passes over a program, validating in between."""

    def __init__(self, passes: Iterable[Pass]):
        self.passes = list(passes)

    def run(self, program: Program, ctx: PassContext) -> Program:
        """Run every pass in order; validation failures name the pass that broke the IR."""
        for p in self.passes:
            program = p.run(program, ctx)
            if ctx.validate:
                try:
                    ir.validate(program)
                except ir.ValidationError as exc:
                    raise ir.ValidationError([f"after pass '{p.name}': {m}"
                                              for m in exc.problems]) from None
        return program


def format_trail(trail: Iterable[Rewrite]) -> str:
    """The trail as text, one rewrite per line."""
    return "\n".join(str(r) for r in trail)
