"""IR programs as JSON, exactly (floats by their hex form), for the cache directory.

A program is stored as its nodes in topological order, each naming its arguments by
index, so loading rebuilds the same structurally-equal nodes without re-running the
compiler.  No code is executed on load: only ``ir.Node`` values are constructed, and
every op is checked against the op table.
"""

from __future__ import annotations

import json
from typing import Any

from . import ir
from .ir import Node, Origin, Program

FORMAT = 1


def _enc(v: Any) -> Any:
    if isinstance(v, bool) or v is None or isinstance(v, (int, str)):
        return v
    if isinstance(v, float):
        return {"f": v.hex()}
    if isinstance(v, tuple):
        return {"t": [_enc(x) for x in v]}
    raise TypeError(f"cannot store IR attribute {v!r}")


def _dec(v: Any) -> Any:
    if isinstance(v, dict):
        if "f" in v:
            return float.fromhex(v["f"])
        if "t" in v:
            return tuple(_dec(x) for x in v["t"])
        raise ValueError(f"bad IR attribute {v!r}")
    return v


def program_to_json(program: Program) -> dict[str, Any]:
    """A JSON-able description of ``program``."""
    nodes = program.nodes
    index = {n: k for k, n in enumerate(nodes)}  # structural: equal nodes share an index
    out = []
    for n in nodes:
        d: dict[str, Any] = {"op": n.op, "type": n.type,
                             "args": [index[a] for a in n.args]}
        if n.attrs:
            d["attrs"] = [[k, _enc(v)] for k, v in n.attrs]
        if n.origin is not None:
            d["origin"] = [n.origin.material, n.origin.node, n.origin.socket]
        out.append(d)
    return {"format": FORMAT, "name": program.name, "kind": program.kind,
            "meta": [[k, _enc(v)] for k, v in program.meta],
            "nodes": out,
            "outputs": [[name, index[node]] for name, node in program.outputs]}


def program_from_json(data: dict[str, Any]) -> Program:
    """Rebuild a program written by :func:`program_to_json`."""
    if data.get("format") != FORMAT:
        raise ir.IRError(f"IR format {data.get('format')}, this build reads {FORMAT}")
    nodes: list[Node] = []
    for k, d in enumerate(data["nodes"]):
        if d["op"] not in ir.OPS:
            raise ir.IRError(f"stored program '{data.get('name')}': unknown op '{d['op']}'")
        args = tuple(nodes[i] for i in d["args"])
        if any(i >= k for i in d["args"]):
            raise ir.IRError(f"stored program '{data.get('name')}': node {k} uses a later node")
        origin = Origin(*d["origin"]) if d.get("origin") else None
        attrs = tuple((a, _dec(v)) for a, v in d.get("attrs", []))
        nodes.append(Node(d["op"], d["type"], args, attrs, origin))
    outputs = tuple((name, nodes[i]) for name, i in data["outputs"])
    meta = tuple((k, _dec(v)) for k, v in data.get("meta", []))
    return Program(data["name"], outputs, data["kind"], meta)


def dumps(program: Program) -> str:
    """``program`` as a JSON string."""
    return json.dumps(program_to_json(program), separators=(",", ":"))


def loads(text: str) -> Program:
    """Inverse of :func:`dumps`."""
    return program_from_json(json.loads(text))
