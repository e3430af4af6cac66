"""Blender shader node trees (from the SceneSnapshot) lowered to IR programs.

Entry points
------------
``lower_material(snapshot, material_name, editable)`` -> ``(surface program, diagnostics)``
    The material's active Cycles output (``ShaderNodeOutputMaterial``: an exact target
    ``CYCLES`` beats ``ALL``, then the active one) becomes an :func:`ir.surface_program`.
``lower_world(snapshot)`` -> ``(surface program, diagnostics)``
    The world's output as a program whose ``surface`` is a ``background`` closure
    (texture coordinates are the view ray direction, as in Cycles' background shader).
``lower_light_tree(snapshot, light)`` -> ``(light program, params, diagnostics)``
    The light program of ``compiler.lights`` for the light's type, with the light's node
    tree (Emission colour/strength, Light Falloff, textures) multiplied into ``radiance``.

How a tree is read (Cycles' ``blender/shader.cpp`` rules)
----------------------------------------------------------
* Links that are muted, invalid, or that touch a disabled socket are ignored.
* Reroutes pass their input through.  A muted node passes, for each output, the input
  Blender's internal links pick (:func:`internal_link`: same type first, then the
  convertible type of highest priority, linked inputs preferred); an output without one,
  or whose picked input is unlinked, feeds nothing: the input it feeds keeps its own
  default (measured against Cycles).
* Node groups are inlined: a group node's outputs are the inputs of the group's active
  Group Output inside a new scope; Group Input outputs are the group node's inputs in
  the enclosing scope (linked, or the group node's socket default).  Nested groups nest.
* An unlinked input takes its socket default, except inputs Cycles links implicitly:
  ``Normal`` -> the shading normal, ``Tangent`` -> the radial tangent, texture ``Vector``
  -> Generated (UV for image textures), and the like (each node handler says which).
* Implicit conversions are Cycles' ``ConvertNode``: colour -> float is the luminance
  ``dot(rgb, (0.2126, 0.7152, 0.0722))`` (the luma of Blender's default OCIO config,
  measured against Cycles), vector -> float is the average of the components, float ->
  colour or vector broadcasts, colour <-> vector is componentwise, and a non-shader value
  linked into a shader socket becomes an Emission (a float drives its Strength, a colour
  its Color).  A shader linked into a non-shader socket is an invalid link: ignored.
* Editable inputs: an unlinked input whose ``"Material.Node.Input"`` name (``Input`` the
  socket's name or identifier; nodes inside groups are named ``Group/Inner``) is in
  ``editable`` becomes ``ir.param(name, ..., kind="material")`` with the socket default;
  the Value and RGB nodes are editable by their output name.  Every other value is a
  constant.  Light-tree Emission/Light Falloff/Value/RGB inputs become params of kind
  ``light`` named ``"Node.Input"``.

Diagnostics
-----------
Every unsupported node or feature gives a :class:`Diagnostic` naming the material and
node, with the fallback used; the lowering always succeeds.  Fallbacks: an unsupported
shader node becomes a diffuse closure of its ``Color`` input (0.8 grey without one); an
unsupported non-shader node outputs its output sockets' default values.  Approximations
(for example Principled transmission and subsurface, Beckmann distributions) are
``severity="info"`` diagnostics.

The node handlers live in :mod:`.converters` (math, colour, vector and input nodes),
:mod:`.textures` (texture and coordinate nodes) and :mod:`.principled` (closures); this
module holds the graph machinery.  See ``HANDLERS`` for the supported ``bl_idname``\\ s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

from .. import ir, nodelib
from ..closures import SHADING_NORMAL
from ..default_nodes import default_material
from ..ir import CLOSURE, COLOR, FLOAT, VEC3, Program
from ..ir import Node as IRNode
from ..scene import Light, Link, Node, NodeTree, SceneSnapshot, Socket

nodelib.load_all()

__all__ = ["Diagnostic", "Val", "Scope", "Lowerer", "lower_material", "lower_world",
           "lower_light_tree", "default_surface", "internal_link", "HANDLERS",
           "register_node", "SOCKET_TYPES", "REC709_LUMINANCE", "fold_constants"]

#: Blender socket type -> IR type of its value (ints and booleans travel as floats, as in
#: Cycles' SVM; rotations as Euler vectors).
SOCKET_TYPES: dict[str, str] = {
    "VALUE": FLOAT, "INT": FLOAT, "BOOLEAN": FLOAT, "VECTOR": VEC3, "RGBA": COLOR,
    "SHADER": CLOSURE, "ROTATION": VEC3,
}
#: Linear Rec. 709 RGB -> luminance: Cycles' ``rgb_to_y`` from Blender's default OCIO
#: config (its luma coefficients; measured against Cycles' colour -> float conversion).
REC709_LUMINANCE = (0.2126, 0.7152, 0.0722)

MATERIAL, WORLD, LIGHT = "material", "world", "light"


@dataclass(frozen=True)
class Diagnostic:
    """One message about a material, world or light tree: what, where, and the fallback.

    ``severity`` is ``warning`` (unsupported: a fallback is used) or ``info`` (supported
    with a documented approximation).
    """

    material: str
    node: str
    message: str
    severity: str = "warning"

    def __str__(self) -> str:
        where = f"node '{self.node}'" if self.node else "(material)"
        return f"{self.severity}: {self.material}: {where}: {self.message}"


@dataclass(frozen=True)
class Val:
    """A lowered socket value: the IR node and the Blender socket type it has."""

    node: IRNode
    stype: str


@dataclass(frozen=True)
class Scope:
    """A node tree being read, with the group nodes that led into it (outermost first)."""

    tree: NodeTree
    path: tuple[str, ...] = ()
    parent: "Scope | None" = None
    group_node: Node | None = None

    def label(self, node: Node) -> str:
        """The node's name, prefixed by the group nodes it sits in (``Group/Node``)."""
        return "/".join(self.path + (node.name,))


