"""The runtime's computation graph: validation, invalidation, only stale nodes run."""

from __future__ import annotations

import pytest

from lightspeed.compiler.bake import graphgen
from lightspeed.runtime.graph import ALL, Graph, GraphDesc, GraphError


def _desc(lights=(("Key", True), ("Fill", False)), materials=("Floor", "Box")) -> GraphDesc:
    shades = [graphgen.material_node(m) for m in materials]
    nodes = [{"name": "shadow_geometry", "kind": "shadow_geometry", "inputs": {},
              "outputs": {"bvh": "bvh"}}]
    edges = []
    for name, casts in lights:
        ln, le = graphgen.light_nodes(name, casts, shades)
        nodes += ln
        edges += le
    for k, s in enumerate(shades):
        ins = {e["to"][1]: "params" if e["to"][1].endswith("params") else "visibility"
               for e in edges if e["to"][0] == s}
        nodes.append({"name": s, "kind": "shade", "inputs": ins, "outputs": {"colors": "colors"},
                      "index": k, "material": materials[k]})
    nodes.append({"name": "light_cache", "kind": "light_cache",
                  "inputs": {f"{s}/colors": "colors" for s in shades},
                  "outputs": {"colors": "colors"}})
    edges += [{"from": [s, "colors"], "to": ["light_cache", f"{s}/colors"]} for s in shades]
    nodes += [{"name": "refine", "kind": "refine", "inputs": {}, "outputs": {"level": "level"}},
              {"name": "gather", "kind": "gather", "inputs": {"colors": "colors", "level": "level"},
               "outputs": {"image": "image"}},
              {"name": "display", "kind": "display", "inputs": {"image": "image"}, "outputs": {}}]
    edges += [{"from": ["light_cache", "colors"], "to": ["gather", "colors"]},
              {"from": ["refine", "level"], "to": ["gather", "level"]},
              {"from": ["gather", "image"], "to": ["display", "image"]}]
    return GraphDesc.build(nodes, edges)


def _run_all(g: Graph, level: int) -> list[str]:
    seen: list[str] = []
    ex = {k: (lambda nodes, lv: seen.extend(n.name for n in nodes)) for k in
          ("shadow_geometry", "light", "shadow", "material", "shade", "light_cache", "refine",
           "gather", "display")}
    g.run("display", level, ex)
    return seen


def test_json_round_trip_and_format() -> None:
    d = _desc()
    assert GraphDesc.from_json(d.to_json()) == d
    with pytest.raises(GraphError, match="format 1.*reads format 2"):
        GraphDesc.from_json({**d.to_json(), "format": 1})


@pytest.mark.parametrize("mutate, message", [
    (lambda j: j["nodes"].append({"name": "x", "kind": "teapot", "inputs": {}, "outputs": {}}),
     "unknown kind 'teapot'"),
    (lambda j: j["edges"].append({"from": ["light:Key", "params"], "to": ["gather", "colors"]}),
     "type 'params' into an input that expects 'colors'"),
    (lambda j: j["edges"].append({"from": ["light_cache", "colors"], "to": ["gather", "colors"]}),
     "driven twice"),
    (lambda j: j["edges"].pop(), "has no edge into it"),
    (lambda j: j["nodes"].append(dict(j["nodes"][1])), "two nodes are named 'light:Key'"),
    (lambda j: next(n for n in j["nodes"] if n["name"] == "gather")["outputs"].clear(),
     "expected output 'image' of type 'image'"),
])
def test_mismatches_say_what_was_expected(mutate, message) -> None:
    j = _desc().to_json()
    mutate(j)
    with pytest.raises(GraphError, match=message):
        GraphDesc.build(j["nodes"], j["edges"])


def test_an_edge_against_the_kind_order_is_refused() -> None:
    j = _desc().to_json()
    j["nodes"].append({"name": "weird", "kind": "light", "inputs": {"c": "colors"},
                       "outputs": {"params": "params"}})
    j["edges"].append({"from": ["light_cache", "colors"], "to": ["weird", "c"]})
    with pytest.raises(GraphError, match="cannot feed"):
        GraphDesc.build(j["nodes"], j["edges"])


def test_first_run_runs_everything_then_nothing() -> None:
    g = Graph(_desc(), 4)
    first = _run_all(g, 0)
    assert set(first) == {n.name for n in g.desc.nodes}
    assert _run_all(g, 0) == []
    assert g.next_level() == 1
    assert set(_run_all(g, 3)) == {n.name for n in g.desc.nodes}
    assert g.next_level() is None


