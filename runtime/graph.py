"""The runtime's computation graph (paper section 6): what runs after an edit.

The baker writes a graph description for exactly what the scene needs
(``compiler.bake.graphgen``, stored in the cache as ``graph.json``).  Here it becomes

* a :class:`GraphDesc`: immutable, validated nodes with typed ports and edges (a
  mismatch raises :class:`GraphError` saying what was expected);
* a :class:`Graph`: the instance of a description in a session.  It keeps, per node,
  the refinement levels at which the node's output is current and, for a stale node, the
  nodes whose change reached it.  :meth:`Graph.mark` invalidates a node and everything
  downstream of it (an edge into a node that declares ``depends_on`` carries only those
  aspects: a colour edit does not reach a shadow node); :meth:`Graph.run` executes, in
  topological order, only the stale nodes upstream of a target at one level, a batch of
  same-kind nodes at a time, through executors the session supplies;
* node *versions* (:meth:`Graph.version`): every mark stamps the nodes it reaches with
  the next tick of one clock per graph, per aspect.  A stamp never repeats, so a value
  keyed by versions is current exactly while no mark has reached its node since, and a
  node removed and added again under its name has versions its predecessor never had.

The refinement scheduler is the ``display`` node's validity: after an edit no level is
current; the next level to render is the one after the highest current one.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Collection, Iterable, Mapping

GRAPH_FORMAT = 2
PORT_TYPES = frozenset({"bvh", "params", "visibility", "colors", "level", "image"})
#: Node kinds and the output ports (name: type) each must have.
NODE_KINDS: dict[str, dict[str, str]] = {
    "shadow_geometry": {"bvh": "bvh"},
    "light": {"params": "params"},
    "shadow": {"visibility": "visibility"},
    "material": {"params": "params"},
    "translucency": {"colors": "colors"},  # issue #16: only with subsurface materials
    "shade": {"colors": "colors"},
    "light_cache": {"colors": "colors"},
    "refine": {"level": "level"},
    "gather": {"image": "image"},
    "display": {},
}
ALL = "*"  # the aspect that reaches every dependent

Executor = Callable[[list["NodeDesc"], int], None]


class GraphError(ValueError):
    """A graph description that is not what the runtime expects (the message says what)."""


@dataclass(frozen=True)
class NodeDesc:
    """One node: its kind, typed ports and the attributes the baker gave it."""

    name: str
    kind: str
    inputs: tuple[tuple[str, str], ...]
    outputs: tuple[tuple[str, str], ...]
    attrs: tuple[tuple[str, Any], ...] = ()
    depends_on: frozenset[str] | None = None  # aspects that reach it (None: all)

    def attr(self, key: str, default: Any = None) -> Any:
        """A baker-given attribute (``light``, ``material``, ``index``...)."""
        for k, v in self.attrs:
            if k == key:
                return v
        return default

    def to_json(self) -> dict[str, Any]:
        """The JSON form (graphgen's)."""
        d: dict[str, Any] = {"name": self.name, "kind": self.kind,
                             "inputs": dict(self.inputs), "outputs": dict(self.outputs)}
        d.update({k: (list(v) if isinstance(v, tuple) else v) for k, v in self.attrs})
        if self.depends_on is not None:
            d["depends_on"] = sorted(self.depends_on)
        return d


@dataclass(frozen=True)
class Edge:
    """An output port joined to an input port of the same type."""

    src: str
    src_port: str
    dst: str
    dst_port: str


def _frozen(v: Any) -> Any:
    return tuple(_frozen(x) for x in v) if isinstance(v, list) else v


@dataclass(frozen=True)
class GraphDesc:
    """A validated, immutable graph description."""

    nodes: tuple[NodeDesc, ...]
    edges: tuple[Edge, ...]
    _index: Mapping[str, int] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        succ: dict[str, list[str]] = {n.name: [] for n in self.nodes}
        pred: dict[str, list[str]] = {n.name: [] for n in self.nodes}
        for e in self.edges:
            if e.src in succ and e.dst not in succ[e.src]:
                succ[e.src].append(e.dst)
            if e.dst in pred and e.src not in pred[e.dst]:
                pred[e.dst].append(e.src)
        object.__setattr__(self, "_succ", succ)
        object.__setattr__(self, "_pred", pred)

    # ----------------------------------------------------------------- building

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "GraphDesc":
        """Parse and validate graphgen's JSON (raises :class:`GraphError`)."""
        if not isinstance(data, Mapping):
            raise GraphError(f"graph: expected a JSON object, got {type(data).__name__}")
        fmt = data.get("format")
        if fmt != GRAPH_FORMAT:
            raise GraphError(f"graph format {fmt!r}: this runtime reads format "
                             f"{GRAPH_FORMAT}; bake the scene again")
        return cls.build(data.get("nodes", []), data.get("edges", []))

    @classmethod
    def build(cls, nodes: Iterable[Mapping[str, Any]],
              edges: Iterable[Mapping[str, Any]]) -> "GraphDesc":
        """A description from JSON-shaped nodes and edges (validated)."""
        descs = []
        for raw in nodes:
            try:
                name, kind = str(raw["name"]), str(raw["kind"])
                ins, outs = dict(raw.get("inputs", {})), dict(raw.get("outputs", {}))
            except (KeyError, TypeError, ValueError) as exc:
                raise GraphError(f"graph node {raw!r}: expected name, kind, inputs and "
                                 f"outputs ({exc})") from None
            dep = raw.get("depends_on")
            attrs = tuple(sorted((k, _frozen(v)) for k, v in raw.items() if k not in
                                 ("name", "kind", "inputs", "outputs", "depends_on")))
            descs.append(NodeDesc(name, kind, tuple(sorted(ins.items())),
                                  tuple(sorted(outs.items())), attrs,
                                  None if dep is None else frozenset(dep)))
        es = []
        for raw in edges:
            try:
                (a, ap), (b, bp) = raw["from"], raw["to"]
            except (KeyError, TypeError, ValueError):
                raise GraphError(f"graph edge {raw!r}: expected "
                                 f"{{'from': [node, port], 'to': [node, port]}}") from None
            es.append(Edge(str(a), str(ap), str(b), str(bp)))
        desc = cls(tuple(descs), tuple(es), {d.name: i for i, d in enumerate(descs)})
        desc.validate()
        return desc

    def to_json(self) -> dict[str, Any]:
        """The JSON form."""
        return {"format": GRAPH_FORMAT, "nodes": [n.to_json() for n in self.nodes],
                "edges": [{"from": [e.src, e.src_port], "to": [e.dst, e.dst_port]}
                          for e in self.edges]}

    def validate(self) -> None:
        """Check names, kinds, port types, edges, single drivers and acyclicity."""
        if len(self._index) != len(self.nodes):
            seen: set[str] = set()
            dup = next(n.name for n in self.nodes if n.name in seen or seen.add(n.name))
            raise GraphError(f"graph: two nodes are named '{dup}'")
        for n in self.nodes:
            if n.kind not in NODE_KINDS:
                raise GraphError(f"graph node '{n.name}': unknown kind '{n.kind}' "
                                 f"(expected one of {', '.join(NODE_KINDS)})")
            for port, typ in n.inputs + n.outputs:
                if typ not in PORT_TYPES:
                    raise GraphError(f"graph node '{n.name}' port '{port}': unknown type "
                                     f"'{typ}' (expected one of {', '.join(sorted(PORT_TYPES))})")
            outs = dict(n.outputs)
            for port, typ in NODE_KINDS[n.kind].items():
                if outs.get(port) != typ:
                    raise GraphError(f"graph node '{n.name}' ({n.kind}): expected output "
                                     f"'{port}' of type '{typ}', got {outs.get(port)!r}")
        driven: dict[tuple[str, str], Edge] = {}
        for e in self.edges:
            a, b = self.get(e.src), self.get(e.dst)
            if a is None or b is None:
                raise GraphError(f"graph edge {e.src}.{e.src_port} -> {e.dst}.{e.dst_port}: "
                                 f"no node named '{e.src if a is None else e.dst}'")
            at, bt = dict(a.outputs).get(e.src_port), dict(b.inputs).get(e.dst_port)
            if at is None or bt is None:
                side = (f"output '{e.src_port}' of '{e.src}'" if at is None
                        else f"input '{e.dst_port}' of '{e.dst}'")
                raise GraphError(f"graph edge {e.src}.{e.src_port} -> {e.dst}.{e.dst_port}: "
                                 f"no {side}")
            if at != bt:
                raise GraphError(f"graph edge {e.src}.{e.src_port} -> {e.dst}.{e.dst_port}: "
                                 f"type '{at}' into an input that expects '{bt}'")
            if (e.dst, e.dst_port) in driven:
                raise GraphError(f"graph input {e.dst}.{e.dst_port} is driven twice")
            driven[(e.dst, e.dst_port)] = e
        for n in self.nodes:
            for port, _ in n.inputs:
                if (n.name, port) not in driven:
                    raise GraphError(f"graph input {n.name}.{port} has no edge into it")
        if sum(n.kind == "display" for n in self.nodes) != 1:
            raise GraphError("graph: expected exactly one display node")
        self.topo_order()  # raises on a cycle

    def get(self, name: str) -> NodeDesc | None:
        """The node named ``name`` (None when absent)."""
        i = self._index.get(name)
        return None if i is None else self.nodes[i]

    def node(self, name: str) -> NodeDesc:
        """The node named ``name`` (GraphError when absent)."""
        n = self.get(name)
        if n is None:
            raise GraphError(f"graph: no node named '{name}'")
        return n

    def of_kind(self, kind: str) -> list[NodeDesc]:
        """Nodes of one kind, in description order."""
        return [n for n in self.nodes if n.kind == kind]

    def successors(self, name: str) -> list[str]:
        """Names of the nodes fed by ``name``."""
        return list(self._succ.get(name, ()))  # type: ignore[attr-defined]

    def predecessors(self, name: str) -> list[str]:
        """Names of the nodes feeding ``name``."""
        return list(self._pred.get(name, ()))  # type: ignore[attr-defined]

    def topo_order(self) -> list[str]:
        """Node names, every node after the nodes feeding it (GraphError on a cycle).

        Nodes are ordered by kind (every edge of a valid graph goes from an earlier kind
        in ``NODE_KINDS`` to a later one, so all nodes of one kind run as one batch),
        then by depth (longest path from a source).
        """
        indeg = {n.name: 0 for n in self.nodes}
        pairs = {(e.src, e.dst) for e in self.edges}
        for _, b in pairs:
            indeg[b] += 1
        depth = {n.name: 0 for n in self.nodes}
        ready = [n.name for n in self.nodes if indeg[n.name] == 0]
        seen = 0
        while ready:
            cur = ready.pop()
            seen += 1
            for s in self.successors(cur):
                depth[s] = max(depth[s], depth[cur] + 1)
                indeg[s] -= 1
                if indeg[s] == 0:
                    ready.append(s)
        if seen != len(self.nodes):
            stuck = sorted(k for k, v in indeg.items() if v > 0)
            raise GraphError(f"graph has a cycle through {', '.join(stuck)}")
        kinds = list(NODE_KINDS)
        order = [n.name for n in sorted(self.nodes, key=lambda n: (
            kinds.index(n.kind), depth[n.name], self._index[n.name]))]
        pos = {name: i for i, name in enumerate(order)}
        for e in self.edges:
            if pos[e.src] >= pos[e.dst]:
                raise GraphError(f"graph edge {e.src} -> {e.dst}: a "
                                 f"'{self.node(e.src).kind}' node cannot feed a "
                                 f"'{self.node(e.dst).kind}' node")
        return order

    # ----------------------------------------------------------------- changes

    def with_added(self, nodes: Iterable[Mapping[str, Any]],
                   edges: Iterable[Mapping[str, Any]]) -> "GraphDesc":
        """A new description with ``nodes`` and ``edges`` added; the edges' target input
        ports are added to their nodes (a light reaching a shade node)."""
        data = self.to_json()
        data["nodes"] += list(nodes)
        data["edges"] += list(edges)
        byname = {n["name"]: n for n in data["nodes"]}
        for e in data["edges"]:
            dst = byname.get(e["to"][0])
            src = byname.get(e["from"][0])
            if dst is not None and src is not None and e["to"][1] not in dst["inputs"]:
                dst["inputs"][e["to"][1]] = src["outputs"].get(e["from"][1], "?")
        return GraphDesc.build(data["nodes"], data["edges"])

    def without(self, names: Iterable[str]) -> "GraphDesc":
        """A new description without the nodes ``names``, their edges and the input
        ports those edges drove."""
        gone = set(names)
        data = self.to_json()
        dropped = [e for e in data["edges"] if e["from"][0] in gone or e["to"][0] in gone]
        data["edges"] = [e for e in data["edges"] if e not in dropped]
        data["nodes"] = [n for n in data["nodes"] if n["name"] not in gone]
        for n in data["nodes"]:
            for e in dropped:
                if e["to"][0] == n["name"]:
                    n["inputs"].pop(e["to"][1], None)
        return GraphDesc.build(data["nodes"], data["edges"])


class Graph:
    """A graph description instantiated in a session (see the module docstring)."""

    def __init__(self, desc: GraphDesc, levels: int) -> None:
        self.desc = desc
        self.levels = levels
        self.debug = bool(os.environ.get("LIGHTSPEED_DEBUG_GRAPH"))
        self._order = desc.topo_order()
        self._valid: dict[str, set[int]] = {n.name: set() for n in desc.nodes}
        # node -> level -> names of the changed nodes that reached it
        self._reasons: dict[str, dict[int, set[str]]] = {
            n.name: {lv: {"(initial)"} for lv in range(levels)} for n in desc.nodes}
        self.trail: list[str] = []  # what the last run executed, in order
        self.runs: dict[str, int] = {n.name: 0 for n in desc.nodes}
        # node -> aspect -> the clock's tick at the last mark with that aspect reaching it
        self._clock = itertools.count(1)
        made = next(self._clock)
        self._stamps: dict[str, dict[str, int]] = {n.name: {ALL: made} for n in desc.nodes}

    def replace(self, desc: GraphDesc, changed: Iterable[str] = ()) -> None:
        """Adopt a changed description (a light added or removed); nodes that survive keep
        their state, new nodes and ``changed`` ones start stale."""
        old_valid, old_reasons = self._valid, self._reasons
        self.desc = desc
        self._order = desc.topo_order()
        self._valid = {n.name: set(old_valid.get(n.name, set())) for n in desc.nodes}
        self._reasons = {n.name: old_reasons.get(n.name, {lv: {"(added)"} for lv in
                                                          range(self.levels)})
                         for n in desc.nodes}
        self.runs = {n.name: self.runs.get(n.name, 0) for n in desc.nodes}
        self._stamps = {n.name: self._stamps[n.name] if n.name in old_valid else {}
                        for n in desc.nodes}
        for n in desc.nodes:
            if n.name not in old_valid:
                self.mark(n.name, ALL, "(added)")
        for name in changed:
            if desc.get(name) is not None:
                self.mark(name, ALL, name)

    def mark(self, name: str, aspect: str = ALL, reason: str | None = None) -> list[str]:
        """Invalidate ``name`` and what it reaches; returns the names invalidated."""
        self.desc.node(name)
        why = reason or name
        hit = [name]
        stack = [name]
        seen = {name}
        while stack:
            cur = stack.pop()
            for succ in self.desc.successors(cur):
                dep = self.desc.node(succ).depends_on
                if succ in seen or (dep is not None and aspect != ALL and aspect not in dep):
                    continue
                seen.add(succ)
                hit.append(succ)
                stack.append(succ)
        stamp = next(self._clock)
        for n in hit:
            self._stamps[n][aspect] = stamp
            self._valid[n].clear()
            for lv in range(self.levels):
                self._reasons[n].setdefault(lv, set()).add(why)
        if self.debug:
            print(f"[graph] mark {name} ({aspect}): {', '.join(hit)}")
        return hit

    def version(self, name: str, aspects: Collection[str] | None = None,
                ignore: Collection[str] = ()) -> int:
        """The tick of the last mark that reached ``name`` with one of ``aspects`` (None:
        any) not in ``ignore``; marks of every aspect (:data:`ALL`, and the node's
        creation) always count.

        Values computed from a node are current while its version is unchanged: key them
        by it.  Ticks come from one clock per graph and never repeat.
        """
        try:
            stamps = self._stamps[name]
        except KeyError:
            raise GraphError(f"graph: no node named '{name}'") from None
        best = 0
        for a, t in stamps.items():  # a loop: this is asked for on every edit
            if t > best and (a == ALL or ((aspects is None or a in aspects)
                                          and a not in ignore)):
                best = t
        return best

    def valid(self, name: str, level: int) -> bool:
        """Whether ``name``'s output is current at ``level``."""
        return level in self._valid[name]

    def reasons(self, name: str, level: int) -> set[str]:
        """The changed nodes that made ``name`` stale at ``level`` (empty: current)."""
        return set() if self.valid(name, level) else set(self._reasons[name].get(level, ()))

    def plan(self, target: str, level: int) -> list[str]:
        """The stale nodes upstream of ``target`` (itself included), in run order."""
        need: set[str] = set()
        stack = [target]
        while stack:
            cur = stack.pop()
            if cur in need:
                continue
            need.add(cur)
            stack.extend(self.desc.predecessors(cur))
        return [n for n in self._order if n in need and not self.valid(n, level)]

    def run(self, target: str, level: int, executors: Mapping[str, Executor]) -> list[str]:
        """Run the stale nodes upstream of ``target`` at ``level``; returns their names.

        Consecutive nodes of one kind in run order go to their executor as one batch.
        A node becomes current only after its executor returns (an exception leaves it
        stale, so the next run retries it).
        """
        todo = self.plan(target, level)
        self.trail = list(todo)
        i = 0
        while i < len(todo):
            kind = self.desc.node(todo[i]).kind
            j = i
            while j < len(todo) and self.desc.node(todo[j]).kind == kind:
                j += 1
            batch = [self.desc.node(n) for n in todo[i:j]]
            ex = executors.get(kind)
            if ex is None:
                raise GraphError(f"graph: no executor for node kind '{kind}'")
            ex(batch, level)
            for n in batch:
                self._valid[n.name].add(level)
                self._reasons[n.name][level] = set()
                self.runs[n.name] += 1
            i = j
        if self.debug:
            print(f"[graph] level {level} ran: {', '.join(todo) or '(nothing)'}")
        return todo

    def next_level(self, target: str = "display") -> int | None:
        """The refinement scheduler: the level to render next (None: final is current)."""
        done = [lv for lv in range(self.levels) if self.valid(target, lv)]
        if self.levels - 1 in done:
            return None
        return max(done) + 1 if done else 0