Handler = Callable[["Lowerer", Scope, Node], Mapping[str, Val]]
#: bl_idname -> handler returning the node's outputs by socket identifier.
HANDLERS: dict[str, Handler] = {}


def register_node(*idnames: str) -> Callable[[Handler], Handler]:
    """Decorator: the function lowers nodes of these ``bl_idname``\\ s."""

    def deco(fn: Handler) -> Handler:
        for name in idnames:
            HANDLERS[name] = fn
        return fn

    return deco


# --------------------------------------------------------------------------- helpers


def ir_type(stype: str) -> str:
    """The IR type of a Blender socket type (unknown types read as floats)."""
    return SOCKET_TYPES.get(stype, FLOAT)


def const_of(stype: str, default: Any) -> IRNode:
    """A socket default value as an IR constant of the socket's type."""
    t = ir_type(stype)
    if t == CLOSURE:
        return ir.closure_none()
    if t == FLOAT:
        if isinstance(default, (tuple, list)):
            default = default[0] if default else 0.0
        return ir.const(float(default or 0.0), FLOAT)
    vals = tuple(default) if isinstance(default, (tuple, list)) else (float(default or 0.0),) * 3
    vals = (tuple(vals) + (0.0, 0.0, 0.0))[:3]
    return ir.const(tuple(float(x) for x in vals), t)


def _py_default(stype: str, default: Any) -> Any:
    t = ir_type(stype)
    if t == FLOAT:
        if isinstance(default, (tuple, list)):
            default = default[0] if default else 0.0
        return float(default or 0.0)
    vals = tuple(default) if isinstance(default, (tuple, list)) else (float(default or 0.0),) * 3
    return tuple(float(x) for x in (tuple(vals) + (0.0, 0.0, 0.0))[:3])


def convert(v: Val, to: str) -> Val | None:
    """``v`` converted to socket type ``to`` as Cycles' ConvertNode does (None: invalid)."""
    if v.stype == to or (ir_type(v.stype) == ir_type(to) and to not in ("INT", "BOOLEAN")):
        return Val(v.node, to)
    src = ir_type(v.stype)
    dst = ir_type(to)
    if src == CLOSURE:
        return None  # Cycles cannot convert from a closure: the link is dropped
    node = v.node
    if dst == CLOSURE:
        if src == FLOAT:
            return Val(ir.emission(ir.cast(node, COLOR)), "SHADER")
        return Val(ir.emission(ir.cast(node, COLOR) if src == VEC3 else node), "SHADER")
    if dst == FLOAT:
        if src == COLOR:
            node = ir.dot(node, ir.const(REC709_LUMINANCE, COLOR))
        elif src == VEC3:
            node = (ir.component(node, 0) + ir.component(node, 1) + ir.component(node, 2)) \
                * (1.0 / 3.0)
        if to == "INT":
            node = ir.trunc(node)
        elif to == "BOOLEAN":
            node = ir.select(ir.ne(node, 0.0), ir.const(1.0), ir.const(0.0))
        return Val(node, to)
    if src == FLOAT:
        return Val(ir.cast(node, dst), to)
    return Val(ir.cast(node, dst), to)  # vec3 <-> color


