"""The computation graph a bake generates for the runtime (paper section 6).

The graph says which passes the scene needs and how data flows between them; the runtime
(``runtime.graph``) instantiates it and, after an edit, re-runs only the nodes the edit
reaches.  Nodes:

* ``shadow_geometry``   the shadow BVH, only when some light casts shadows;
* ``light:<name>``      a light's parameters (output ``params``);
* ``shadow:<name>``     its visibility at the shading samples, only for lights that cast
  shadows; it depends only on the light's *shape* (a colour edit does not reach it);
* ``material:<name>``   the editable inputs of a material, only for materials that have
  some;
* ``translucency``      the subsurface pass (irradiance points, hierarchy, lookups), only
  when a material of the bake scatters below its surface; it feeds the shade nodes of
  those materials;
* ``shade:<material>``  the material's dynamic program over its samples, for the lights
  that reach it (light linking prunes the others) with their shadows;
* ``light_cache``       per refinement level, the sum of the lights not being edited;
* ``gather``            the indirect-framebuffer gather, per level;
* ``refine``            the refinement scheduler (4x4, 2x2, one entry per pixel, full);
* ``display``           the newest finished level.

Ports are typed (``bvh``, ``params``, ``visibility``, ``colors``, ``level``, ``image``);
an edge joins an output to an input of the same type.  Format 2: edges are
``{"from": [node, port], "to": [node, port]}`` (node names may contain dots).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .ifb import LEVELS

GRAPH_FORMAT = 2
#: What a light edit can change: ``shape`` reaches shadows, ``color`` does not.
SHAPE_ASPECT = "shape"
WORLD = "World"


def material_node(name: str) -> str:
    """The graph name of a material's shade node."""
    return f"shade:{name or '(default)'}"


def light_nodes(name: str, casts: bool, reached: list[str]) -> tuple[list[dict], list[dict]]:
    """Nodes and edges for one light reaching the shade nodes ``reached``.

    Used by the bake and by the runtime when a light is added.
    """
    nodes = [{"name": f"light:{name}", "kind": "light", "inputs": {},
              "outputs": {"params": "params"}, "light": name}]
    edges = []
    if casts:
        nodes.append({"name": f"shadow:{name}", "kind": "shadow",
                      "inputs": {"params": "params", "bvh": "bvh"},
                      "outputs": {"visibility": "visibility"}, "light": name,
                      "depends_on": [SHAPE_ASPECT]})
        edges += [_edge(f"light:{name}", "params", f"shadow:{name}", "params"),
                  _edge("shadow_geometry", "bvh", f"shadow:{name}", "bvh")]
    for shade in reached:
        edges.append(_edge(f"light:{name}", "params", shade, f"{name}/params"))
        if casts:
            edges.append(_edge(f"shadow:{name}", "visibility", shade, f"{name}/visibility"))
    return nodes, edges


def _edge(a: str, ap: str, b: str, bp: str) -> dict[str, list[str]]:
    return {"from": [a, ap], "to": [b, bp]}


def reached_materials(result: Any, light: Any) -> list[int]:
    """Indices of the materials some of whose samples ``light`` reaches (light linking)."""
    from .shade import receiver_mask

    mask = None if light is None else receiver_mask(result.scene, light, result.instances,
                                                    result.sample_instance)
    return [k for k, m in enumerate(result.materials)
            if m.count and (mask is None or bool(np.any(mask[m.start:m.start + m.count])))]


def scene_graph(result: Any) -> dict[str, Any]:
    """The graph (JSON-able) for a bake result."""
    scene = result.scene
    nodes: list[dict[str, Any]] = []
    edges: list[dict[str, list[str]]] = []
    shades = [material_node(m.name) for m in result.materials]
    names = [lt.name for lt in scene.lights] + ([WORLD] if max(result.background) > 0 else [])
    casts = {n: n == WORLD or scene.light(n).cast_shadow for n in names}
    if any(casts.values()):
        nodes.append({"name": "shadow_geometry", "kind": "shadow_geometry", "inputs": {},
                      "outputs": {"bvh": "bvh"}})
    inputs: dict[str, dict[str, str]] = {s: {} for s in shades}
    for name in names:
        reached = reached_materials(result, None if name == WORLD else scene.light(name))
        ln, le = light_nodes(name, casts[name], [shades[k] for k in reached])
        nodes += ln
        edges += le
        for k in reached:
            inputs[shades[k]][f"{name}/params"] = "params"
            if casts[name]:
                inputs[shades[k]][f"{name}/visibility"] = "visibility"
    tr = getattr(result, "translucency", None)
    if tr is not None:  # issue #16: the subsurface pass, only when a material needs it
        t_in = {f"{name}/params": "params" for name in names}
        if any(casts.values()):
            t_in["bvh"] = "bvh"
        nodes.append({"name": "translucency", "kind": "translucency", "inputs": t_in,
                      "outputs": {"colors": "colors"}, "materials": sorted(tr.programs),
                      "points": int(tr.points), "lookups": int(len(tr.lookup_node))})
        edges += [_edge(f"light:{name}", "params", "translucency", f"{name}/params")
                  for name in names]
        if any(casts.values()):
            edges.append(_edge("shadow_geometry", "bvh", "translucency", "bvh"))
        for k, m in enumerate(result.materials):
            if m.name in tr.programs and m.count:
                inputs[shades[k]]["translucency/colors"] = "colors"
                edges.append(_edge("translucency", "colors", shades[k], "translucency/colors"))
    for k, m in enumerate(result.materials):
        if m.dynamic_params:
            mname = f"material:{m.name or '(default)'}"
            nodes.append({"name": mname, "kind": "material", "inputs": {},
                          "outputs": {"params": "params"}, "material": m.name,
                          "editable": sorted(m.dynamic_params)})
            inputs[shades[k]]["material/params"] = "params"
            edges.append(_edge(mname, "params", shades[k], "material/params"))
        nodes.append({"name": shades[k], "kind": "shade", "inputs": inputs[shades[k]],
                      "outputs": {"colors": "colors"}, "material": m.name, "index": k,
                      "samples": int(m.count)})
    nodes.append({"name": "light_cache", "kind": "light_cache",
                  "inputs": {f"{s}/colors": "colors" for s in shades},
                  "outputs": {"colors": "colors"}, "levels": LEVELS})
    edges += [_edge(s, "colors", "light_cache", f"{s}/colors") for s in shades]
    nodes += [
        {"name": "refine", "kind": "refine", "inputs": {}, "outputs": {"level": "level"},
         "levels": list(range(LEVELS))},
        {"name": "gather", "kind": "gather", "inputs": {"colors": "colors", "level": "level"},
         "outputs": {"image": "image"}, "entries": int(result.ifb.entries),
         "colored": bool(result.ifb.colored)},
        {"name": "display", "kind": "display", "inputs": {"image": "image"}, "outputs": {}},
    ]
    edges += [_edge("light_cache", "colors", "gather", "colors"),
              _edge("refine", "level", "gather", "level"),
              _edge("gather", "image", "display", "image")]
    return {"format": GRAPH_FORMAT, "nodes": nodes, "edges": edges}
