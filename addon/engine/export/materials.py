"""Materials: settings, node tree, and the UV maps whose tangents the tree needs."""

from __future__ import annotations

from typing import Any

from lightspeed.compiler.scene import Material

from .context import ExportContext
from .nodetrees import read_tree


def read_material(ctx: ExportContext, mat: Any) -> Material:
    """An (evaluated) material as the snapshot holds it; notes its tangent needs."""
    m = Material(
        name=mat.name,
        diffuse_color=tuple(float(c) for c in mat.diffuse_color),
        roughness=float(mat.roughness),
        metallic=float(mat.metallic),
        pass_index=int(mat.pass_index),
        blend_method=mat.surface_render_method,
        use_backface_culling=bool(mat.use_backface_culling),
    )
    needs: set[str] = set()
    if mat.node_tree is not None:
        m.node_tree = read_tree(ctx, mat.node_tree, mat.name, f"material '{mat.name}'")
        needs = tree_tangent_needs(mat.node_tree, set())
    ctx.material_tangents[mat.name] = needs
    return m


def slot_materials(ctx: ExportContext, obj: Any) -> list[str]:
    """An object's material slots by name ("" for an empty slot), each read once."""
    names = []
    for slot in obj.material_slots:
        mat = slot.material
        if mat is None:
            names.append("")
            continue
        names.append(mat.name)
        if mat.name not in ctx.snap.materials:
            ctx.snap.materials[mat.name] = read_material(ctx, mat)
    return names


def tree_tangent_needs(tree: Any, seen: set[str]) -> set[str]:
    """UV maps ("" = the mesh's render UV map) whose tangents the tree uses."""
    out: set[str] = set()
    for n in tree.nodes:
        if n.mute:
            continue
        idn = n.bl_idname
        if idn == "ShaderNodeNormalMap" and n.space == "TANGENT":
            out.add(n.uv_map)
        elif idn == "ShaderNodeTangent" and n.direction_type == "UV_MAP":
            out.add(n.uv_map)
        elif idn == "ShaderNodeGroup" and n.node_tree is not None \
                and n.node_tree.name not in seen:
            seen.add(n.node_tree.name)
            out |= tree_tangent_needs(n.node_tree, seen)
    return out