# Blender's get_internal_link_type_priority: output type -> {input type: priority}.
_LINK_PRIORITY: dict[str, dict[str, int]] = {
    "RGBA": {"RGBA": 4, "VALUE": 3, "INT": 2, "BOOLEAN": 1},
    "VECTOR": {"VECTOR": 4, "VALUE": 3, "INT": 2, "BOOLEAN": 1},
    "VALUE": {"VALUE": 5, "INT": 4, "BOOLEAN": 3, "RGBA": 2, "VECTOR": 1},
    "INT": {"INT": 5, "VALUE": 4, "BOOLEAN": 3, "RGBA": 2, "VECTOR": 1},
    "BOOLEAN": {"BOOLEAN": 5, "INT": 4, "VALUE": 3, "RGBA": 2, "VECTOR": 1},
    "SHADER": {"SHADER": 1},
    "ROTATION": {"ROTATION": 1},
}


#: Nodes whose muted outputs may only pass some inputs (their declarations mark the
#: others ``no_muted_links``; measured with bpy's ``Node.internal_links``):
#: {node type: {output identifier or "*": eligible input identifiers, or "RGBA"}}.
_ELIGIBLE: dict[str, dict[str, Any]] = {
    **{t: {"*": "RGBA"} for t in (
        "ShaderNodeTexChecker", "ShaderNodeTexGradient", "ShaderNodeTexImage",
        "ShaderNodeTexEnvironment", "ShaderNodeTexMagic", "ShaderNodeTexNoise",
        "ShaderNodeTexVoronoi", "ShaderNodeTexWave", "ShaderNodeRadialTiling")},
    "ShaderNodeTexBrick": {"*": {"Color1", "Color2"}},
    "ShaderNodeMix": {f"Result_{k}": {f"A_{k}", f"B_{k}"}
                      for k in ("Float", "Vector", "Color", "Rotation")},
    "ShaderNodeFloatCurve": {"Value": {"Value"}},
}


def internal_link(node: Node, output: Socket) -> Socket | None:
    """The input a muted node passes to ``output`` (Blender's internal links), or None.

    Blender's rule (``node_update_internal_links``): among the available inputs of a type
    convertible to the output's, the first of highest type priority wins, except that a
    linked input replaces an unlinked choice; some nodes restrict the eligible inputs
    (``_ELIGIBLE``).  Checked against bpy for every shader node type in
    tests/blender/test_frontend_scenes.py.
    """
    if not output.enabled:
        return None
    rules = _ELIGIBLE.get(node.type, {})
    eligible = rules.get(output.identifier, rules.get("*"))
    table = _LINK_PRIORITY.get(output.type, {output.type: 1})
    chosen: Socket | None = None
    chosen_priority = -1
    chosen_linked = False
    for sock in node.inputs:
        if not sock.enabled:
            continue
        if eligible == "RGBA" and sock.type != "RGBA":
            continue
        if isinstance(eligible, set) and sock.identifier not in eligible:
            continue
        priority = table.get(sock.type, -1)
        if priority < 0:
            continue
        preferred = priority > chosen_priority or (sock.linked and not chosen_linked)
        if preferred:
            chosen, chosen_priority, chosen_linked = sock, priority, sock.linked
    return chosen


def fold_constants(node: IRNode) -> IRNode:
    """``node`` with every sub-expression over constants folded (numpy backend rules)."""
    from ..backends.numpy_backend import fold

    memo: dict[IRNode, IRNode] = {}
    for n in ir.topo_order([node]):
        args = tuple(memo[a] for a in n.args)
        new = n if all(x is y for x, y in zip(args, n.args)) else n.with_args(args)
        if args and all(ir.is_const(a) for a in args) and n.op not in ("lib", "extract"):
            folded = fold(new, args)
            if folded is not None:
                new = folded
        memo[n] = new
    return memo[node]


def default_surface(name: str) -> Program:
    """Blender's surface for objects without a material (no slot or an empty one): a
    Principled BSDF at its node defaults, as Cycles renders them from Blender (not Cycles'
    own 0.8 grey diffuse; see :mod:`..default_nodes`)."""
    snapshot = SceneSnapshot(name=name, materials={name: default_material(name)})
    return lower_material(snapshot, name)[0]


