"""subsurface: a wax bulb and a thin jade leaf lit from the front and from behind.

The scene of issue #16 (the translucency pass).  Exercises: a smooth surface of
revolution "Bulb" (a lathe profile, 0.9 m tall) in material "Wax" (Christensen-Burley,
radius (1.0, 0.45, 0.25) x scale 0.25, warm base colour) and a thin ellipsoid "Leaf"
(a UV sphere scaled to 0.9 x 0.05 x 0.6 m, 5 cm thick at its centre) in material "Jade"
(radius (0.35, 1.0, 0.6) x scale 0.12: the second radius, green-dominant), standing on a
grey diffuse floor "Floor".  Lights: an area key "Key" from the front left, and a point
light "Back" 0.25 m behind the leaf's centre (hidden from the camera by the leaf), whose
light the leaf lets through to its front.  Both subsurface materials use the
Christensen-Burley method (the one Lightspeed models).  The world is black, so all the
light is the two lights'.
"""

from __future__ import annotations

import math
import os
import sys

if __name__ == "__main__" and not __package__:  # run as a file, not with -m:
    # import this folder as the package it is (blender_scenes in a checkout)
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    __package__ = os.path.basename(os.path.dirname(os.path.abspath(__file__)))

import bpy

from . import _common as c

NAME = "subsurface"


def _sss(name: str, base: tuple[float, float, float], radius: tuple[float, float, float],
         scale: float, roughness: float) -> bpy.types.Material:
    mat, _, bsdf = c.principled(name, base, roughness=roughness, Subsurface_Weight=1.0,
                                Subsurface_Radius=radius, Subsurface_Scale=scale)
    bsdf.subsurface_method = "BURLEY"
    return mat


def build(assets_dir: str) -> bpy.types.Scene:
    """Build the subsurface scene (no assets on disk). Returns the scene."""
    scene = c.new_scene(NAME)
    c.make_world(scene, grey=0.0)
    col = c.collection(scene, "Objects")
    lights = c.collection(scene, "Lights")

    floor_mat, tree = c.new_material("Floor")
    diffuse = c.node(tree, "ShaderNodeBsdfDiffuse", "Diffuse BSDF", (0, 0),
                     inputs={"Color": (0.4, 0.4, 0.4, 1.0), "Roughness": 0.0})
    c.link(tree, diffuse, "BSDF", tree.nodes["Material Output"], "Surface")
    wax = _sss("Wax", (0.9, 0.55, 0.35), (1.0, 0.45, 0.25), 0.25, 0.45)
    jade = _sss("Jade", (0.35, 0.8, 0.5), (0.35, 1.0, 0.6), 0.12, 0.35)

    floor = c.add_object("Floor", c.grid_mesh("Floor", 8.0, 8.0), col)
    c.assign(floor, floor_mat)
    # A bulb: a smooth profile of revolution, closed at both ends.
    t = [k / 24.0 for k in range(25)]
    radius = [0.32 * math.sin(math.pi * u) * (1.0 - 0.35 * u) + 0.04 * math.sin(
        3 * math.pi * u) ** 2 for u in t]
    radius[0] = radius[-1] = 0.0
    height = [0.9 * (0.5 - 0.5 * math.cos(math.pi * u)) for u in t]
    bulb = c.add_object("Bulb", c.lathe_mesh("Bulb", radius, height, 48), col,
                        (-0.55, 0.1, 0.0))
    c.assign(bulb, wax)
    leaf = c.add_object("Leaf", c.uv_sphere_mesh("Leaf", 1.0, 48, 24), col,
                        (0.55, 0.0, 0.62), (0.0, 0.0, -12.0), (0.45, 0.025, 0.3))
    c.assign(leaf, jade)

    c.make_light("Key", "AREA", lights, (-2.2, -2.6, 2.4), (0.0, 0.0, 0.45), energy=180.0,
                 color=(1.0, 0.96, 0.9), shape="DISK", size=0.8)
    # Behind the leaf, along the camera's line through its centre: the leaf hides it.
    c.make_light("Back", "POINT", lights, (0.6, 0.26, 0.64), energy=25.0,
                 color=(1.0, 0.9, 0.75), shadow_soft_size=0.02)
    c.make_camera(scene, (0.0, -3.6, 1.1), (0.0, 0.0, 0.5), lens=50.0)
    return scene


if __name__ == "__main__":
    c.main(NAME)
