"""The computation graph a bake generates for the runtime (paper section 6).

The graph says which passes the scene needs and how data flows between them; the runtime
instantiates it and, after an edit, re-runs only the nodes the edit reaches.  Nodes:

* ``light:<name>``   the light's parameters (ports: ``params``);
* ``shadow:<name>``  its visibility at the shading samples, only for lights that cast
  shadows (inputs: the light's shape parameters and the shadow geometry);
* ``shade:<material>`` the dynamic program of one material over its samples, per light
  (inputs: every light that reaches it, its shadows, the material's editable inputs);
* ``light_cache``    per refinement level, the sum of the lights not being edited;
* ``gather``         the indirect framebuffer gather, per level;
* ``refine``         the refinement scheduler (4x4, 2x2, one entry per pixel, full);
* ``display``        the newest finished level.

Ports are typed (``params``, ``visibility``, ``colors``, ``image``, ``level``).
"""

from __future__ import annotations

from typing import Any

SHAPE_PARAMS = ("location", "direction", "radius", "size", "size_y", "ellipse", "angle",
                "soft_falloff")


def scene_graph(result: Any) -> dict[str, Any]:
    """The graph (JSON-able) for a bake result."""
    scene = result.scene
    nodes: list[dict[str, Any]] = []
    edges: list[list[str]] = []

    def node(name: str, kind: str, inputs: dict[str, str], outputs: dict[str, str],
             **extra: Any) -> None:
        nodes.append({"name": name, "kind": kind, "inputs": inputs, "outputs": outputs,
                      **extra})

    node("shadow_geometry", "shadow_geometry", {}, {"bvh": "bvh"},
         needed=any(lt.cast_shadow for lt in scene.lights))
    lights = [lt.name for lt in scene.lights]
    if max(result.background) > 0:
        lights.append("World")
    for name in lights:
        node(f"light:{name}", "light", {}, {"params": "params"})
        casts = name == "World" or scene.light(name).cast_shadow
        if casts:
            node(f"shadow:{name}", "shadow", {"params": "params", "bvh": "bvh"},
                 {"visibility": "visibility"}, light=name, depends_on=list(SHAPE_PARAMS))
            edges.append([f"light:{name}.params", f"shadow:{name}.params"])
            edges.append(["shadow_geometry.bvh", f"shadow:{name}.bvh"])
    for k, m in enumerate(result.materials):
        sname = f"shade:{m.name or '(default)'}"
        inputs = {f"{ln}.params": "params" for ln in lights}
        inputs.update({f"{ln}.visibility": "visibility" for ln in lights
                       if any(n["name"] == f"shadow:{ln}" for n in nodes)})
        node(sname, "shade", inputs, {"colors": "colors"}, material=m.name, index=k,
             editable=sorted(m.dynamic_params))
        for ln in lights:
            edges.append([f"light:{ln}.params", f"{sname}.{ln}.params"])
            if f"{ln}.visibility" in inputs:
                edges.append([f"shadow:{ln}.visibility", f"{sname}.{ln}.visibility"])
    node("light_cache", "light_cache",
         {f"{n['name']}.colors": "colors" for n in nodes if n["kind"] == "shade"},
         {"colors": "colors"}, levels=4)
    for n in [n for n in nodes if n["kind"] == "shade"]:
        edges.append([f"{n['name']}.colors", f"light_cache.{n['name']}.colors"])
    node("gather", "gather", {"colors": "colors", "level": "level"}, {"image": "image"},
         entries=int(result.ifb.entries), colored=bool(result.ifb.colored))
    node("refine", "refine", {}, {"level": "level"}, levels=[0, 1, 2, 3])
    node("display", "display", {"image": "image"}, {})
    edges += [["light_cache.colors", "gather.colors"], ["refine.level", "gather.level"],
              ["gather.image", "display.image"]]
    return {"format": 1, "nodes": nodes, "edges": edges}