def find_output(tree: NodeTree, idname: str) -> Node | None:
    """The output node Cycles renders: exact ``CYCLES`` target, then ``ALL``; active first."""
    best: Node | None = None
    for n in tree.nodes:
        if n.type != idname:
            continue
        target = n.settings.get("target", "ALL")
        active = bool(n.settings.get("is_active_output", False))
        if target not in ("ALL", "CYCLES"):
            continue
        if best is None:
            best = n
            continue
        best_target = best.settings.get("target", "ALL")
        best_active = bool(best.settings.get("is_active_output", False))
        if target == "CYCLES" and best_target == "ALL":
            best = n
        elif target == best_target and active and not best_active:
            best = n
    return best


# --------------------------------------------------------------------------- lowering


@dataclass
class Lowerer:
    """Lowers one node tree (and the groups it uses) to IR, collecting diagnostics.

    ``mode`` is ``material``, ``world`` or ``light``; ``light_inputs`` (light mode) maps
    ``L`` and ``distance`` to the light program's nodes.
    """

    snapshot: SceneSnapshot
    owner: str
    editable: frozenset[str] = frozenset()
    mode: str = MATERIAL
    light_inputs: Mapping[str, IRNode] = field(default_factory=dict)
    diagnostics: list[Diagnostic] = field(default_factory=list)
    light_params: dict[str, Any] = field(default_factory=dict)
    _memo: dict[tuple[tuple[str, ...], str], Mapping[str, Val] | None] = \
        field(default_factory=dict)
    _links: dict[int, dict[tuple[str, str], Link]] = field(default_factory=dict)
    _busy: set[tuple[tuple[str, ...], str]] = field(default_factory=set)
    _said: set[tuple[str, str]] = field(default_factory=set)

    # ---- diagnostics

    def diag(self, scope: Scope | None, node: Node | None, message: str,
             severity: str = "warning") -> None:
        """Record a diagnostic once per (node, message)."""
        label = scope.label(node) if (scope is not None and node is not None) else \
            (node.name if node is not None else "")
        key = (label, message)
        if key in self._said:
            return
        self._said.add(key)
        self.diagnostics.append(Diagnostic(self.owner, label, message, severity))

    # ---- links

    def _link_index(self, tree: NodeTree) -> dict[tuple[str, str], Link]:
        idx = self._links.get(id(tree))
        if idx is None:
            by_name = {n.name: n for n in tree.nodes}
            idx = {}
            for ln in tree.links:
                if ln.muted or not ln.valid:
                    continue
                src, dst = by_name.get(ln.from_node), by_name.get(ln.to_node)
                if src is None or dst is None:
                    continue
                try:
                    so, si = src.output(ln.from_socket), dst.input(ln.to_socket)
                except KeyError:
                    continue
                if not so.enabled or not si.enabled:
                    continue  # Cycles skips links to/from unavailable sockets
                idx.setdefault((ln.to_node, si.identifier), ln)
            self._links[id(tree)] = idx
        return idx

    def link_to(self, scope: Scope, node: Node, sock: Socket) -> Link | None:
        """The link feeding input ``sock`` of ``node`` (None when unlinked)."""
        return self._link_index(scope.tree).get((node.name, sock.identifier))

    # ---- values

    def input_val(self, scope: Scope, node: Node, key: str,
                  implicit: Callable[[], IRNode] | None = None) -> Val:
        """Input ``key`` of ``node`` (identifier or name) as a value of the socket's type.

        Unlinked (or fed by nothing): ``implicit()`` when given (Cycles' implicit links),
        else the socket default, or a param when the input is editable.
        """
        sock = self._input_socket(node, key)
        if sock is None:
            raise KeyError(f"node '{node.name}' ({node.type}) has no input '{key}'")
        v = self.linked_value(scope, node, sock)
        if v is not None:
            out = convert(v, sock.type)
            if out is not None:
                return out
            self.diag(scope, node, f"input '{sock.name}': a shader cannot feed a "
                                   f"{sock.type.lower()} socket (link ignored)")
        if implicit is not None:
            return Val(implicit(), sock.type)
        return self.default_val(scope, node, sock)

    @staticmethod
    def _input_socket(node: Node, key: str) -> Socket | None:
        for s in node.inputs:
            if s.identifier == key and s.enabled:
                return s
        for s in node.inputs:
            if s.name == key and s.enabled:
                return s
        for s in node.inputs:
            if s.identifier == key or s.name == key:
                return s
        return None

    def has_input(self, node: Node, key: str) -> bool:
        """Whether ``node`` has an input ``key`` (enabled or not)."""
        return self._input_socket(node, key) is not None

    def is_linked(self, scope: Scope, node: Node, key: str) -> bool:
        """Whether input ``key`` receives a value through a (resolved) link."""
        sock = self._input_socket(node, key)
        return sock is not None and self.linked_value(scope, node, sock) is not None

    def default_val(self, scope: Scope, node: Node, sock: Socket) -> Val:
        """An unlinked input: its default as a constant, or a param when editable."""
        name = self.param_name(scope, node, sock)
        if name is not None:
            kind = "light" if self.mode == LIGHT else "material"
            value = _py_default(sock.type, sock.default)
            if kind == "light":
                self.light_params[name] = value
            return Val(ir.param(name, ir_type(sock.type), value, kind=kind), sock.type)
        return Val(const_of(sock.type, sock.default), sock.type)

    def param_name(self, scope: Scope, node: Node, sock: Socket) -> str | None:
        """The param name of an unlinked input, or None when it is a constant."""
        if ir_type(sock.type) == CLOSURE:
            return None
        label = scope.label(node)
        if self.mode == LIGHT:
            if node.type in _LIGHT_PARAM_NODES:
                return f"{label}.{sock.name}"
            return None
        for key in (f"{self.owner}.{label}.{sock.name}",
                    f"{self.owner}.{label}.{sock.identifier}"):
            if key in self.editable:
                return key
        return None

    def linked_value(self, scope: Scope, node: Node, sock: Socket) -> Val | None:
        """The value arriving at input ``sock`` through a link, or None."""
        ln = self.link_to(scope, node, sock)
        if ln is None:
            return None
        src = scope.tree.node(ln.from_node)
        return self.output_val(scope, src, src.output(ln.from_socket))

    def output_val(self, scope: Scope, node: Node, out: Socket) -> Val | None:
        """Output ``out`` of ``node``: reroutes, mutes and groups resolved (None: nothing)."""
        if node.type == "NodeReroute":
            inp = node.inputs[0] if node.inputs else None
            v = self.linked_value(scope, node, inp) if inp is not None else None
            return convert(v, out.type) if v is not None else None
        if node.type == "NodeGroupInput":
            return self._group_input(scope, node, out)
        if node.mute:
            # Cycles replaces a muted node by proxies along its internal links; an output
            # without one, or whose input is unlinked, feeds nothing (measured: the
            # destination input keeps its own default).
            inp = internal_link(node, out)
            v = self.linked_value(scope, node, inp) if inp is not None else None
            return convert(v, out.type) if v is not None else None
        if node.type == "ShaderNodeGroup":
            return self._group_output(scope, node, out)
        outs = self.node_outputs(scope, node)
        if outs is None:
            return None
        v = outs.get(out.identifier)
        if v is None:
            return Val(const_of(out.type, out.default), out.type)
        return v

    def _group_input(self, scope: Scope, node: Node, out: Socket) -> Val | None:
        parent, gnode = scope.parent, scope.group_node
        if parent is None or gnode is None:
            self.diag(scope, node, "Group Input outside a group: outputs are zero")
            return Val(const_of(out.type, None), out.type)
        sock = next((s for s in gnode.inputs if s.identifier == out.identifier), None)
        if sock is None:
            sock = next((s for s in gnode.inputs if s.name == out.name), None)
        if sock is None:
            return Val(const_of(out.type, out.default), out.type)
        v = self.linked_value(parent, gnode, sock)
        if v is None:
            v = self.default_val(parent, gnode, sock)
        return convert(v, out.type)

    def _group_output(self, scope: Scope, node: Node, out: Socket) -> Val | None:
        tree = self.snapshot.node_groups.get(node.group) if node.group else None
        if tree is None:
            self.diag(scope, node, f"node group '{node.group}' is missing: outputs are "
                                   "their defaults")
            return Val(const_of(out.type, out.default), out.type)
        if len(scope.path) > 64:
            self.diag(scope, node, "node groups nested too deeply (recursion?)")
            return None
        inner = Scope(tree, scope.path + (node.name,), scope, node)
        outs = [n for n in tree.nodes if n.type == "NodeGroupOutput"]
        gout = next((n for n in outs if n.settings.get("is_active_output")), None) or \
            (outs[0] if outs else None)
        if gout is None:
            return Val(const_of(out.type, out.default), out.type)
        sock = next((s for s in gout.inputs if s.identifier == out.identifier), None)
        if sock is None:
            sock = next((s for s in gout.inputs if s.name == out.name), None)
        if sock is None:
            return Val(const_of(out.type, out.default), out.type)
        v = self.linked_value(inner, gout, sock)
        if v is None:
            v = Val(const_of(sock.type, sock.default), sock.type)
        return convert(v, out.type)

    def node_outputs(self, scope: Scope, node: Node) -> Mapping[str, Val] | None:
        """All outputs of a (non-group, unmuted) node, lowered once per scope."""
        key = (scope.path, node.name)
        if key in self._memo:
            return self._memo[key]
        if key in self._busy:
            self.diag(scope, node, "cycle in the node tree: output ignored")
            return None
        self._busy.add(key)
        try:
            with ir.origin_scope(self.owner, scope.label(node)):
                handler = HANDLERS.get(node.type)
                if handler is None:
                    result = self.unsupported(scope, node)
                else:
                    result = dict(handler(self, scope, node))
        finally:
            self._busy.discard(key)
        self._memo[key] = result
        return result

    def unsupported(self, scope: Scope, node: Node, what: str | None = None) -> dict[str, Val]:
        """Fallback outputs of a node we cannot lower (and its diagnostic)."""
        outs: dict[str, Val] = {}
        shader = any(o.type == "SHADER" for o in node.outputs)
        if shader:
            color = self.input_val(scope, node, "Color").node \
                if self.has_input(node, "Color") else ir.const((0.8, 0.8, 0.8), COLOR)
            if color.type != COLOR:
                color = ir.cast(color, COLOR)
            fallback = ir.bsdf_diffuse(color=color, N=ir.geom("N"))
            self.diag(scope, node, f"{what or 'unsupported shader node ' + node.type}: "
                                   "rendered as a diffuse BSDF of its Color input "
                                   "(0.8 grey without one)")
        else:
            fallback = None
            self.diag(scope, node, f"{what or 'unsupported node ' + node.type}: outputs "
                                   "are their default values")
        for o in node.outputs:
            if o.type == "SHADER":
                outs[o.identifier] = Val(fallback, "SHADER")  # type: ignore[arg-type]
            else:
                outs[o.identifier] = Val(const_of(o.type, o.default), o.type)
        return outs

    # ---- typed accessors for handlers

    def f(self, scope: Scope, node: Node, key: str,
          implicit: Callable[[], IRNode] | None = None) -> IRNode:
        """Input ``key`` as an IR float."""
        return self._as(self.input_val(scope, node, key, implicit), "VALUE")

    def c(self, scope: Scope, node: Node, key: str,
          implicit: Callable[[], IRNode] | None = None) -> IRNode:
        """Input ``key`` as an IR color."""
        return self._as(self.input_val(scope, node, key, implicit), "RGBA")

    def v(self, scope: Scope, node: Node, key: str,
          implicit: Callable[[], IRNode] | None = None) -> IRNode:
        """Input ``key`` as an IR vec3."""
        return self._as(self.input_val(scope, node, key, implicit), "VECTOR")

    def shader(self, scope: Scope, node: Node, key: str) -> IRNode:
        """Shader input ``key`` as a closure (unlinked: no closure)."""
        sock = self._input_socket(node, key)
        if sock is None:
            return ir.closure_none()
        v = self.linked_value(scope, node, sock)
        if v is None:
            return ir.closure_none()
        c = convert(v, "SHADER")
        return c.node if c is not None else ir.closure_none()

    @staticmethod
    def _as(v: Val, stype: str) -> IRNode:
        out = convert(v, stype)
        return out.node if out is not None else const_of(stype, None)

    def normal(self, scope: Scope, node: Node, key: str = "Normal") -> IRNode:
        """A Normal input (unlinked or absent: the shading normal)."""
        if not self.has_input(node, key):
            return self.geom_normal()
        return self.v(scope, node, key, implicit=self.geom_normal)

    # ---- geometry, by mode (world and light trees see their own coordinates)

    def geom_normal(self) -> IRNode:
        """The shading normal N (world: -ray direction; light: direction toward P)."""
        if self.mode == WORLD:
            return ir.geom("I")
        if self.mode == LIGHT:
            return -self.light_inputs["L"]
        return ir.geom("N")

    def geom_incoming(self) -> IRNode:
        """Unit vector from the point toward the viewer (Cycles' ``wi``)."""
        if self.mode == LIGHT:
            return self.light_inputs["L"]
        return ir.geom("I")

    def geom_position(self) -> IRNode:
        """Shading position (world: ray direction; light: the light sample point)."""
        if self.mode == WORLD:
            return -ir.geom("I")
        if self.mode == LIGHT:
            return ir.geom("P") + self.light_inputs["L"] * self.light_inputs["distance"]
        return ir.geom("P")

    def geom_coord(self, name: str, scope: Scope, node: Node) -> IRNode:
        """A texture coordinate geometry input in this tree's mode."""
        if self.mode == MATERIAL:
            return ir.geom(name)
        # Background shaders: every coordinate is the ray direction (Cycles: sd->P = D).
        if self.mode == WORLD:
            return -ir.geom("I")
        self.diag(scope, node, f"texture coordinate '{name}' in a light tree: the world "
                               "direction from the light to the shading point is used",
                  "info")
        return -self.light_inputs["L"]

    @staticmethod
    def try_lib(name: str, *args: Any) -> tuple[IRNode, ...] | None:
        """Call LibFunc ``name`` if the node library has it (no diagnostic), else None."""
        if name not in nodelib.LIBRARY:
            return None
        return ir.lib_call(name, *args)

    def lib(self, scope: Scope, node: Node, name: str, *args: Any) -> tuple[IRNode, ...] | None:
        """Call nodelib LibFunc ``name``, or None (with a diagnostic) if it is missing."""
        if name not in nodelib.LIBRARY:
            self.diag(scope, node, f"node library function '{name}' is not available")
            return None
        return ir.lib_call(name, *args)

    def setting(self, node: Node, key: str, default: Any = None) -> Any:
        """A node property from ``settings``."""
        return node.settings.get(key, default)


