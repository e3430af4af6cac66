"""Lightspeed compiler: frontends (scene shader descriptions lowered to the shader IR).

:mod:`.blender_nodes` lowers Blender shader node trees from the SceneSnapshot (with the
node handlers in :mod:`.converters`, :mod:`.textures` and :mod:`.principled`).
"""

from .blender_nodes import (Diagnostic, lower_light_tree, lower_material,  # noqa: F401
                            lower_world)

__all__ = ["Diagnostic", "lower_material", "lower_world", "lower_light_tree"]