def test_colour_edit_does_not_reach_shadows_but_a_move_does() -> None:
    g = Graph(_desc(), 4)
    _run_all(g, 3)
    hit = g.mark("light:Key", "color")
    assert "shadow:Key" not in hit and "shade:Floor" in hit and "display" in hit
    ran = _run_all(g, 3)
    assert "shadow:Key" not in ran and "light:Fill" not in ran and "shadow_geometry" not in ran
    assert ran[:1] == ["light:Key"] and "gather" in ran
    g.mark("light:Key", graphgen.SHAPE_ASPECT)
    assert g.next_level() == 0  # an edit restarts the refinement at 4x4
    assert "shadow:Key" in _run_all(g, 3)
    assert g.next_level() is None


def test_reasons_name_what_changed_and_clear_after_the_run() -> None:
    g = Graph(_desc(), 4)
    _run_all(g, 0)
    g.mark("light:Fill", ALL, "light:Fill")
    assert g.reasons("shade:Box", 0) == {"light:Fill"}
    _run_all(g, 0)
    assert g.reasons("shade:Box", 0) == set()
    assert g.reasons("shade:Box", 2) >= {"light:Fill"}


def test_a_failing_executor_leaves_its_nodes_stale() -> None:
    g = Graph(_desc(), 4)

    def boom(nodes, level):
        raise RuntimeError("GPU lost")

    ex = {k: (lambda n, lv: None) for k in ("shadow_geometry", "light", "shadow", "material",
                                            "light_cache", "refine", "gather", "display")}
    ex["shade"] = boom
    with pytest.raises(RuntimeError):
        g.run("display", 0, ex)
    assert not g.valid("shade:Box", 0) and not g.valid("display", 0)
    assert g.valid("light:Key", 0)


def test_adding_and_removing_a_light_changes_only_its_nodes() -> None:
    g = Graph(_desc(), 4)
    _run_all(g, 3)
    nodes, edges = graphgen.light_nodes("Rim", True, ["shade:Box"])
    g.replace(g.desc.with_added(nodes, edges))
    assert "Rim/visibility" in dict(g.desc.node("shade:Box").inputs)
    ran = _run_all(g, 3)
    assert {"light:Rim", "shadow:Rim", "shade:Box", "gather"} <= set(ran)
    assert "shade:Floor" not in ran and "shadow:Key" not in ran
    g.replace(g.desc.without(["light:Rim", "shadow:Rim"]), changed=["shade:Box"])
    assert "Rim/params" not in dict(g.desc.node("shade:Box").inputs)
    assert set(_run_all(g, 3)) == {"shade:Box", "light_cache", "gather", "display"}


def test_versions_change_with_the_marks_of_their_aspects_and_never_repeat() -> None:
    g = Graph(_desc(), 4)
    key = g.version("light:Key")
    shape = g.version("light:Key", aspects=(graphgen.SHAPE_ASPECT,))
    g.mark("light:Key", "rescale")
    assert g.version("light:Key") > key
    assert g.version("light:Key", ignore=("rescale",)) == key
    assert g.version("light:Key", aspects=(graphgen.SHAPE_ASPECT,)) == shape
    assert g.version("shadow:Key") == g.version("shadow:Key", ignore=("rescale",))  # not reached
    g.mark("light:Key", graphgen.SHAPE_ASPECT)
    moved = g.version("light:Key", aspects=(graphgen.SHAPE_ASPECT,))
    assert moved > shape and g.version("shadow:Key") == moved
    seen = {g.version("light:Key", ignore=("rescale",)), key}
    # Removed and added again under its name: versions its predecessor never had.
    d = g.desc
    g.replace(d.without(["light:Key", "shadow:Key"]))
    with pytest.raises(GraphError, match="no node named 'light:Key'"):
        g.version("light:Key")
    ln, le = graphgen.light_nodes("Key", True, [graphgen.material_node("Floor")])
    g.replace(g.desc.with_added(ln, le))
    again = g.version("light:Key", aspects=(graphgen.SHAPE_ASPECT,))
    assert again > moved and again not in seen
    assert g.version("light:Key", ignore=("rescale",)) == again  # made by one ALL mark
    # A mark of every aspect counts for every question.
    g.mark("light:Key", ALL)
    assert g.version("light:Key", aspects=("nothing",)) > again