#: Light-tree nodes whose unlinked inputs become light params (always dynamic).
_LIGHT_PARAM_NODES = frozenset({"ShaderNodeEmission", "ShaderNodeLightFalloff",
                                "ShaderNodeValue", "ShaderNodeRGB"})


# --------------------------------------------------------------------------- entry points


def _socket_exists(snapshot: SceneSnapshot, tree: NodeTree, path: str, sock: str) -> bool:
    """Whether ``Group/Inner`` node path names a node with input ``sock`` in ``tree``."""
    parts = path.split("/")
    for i, part in enumerate(parts):
        node = next((n for n in tree.nodes if n.name == part), None)
        if node is None:
            return False
        if i == len(parts) - 1:
            return any(s.name == sock or s.identifier == sock
                       for s in list(node.inputs) + list(node.outputs))
        sub = snapshot.node_groups.get(node.group)
        if sub is None:
            return False
        tree = sub
    return False


def _warn_unused_editable(lw: Lowerer, prefix: str, tree: NodeTree | None,
                          program: Program) -> None:
    present = set(program.params())
    for name in sorted(lw.editable - present):
        if not name.startswith(prefix + "."):
            continue
        rest = name[len(prefix) + 1:]
        path, _, sock = rest.rpartition(".")
        if tree is not None and path and _socket_exists(lw.snapshot, tree, path, sock):
            lw.diagnostics.append(Diagnostic(
                lw.owner, path, f"editable input '{name}' does not affect the preview "
                                "(linked, or a feature that is not modelled): not a param",
                "info"))
        else:
            lw.diagnostics.append(Diagnostic(
                lw.owner, "", f"editable input '{name}' matches no input of the material; "
                              "it is ignored"))


