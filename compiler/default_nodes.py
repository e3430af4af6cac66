"""Blender 5.0.1's default shader nodes as snapshot nodes: the Principled BSDF and the
Material Output at their node defaults, and Blender's default surface.

Blender renders an object without a material (no slot, or an empty one) with a new
material's tree, a Principled BSDF at its defaults (measured with Cycles 5.0.1: bit
identical to an explicit new material), not with Cycles' own 0.8 grey diffuse.  The USD
reader builds its materials from the same nodes.
"""

from __future__ import annotations

from typing import Any

from .scene import Link, Material, Node, NodeTree, Socket

__all__ = ["PRINCIPLED_INPUTS", "socket", "principled_node", "material_output_node", "link",
           "default_material"]

#: Blender 5.0.1's Principled BSDF inputs with their defaults and whether each is
#: enabled, in Blender's order.
PRINCIPLED_INPUTS = (
    ("Base Color", "RGBA", (0.8, 0.8, 0.8, 1.0), True),
    ("Metallic", "VALUE", 0.0, True),
    ("Roughness", "VALUE", 0.5, True),
    ("IOR", "VALUE", 1.5, True),
    ("Alpha", "VALUE", 1.0, True),
    ("Normal", "VECTOR", (0.0, 0.0, 0.0), True),
    ("Weight", "VALUE", 0.0, False),
    ("Diffuse Roughness", "VALUE", 0.0, True),
    ("Subsurface Weight", "VALUE", 0.0, True),
    ("Subsurface Radius", "VECTOR", (1.0, 0.2, 0.1), True),
    ("Subsurface Scale", "VALUE", 0.05, True),
    ("Subsurface IOR", "VALUE", 1.4, False),
    ("Subsurface Anisotropy", "VALUE", 0.0, True),
    ("Specular IOR Level", "VALUE", 0.5, True),
    ("Specular Tint", "RGBA", (1.0, 1.0, 1.0, 1.0), True),
    ("Anisotropic", "VALUE", 0.0, True),
    ("Anisotropic Rotation", "VALUE", 0.0, True),
    ("Tangent", "VECTOR", (0.0, 0.0, 0.0), True),
    ("Transmission Weight", "VALUE", 0.0, True),
    ("Coat Weight", "VALUE", 0.0, True),
    ("Coat Roughness", "VALUE", 0.03, True),
    ("Coat IOR", "VALUE", 1.5, True),
    ("Coat Tint", "RGBA", (1.0, 1.0, 1.0, 1.0), True),
    ("Coat Normal", "VECTOR", (0.0, 0.0, 0.0), True),
    ("Sheen Weight", "VALUE", 0.0, True),
    ("Sheen Roughness", "VALUE", 0.5, True),
    ("Sheen Tint", "RGBA", (1.0, 1.0, 1.0, 1.0), True),
    ("Emission Color", "RGBA", (1.0, 1.0, 1.0, 1.0), True),
    ("Emission Strength", "VALUE", 0.0, True),
    ("Thin Film Thickness", "VALUE", 0.0, True),
    ("Thin Film IOR", "VALUE", 1.33, True),
)


def socket(ident: str, typ: str, default: Any = None, enabled: bool = True) -> Socket:
    """A node socket whose name is its identifier."""
    return Socket(identifier=ident, name=ident, type=typ, default=default, enabled=enabled)


def principled_node(name: str = "Principled BSDF") -> Node:
    """A Principled BSDF node at Blender's defaults (multiscatter GGX, random walk)."""
    return Node(name=name, type="ShaderNodeBsdfPrincipled",
                inputs=[socket(*row) for row in PRINCIPLED_INPUTS],
                outputs=[socket("BSDF", "SHADER")],
                settings={"distribution": "MULTI_GGX", "subsurface_method": "RANDOM_WALK"})


def material_output_node(name: str = "Material Output") -> Node:
    """The active Material Output node for all engines."""
    return Node(name=name, type="ShaderNodeOutputMaterial",
                inputs=[socket("Surface", "SHADER"), socket("Volume", "SHADER"),
                        socket("Displacement", "VECTOR", (0.0, 0.0, 0.0)),
                        socket("Thickness", "VALUE", 0.0)],
                settings={"is_active_output": True, "target": "ALL"})


def link(tree: NodeTree, a: str, a_sock: str, b: str, b_sock: str) -> None:
    """Link output ``a_sock`` of node ``a`` to input ``b_sock`` of node ``b``."""
    tree.links.append(Link(a, a_sock, b, b_sock))
    tree.node(a).output(a_sock).linked = True
    tree.node(b).input(b_sock).linked = True


def default_material(name: str) -> Material:
    """A new Blender material: Principled BSDF at its defaults into the Material Output
    (what Blender renders where an object has no material)."""
    tree = NodeTree(name=name, nodes=[principled_node(), material_output_node()])
    link(tree, "Principled BSDF", "BSDF", "Material Output", "Surface")
    return Material(name=name, node_tree=tree)
