"""The world: its node tree, and the colour and strength of its Background node."""

from __future__ import annotations

from typing import Any

from lightspeed.compiler.scene import World

from .context import ExportContext
from .nodetrees import read_tree


def read_world(ctx: ExportContext, world: Any) -> World:
    """The evaluated world as the snapshot holds it."""
    w = World(name=world.name, color=tuple(float(c) for c in world.color))
    tree = world.node_tree
    if tree is None:
        return w
    w.node_tree = read_tree(ctx, tree, world.name, f"world '{world.name}'")
    bg = world_background(tree)
    if bg is not None:
        col = bg.inputs["Color"].default_value
        w.color = (float(col[0]), float(col[1]), float(col[2]))
        w.strength = float(bg.inputs["Strength"].default_value)
    return w


def world_background(tree: Any) -> Any:
    """The Background node feeding the active World Output (or the first one)."""
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputWorld"]
    active = [n for n in outputs if n.is_active_output] or outputs
    for out in active:
        surf = out.inputs.get("Surface")
        if surf is not None and surf.is_linked:
            src = surf.links[0].from_node
            if src.bl_idname == "ShaderNodeBackground":
                return src
    for n in tree.nodes:
        if n.bl_idname == "ShaderNodeBackground":
            return n
    return None