def lower_material(snapshot: SceneSnapshot, material_name: str,
                   editable: Iterable[str] = ()) -> tuple[Program, list[Diagnostic]]:
    """Lower a material of the snapshot to a surface program (see the module doc)."""
    editable = frozenset(editable)
    mat = snapshot.materials.get(material_name)
    if mat is None:
        return default_surface(material_name), [Diagnostic(
            material_name, "", "material not in the scene: Blender's default surface "
                               "(Principled BSDF at its defaults) is used")]
    if mat.node_tree is None:
        col = ir.const(tuple(float(c) for c in mat.diffuse_color[:3]), COLOR)
        return ir.surface_program(material_name, ir.bsdf_diffuse(color=col, N=ir.geom("N"))), []
    lw = Lowerer(snapshot, material_name, editable, MATERIAL)
    tree = mat.node_tree
    scope = Scope(tree)
    out = find_output(tree, "ShaderNodeOutputMaterial")
    if out is None:
        lw.diagnostics.append(Diagnostic(material_name, "", "no Material Output node: the "
                                                            "surface is black"))
        surface = ir.closure_none()
    bumped = None
    if out is not None:
        with ir.origin_scope(material_name, out.name):
            surface = lw.shader(scope, out, "Surface")
            for key, what in (("Volume", "volume shaders"), ("Thickness", "thickness")):
                if lw.has_input(out, key) and lw.is_linked(scope, out, key):
                    lw.diag(scope, out, f"{what} not supported: input ignored")
            if lw.has_input(out, "Displacement") and lw.is_linked(scope, out, "Displacement"):
                # Cycles' default displacement method, Bump Only: the displacement only
                # perturbs the shading normal, which every node then sees as N.
                from .textures import displacement_as_bump

                lw.diag(scope, out, "displacement rendered as bump mapping (Cycles' default "
                                    "'Bump Only' method)", "info")
                bumped = displacement_as_bump(lw, scope, out, lw.v(scope, out, "Displacement"))
                prog = ir.Program("s", (("s", surface),))
                surface = ir.substitute(prog, {ir.geom("N"): bumped}).output("s")
    program = ir.surface_program(material_name, surface)
    if bumped is not None:  # sd->N itself is bumped: no bump shadowing against it
        program = Program(program.name, program.outputs + ((SHADING_NORMAL, bumped),),
                          program.kind, program.meta)
    _warn_unused_editable(lw, material_name, tree, program)
    return program, lw.diagnostics


