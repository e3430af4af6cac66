"""demo: the still life a user sees first (``lightspeed demo``).

A table-top arrangement on a procedurally textured floor (Checker multiplied with a
Noise-driven Color Ramp, with a little Bump): a glazed "Vase" (surface of revolution,
coat), an "Apple" and an "Orange" (spheres, sheen on the orange), a stack of two books
"BookRed" and "BookGreen", a brass "Ring" (torus) and a backdrop "Wall". Three lights:
area "Key" (rectangle), point "Fill", spot "Rim". 960x540 at 50% (tests can render it
small by lowering resolution_percentage further).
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

NAME = "demo"


def _floor_material() -> bpy.types.Material:
    """Checkerboard tiles, each multiplied by a soft noise colour, slightly bumped."""
    mat, tree, bsdf = c.principled("FloorTiles", roughness=0.45,
                                   Specular_IOR_Level=0.4)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-1200, 0))
    mapping = c.node(tree, "ShaderNodeMapping", "Mapping", (-1000, 0),
                     inputs={"Rotation": (0.0, 0.0, math.radians(20.0))})
    checker = c.node(tree, "ShaderNodeTexChecker", "Checker", (-700, 200),
                     inputs={"Scale": 1.0, "Color1": (0.8, 0.78, 0.72, 1.0),
                             "Color2": (0.25, 0.22, 0.2, 1.0)})
    noise = c.node(tree, "ShaderNodeTexNoise", "Noise", (-700, -100),
                   noise_dimensions="3D",
                   inputs={"Scale": 3.0, "Detail": 4.0, "Roughness": 0.55})
    ramp = c.node(tree, "ShaderNodeValToRGB", "Color Ramp", (-450, -100))
    ramp.color_ramp.elements[0].position = 0.35
    ramp.color_ramp.elements[0].color = (0.75, 0.75, 0.75, 1.0)
    ramp.color_ramp.elements[1].position = 0.65
    ramp.color_ramp.elements[1].color = (1.0, 0.97, 0.92, 1.0)
    mix = c.node(tree, "ShaderNodeMix", "Mix Color", (-200, 150), data_type="RGBA",
                 blend_type="MULTIPLY", inputs={"Factor_Float": 1.0})
    bump = c.node(tree, "ShaderNodeBump", "Bump", (-200, -200),
                  inputs={"Strength": 0.15, "Distance": 0.02})
    c.link(tree, coords, "Object", mapping, "Vector")
    c.link(tree, mapping, "Vector", checker, "Vector")
    c.link(tree, mapping, "Vector", noise, "Vector")
    c.link(tree, noise, "Factor", ramp, "Factor")
    c.link(tree, checker, "Color", mix, "A_Color")
    c.link(tree, ramp, "Color", mix, "B_Color")
    c.link(tree, mix, "Result_Color", bsdf, "Base Color")
    c.link(tree, noise, "Factor", bump, "Height")
    c.link(tree, bump, "Normal", bsdf, "Normal")
    return mat


def build(assets_dir: str) -> bpy.types.Scene:
    """Build the demo still life (no assets on disk). Returns the scene."""
    scene = c.new_scene(NAME, resolution=(960, 540), percentage=50)
    col = c.collection(scene, "StillLife")
    lights = c.collection(scene, "Lights")

    floor = _floor_material()
    wall = c.principled("WallPaint", (0.55, 0.6, 0.65), roughness=0.9)[0]
    glaze = c.principled("GlazedCeramic", (0.12, 0.3, 0.45), roughness=0.35,
                         Coat_Weight=1.0, Coat_Roughness=0.03)[0]
    apple = c.principled("AppleSkin", (0.6, 0.05, 0.04), roughness=0.25,
                         Specular_IOR_Level=0.6)[0]
    orange = c.principled("OrangePeel", (0.9, 0.35, 0.03), roughness=0.5,
                          Sheen_Weight=0.5, Sheen_Tint=(1.0, 0.8, 0.6))[0]
    red_cover = c.principled("BookRedCover", (0.45, 0.06, 0.06), roughness=0.7)[0]
    green_cover = c.principled("BookGreenCover", (0.08, 0.3, 0.12), roughness=0.7)[0]
    brass = c.principled("Brass", (0.92, 0.72, 0.38), roughness=0.2, metallic=1.0)[0]

    c.assign(c.add_object("Floor", c.grid_mesh("Floor", 12.0, 12.0), col), floor)
    c.assign(c.add_object("Wall", c.grid_mesh("Wall", 12.0, 5.0), col,
                          (0.0, 2.5, 2.5), (90, 0, 0)), wall)

    # Vase profile (radius, height): foot, belly, neck, lip, inside down to a bottom.
    profile = [(0.0, 0.0), (0.22, 0.0), (0.28, 0.05), (0.42, 0.3), (0.45, 0.45),
               (0.38, 0.7), (0.2, 0.92), (0.16, 1.05), (0.2, 1.18), (0.18, 1.2),
               (0.15, 1.17), (0.12, 1.0), (0.0, 0.95)]  # then the inner wall
    vase = c.lathe_mesh("Vase", [p[0] for p in profile], [p[1] for p in profile], 48)
    c.assign(c.add_object("Vase", vase, col, (-0.9, 0.6, 0.0)), glaze)
    c.assign(c.add_object("Apple", c.uv_sphere_mesh("Apple", 0.28, 32, 16), col,
                          (0.15, -0.2, 0.26), scale=(1.0, 1.0, 0.92)), apple)
    c.assign(c.add_object("Orange", c.uv_sphere_mesh("Orange", 0.3, 32, 16), col,
                          (0.75, 0.5, 0.3)), orange)
    c.assign(c.add_object("BookRed", c.box_mesh("BookRed", (1.2, 0.85, 0.16)), col,
                          (1.4, -0.3, 0.08), (0, 0, -12)), red_cover)
    c.assign(c.add_object("BookGreen", c.box_mesh("BookGreen", (1.0, 0.75, 0.14)), col,
                          (1.45, -0.28, 0.23), (0, 0, 6)), green_cover)
    c.assign(c.add_object("Ring", c.torus_mesh("Ring", 0.16, 0.035, 48, 12), col,
                          (1.35, -0.35, 0.335)), brass)

    c.make_light("Key", "AREA", lights, (-2.5, -2.5, 3.2), (0.2, 0.2, 0.4),
                 energy=260.0, color=(1.0, 0.93, 0.84), shape="RECTANGLE",
                 size=1.6, size_y=1.0)
    c.make_light("Fill", "POINT", lights, (3.0, -2.8, 1.6), energy=80.0,
                 color=(0.75, 0.85, 1.0), shadow_soft_size=0.6)
    c.make_light("Rim", "SPOT", lights, (1.5, 2.2, 2.8), (0.0, 0.0, 0.4),
                 energy=350.0, color=(1.0, 0.95, 0.9), shadow_soft_size=0.1,
                 spot_size=math.radians(55.0), spot_blend=0.25)

    c.make_camera(scene, (0.3, -4.6, 1.7), (0.3, 0.1, 0.45), lens=45.0)
    return scene


if __name__ == "__main__":
    c.main(NAME)
