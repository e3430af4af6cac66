"""Split (paper 3.2): a static program that computes the cached channels and a dynamic
program that reads them.

Walking down from the shading outputs (``direct``, ``emission``, ``P``), every static
non-constant value a dynamic node consumes becomes a *channel*: an output of the static
program and a ``channel`` leaf of the dynamic program.  Constants stay inlined.  Scalar
channels count one scalar, a vec3 three; :class:`ChannelLayout` lists names, types and
scalar offsets, independently of any GL object.  Channel names are stable: the node's
origin or op (``geom.N``, ``Mat.Principled BSDF:mul``), with the node's digest appended
when two channels would share a name.

The other outputs of the lowered program (``transparency``, ``holdout``, ``alpha``,
``displacement``) are *bake outputs*: the static program computes them for the baker.
A bake output that depends on an editable material input is computed with the input's
value and a warning (visibility is fixed at bake time); one that depends on a light is
an error.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np

from .. import ir
from ..backends import numpy_backend
from ..closures import SHADING_OUTPUTS
from ..ir import Node, Program
from .bindparams import bind
from .dependence import DependenceGraph
from .manager import CompileError, PassContext


@dataclass(frozen=True)
class Channel:
    """One cached value: name, IR type, offset in scalars, size in scalars, origin."""

    name: str
    type: str
    offset: int
    size: int
    origin: str = ""


@dataclass(frozen=True)
class ChannelLayout:
    """The cached channels of one material, in storage order."""

    channels: tuple[Channel, ...]

    @property
    def scalars(self) -> int:
        """Scalars per shading sample."""
        return sum(c.size for c in self.channels)

    @property
    def names(self) -> tuple[str, ...]:
        """Channel names in order."""
        return tuple(c.name for c in self.channels)

    def channel(self, name: str) -> Channel:
        """The channel called ``name``."""
        for c in self.channels:
            if c.name == name:
                return c
        raise KeyError(f"no channel '{name}'")

    @staticmethod
    def of(entries: Iterable[tuple[str, str, str]]) -> "ChannelLayout":
        """A layout from ``(name, type, origin)`` in order (offsets follow sizes)."""
        out, off = [], 0
        for name, t, origin in entries:
            size = ir.type_size(t)
            out.append(Channel(name, t, off, size, origin))
            off += size
        return ChannelLayout(tuple(out))

    def pack(self, values: Mapping[str, Any], n: int,
             storage: str = "sample_major") -> np.ndarray:
        """Channel values by name as one float32 array, ``(n, scalars)`` sample-major (the
        default, see ``backends.glsl``) or ``(scalars, n)`` channel-major (strings as ids,
        bools and ints as floats)."""
        out = np.zeros((self.scalars, n), np.float32)
        for c in self.channels:
            v = numpy_backend.as_value(values[c.name], c.type)
            v = numpy_backend.full(v, n).astype(np.float32).reshape(n, c.size)
            out[c.offset:c.offset + c.size] = v.T
        return out if storage == "channel_major" else np.ascontiguousarray(out.T)

    def unpack(self, packed: np.ndarray, storage: str = "sample_major") -> dict[str, np.ndarray]:
        """Inverse of :meth:`pack`: typed values by channel name."""
        a = np.asarray(packed, np.float32)
        if storage != "channel_major":
            a = a.T
        out = {}
        for c in self.channels:
            v = a[c.offset:c.offset + c.size].T
            v = v[:, 0] if not ir.is_vector(c.type) else v
            if c.type in (ir.INT, ir.STRING):
                v = v.astype(np.int32)
            elif c.type == ir.BOOL:
                v = v != 0
            out[c.name] = np.ascontiguousarray(v)
        return out

    def to_json(self) -> str:
        """The layout as JSON (for the cache manifest)."""
        return json.dumps([c.__dict__ for c in self.channels])

    @staticmethod
    def from_json(text: str) -> "ChannelLayout":
        """Inverse of :meth:`to_json`."""
        return ChannelLayout(tuple(Channel(**d) for d in json.loads(text)))


@dataclass(frozen=True)
class SplitResult:
    """The two programs of a split and the channels between them."""

    static: Program
    dynamic: Program
    layout: ChannelLayout
    bake_outputs: tuple[str, ...]


def _base_name(n: Node) -> str:
    if n.op in ("geom", "param"):
        return f"{n.op}.{n.attr('name')}"
    if n.origin and n.origin.label():
        return f"{n.origin.label()}:{n.op}"
    return n.op


def split(program: Program, graph: DependenceGraph, ctx: PassContext,
          shading_outputs: Iterable[str] = SHADING_OUTPUTS) -> SplitResult:
    """Split an analysed, lowered program (see the module doc)."""
    shading = [k for k in shading_outputs if program.has_output(k)]
    bake = [k for k in program.output_names if k not in shading]
    used: dict[Node, None] = {}  # static nodes the dynamic part consumes, first use first
    for root in (program.output(k) for k in shading):
        for n in ir.topo_order([root]):
            if n in graph.dynamic:
                used.update((a, None) for a in n.args
                            if a not in graph.dynamic and a.op != "const")
        if root not in graph.dynamic and root.op != "const":
            used[root] = None
    cached = list(used)
    counts: dict[str, int] = {}
    for n in cached:
        counts[_base_name(n)] = counts.get(_base_name(n), 0) + 1
    names = {n: _base_name(n) if counts[_base_name(n)] == 1
             else f"{_base_name(n)}@{ir.digest(n)[:8]}" for n in cached}
    for n in cached:
        if n.type in (ir.TUPLE, ir.CLOSURE):
            raise CompileError(f"cannot cache a {n.type} value ({ir.node_label(n)})")
        ctx.record("split", n, f"static value used by dynamic code: cached as channel "
                               f"'{names[n]}' ({ir.type_size(n.type)} scalars)")
    layout = ChannelLayout.of((names[n], n.type, n.origin.label() if n.origin else "")
                              for n in cached)
    leaves = {n: ir.channel(names[n], n.type, origin=n.origin) for n in cached}

    shading_part = program.with_outputs(((k, program.output(k)) for k in shading),
                                        kind=ir.DYNAMIC)
    dyn = ir.rewrite(shading_part, lambda orig, node: leaves.get(orig, node))
    static_outs = [(names[n], n) for n in cached]
    for k in bake:
        node = program.output(k)
        if node in graph.dynamic:
            sources = graph.dynamic_sources(node)
            params = program.params()
            fixed = sorted(s for s in sources
                           if s not in params or params[s].attr("kind") != "material")
            if fixed:
                raise CompileError(f"{program.name}: bake output '{k}' depends on {fixed}")
            ctx.warn(f"{program.name}: '{k}' depends on editable input(s) "
                     f"{', '.join(sorted(sources))}; it is computed with their current "
                     f"values at bake time")
            node = ir.rewrite(program.with_outputs([(k, node)]),
                              lambda o, m: bind(m) if m.op == "param" and
                              m.attr("name") in sources else m).output(k)
        if any(k == name for name, _ in static_outs):
            raise CompileError(f"bake output '{k}' collides with a channel name")
        static_outs.append((k, node))
    static = program.with_outputs(static_outs, kind=ir.STATIC)
    return SplitResult(static, dyn, layout, tuple(bake))


def rebind_channels(dynamic: Program, layout: ChannelLayout,
                    constants: Mapping[str, Any] | None = None,
                    aliases: Mapping[str, str] | None = None) -> tuple[Program, ChannelLayout]:
    """Specialize a dynamic program after cache compression (paper 3.4).

    ``constants`` maps channels that are constant over the frame to their value (they
    become constants in the code); ``aliases`` maps duplicate channels to the channel
    they equal.  Returns the new program and the layout of the channels it still reads.
    """
    constants = dict(constants or {})
    aliases = dict(aliases or {})
    by_name = {c.name: c for c in layout.channels}

    def fn(orig: Node, node: Node) -> Node:
        if node.op != "channel":
            return node
        name = node.attr("name")
        seen = {name}
        while name in aliases:
            name = aliases[name]
            if name in seen:
                raise CompileError(f"channel aliases form a cycle at '{name}'")
            seen.add(name)
        if name in constants and node.type != ir.STRING:  # a string id cannot be inverted
            value = numpy_backend.as_value(constants[name], node.type)
            return ir.const(numpy_backend.to_python(value, node.type), node.type,
                            origin=node.origin)
        return ir.channel(name, node.type, origin=node.origin)

    from .constfold import ConstFold
    from .cse import CSE

    ctx = PassContext()
    out = CSE().run(ConstFold().run(ir.rewrite(dynamic, fn), ctx), ctx)
    used = out.channels()
    new_layout = ChannelLayout.of((c.name, c.type, c.origin) for c in layout.channels
                                  if c.name in used)
    missing = set(used) - set(by_name)
    if missing:
        raise CompileError(f"aliases name unknown channels {sorted(missing)}")
    return out, new_layout