def lower_world(snapshot: SceneSnapshot) -> tuple[Program, list[Diagnostic]]:
    """Lower the world to a program whose ``surface`` is a ``background`` closure."""
    world = snapshot.world
    if world is None:
        return ir.surface_program("World", ir.background(color=ir.const((0.0, 0.0, 0.0),
                                                                         COLOR))), []
    if world.node_tree is None:
        col = tuple(float(c) * float(world.strength) for c in world.color[:3])
        return ir.surface_program(world.name, ir.background(color=ir.const(col, COLOR))), []
    lw = Lowerer(snapshot, world.name, frozenset(), WORLD)
    scope = Scope(world.node_tree)
    out = find_output(world.node_tree, "ShaderNodeOutputWorld")
    if out is None:
        return ir.surface_program(world.name, ir.background(
            color=ir.const((0.0, 0.0, 0.0), COLOR))), [
            Diagnostic(world.name, "", "no World Output node: the background is black")]
    with ir.origin_scope(world.name, out.name):
        closure = lw.shader(scope, out, "Surface")
        surface = _background_of(lw, scope, out, closure)
    return ir.surface_program(world.name, surface), lw.diagnostics


def _emission_sum(lw: Lowerer, scope: Scope, node: Node, closure: IRNode, what: str) -> IRNode:
    """Sum of the emission/background lobes of a closure tree (other lobes: diagnostic)."""
    from ..closures import flatten

    total: IRNode | None = None
    for w, lobe in flatten(closure):
        if lobe.op in ("emission", "background"):
            term = lobe.args[0] if w is None else w * lobe.args[0]
        else:
            lw.diag(scope, node, f"{lobe.op} in a {what} is ignored (only emission counts)")
            continue
        total = term if total is None else total + term
    return total if total is not None else ir.const((0.0, 0.0, 0.0), COLOR)


def _background_of(lw: Lowerer, scope: Scope, node: Node, closure: IRNode) -> IRNode:
    return ir.background(color=_emission_sum(lw, scope, node, closure, "world"))


def lower_light_tree(snapshot: SceneSnapshot, light: Light
                     ) -> tuple[Program, dict[str, Any], list[Diagnostic]]:
    """The light program of ``light`` with its node tree applied (see the module doc).

    Returns the program, the values of the node-tree params it adds (their socket
    defaults; merge them into the light's parameter values) and diagnostics.  A light
    without a node tree gets the shared program of its type unchanged.
    """
    from ..lights import light_program_for

    base = light_program_for(light.type)
    if light.node_tree is None:
        return base, {}, []
    lw = Lowerer(snapshot, light.name, frozenset(), LIGHT,
                 light_inputs={"L": base.output("L"), "distance": base.output("distance")})
    scope = Scope(light.node_tree)
    out = find_output(light.node_tree, "ShaderNodeOutputLight")
    if out is None:
        return base, {}, [Diagnostic(light.name, "", "light node tree has no Light Output "
                                                     "node: the tree is ignored")]
    with ir.origin_scope(light.name, out.name):
        closure = lw.shader(scope, out, "Surface")
        if closure.op == "closure_none" and not lw.is_linked(scope, out, "Surface"):
            return base, {}, lw.diagnostics  # unlinked output: Cycles keeps the light as is
        factor = _emission_sum(lw, scope, out, closure, "light tree")
    if ir.is_const(factor) and ir.const_value(factor) == (1.0, 1.0, 1.0):
        return base, dict(lw.light_params), lw.diagnostics
    prog = ir.light_program(
        light.type, L=base.output("L"), radiance=base.output("radiance") * factor,
        distance=base.output("distance"), diffuse_factor=base.output("diffuse_factor"),
        specular_factor=base.output("specular_factor"))
    return prog, dict(lw.light_params), lw.diagnostics


# Register the node handlers (they import this module's machinery).
from . import converters, principled, textures  # noqa: E402,F401
