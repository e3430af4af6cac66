"""detail_textures: sharp procedural and image textures under all four light types.

The scene of issue #14: detail finer than a micro-polygon at the default shading rate,
which a fixed-rate bake blurs and Cycles (one shading sample per hit) does not.

Exercises: a Checker texture with hard edges ("CheckerFloor", object coordinates) and a
Noise texture driving its roughness through a Map Range; a brick pattern ("BrickWall":
a running bond built from Math nodes, with White Noise picking each brick's tone and
mortar joints 7 - 8 cm wide); one small packed image "Pixels" (8 x 8, a pixel-art pattern
of saturated colours, sRGB) looked up with ``Closest`` interpolation on "ClosestBox" and
with ``Linear`` on "LinearBox"; a coated sphere "CoatSphere" (a UV checker under a clear
coat of roughness 0.05) and a metallic sphere "MetalSphere" whose roughness is a
sharpened Noise texture (0.08 .. 0.45). Lights: a point "Key", a spot
"Spot", a rectangular area "Area" and a sun "Sun", plus the shared dim world.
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
import numpy as np

from . import _common as c

NAME = "detail_textures"
PIXELS_SIZE = 8
#: The brick wall's pattern over its UVs (0..1 across its 8 x 4 m): bricks per row, rows,
#: and the mortar's width as a share of a brick's length and of a row's height.
BRICK_COLS = 12
BRICK_ROWS = 12
BRICK_MORTAR = (0.1, 0.25)


def _pixel_art(n: int = PIXELS_SIZE) -> np.ndarray:
    """An ``n`` x ``n`` pattern of saturated cells (fixed seed) crossed by a dark
    diagonal: neighbouring texels differ strongly, so ``Closest`` shows hard steps.
    """
    rng = np.random.default_rng(1414)
    palette = np.array([[0.9, 0.15, 0.1], [0.1, 0.55, 0.9], [0.95, 0.8, 0.1],
                        [0.15, 0.7, 0.25], [0.9, 0.9, 0.9], [0.1, 0.1, 0.12]])
    rgb = palette[rng.integers(0, len(palette) - 1, (n, n))]
    y, x = np.mgrid[0:n, 0:n]
    rgb[x == y] = palette[-1]
    return rgb


def _checker_floor() -> bpy.types.Material:
    """Hard-edged checker colour; roughness from noise through a Map Range (0.15..0.6)."""
    mat, tree, bsdf = c.principled("CheckerFloor", roughness=0.4)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-1000, 0))
    checker = c.node(tree, "ShaderNodeTexChecker", "Checker", (-600, 200),
                     inputs={"Scale": 2.0, "Color1": (0.7, 0.68, 0.62, 1.0),
                             "Color2": (0.2, 0.21, 0.24, 1.0)})
    noise = c.node(tree, "ShaderNodeTexNoise", "Noise", (-700, -150),
                   noise_dimensions="3D",
                   inputs={"Scale": 1.5, "Detail": 4.0, "Roughness": 0.6})
    rough = c.node(tree, "ShaderNodeMapRange", "Roughness Range", (-350, -150),
                   data_type="FLOAT", interpolation_type="LINEAR", clamp=True,
                   inputs={"From Min": 0.35, "From Max": 0.65, "To Min": 0.15,
                           "To Max": 0.6})
    c.link(tree, coords, "Object", checker, "Vector")
    c.link(tree, coords, "Object", noise, "Vector")
    c.link(tree, checker, "Color", bsdf, "Base Color")
    c.link(tree, noise, "Factor", rough, "Value")
    c.link(tree, rough, "Result", bsdf, "Roughness")
    return mat


def _brick_wall() -> bpy.types.Material:
    """Running-bond bricks with light mortar, built from Math nodes on the UVs.

    (Blender's Brick Texture node has no node-library function yet, so the pattern is
    spelt out: rows of :data:`BRICK_ROWS`, every other row shifted by half a brick,
    :data:`BRICK_COLS` bricks per row, each brick's colour picked by White Noise of its
    integer cell.)
    """
    mat, tree, bsdf = c.principled("BrickWall", roughness=0.7)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-1800, 0))
    uv = c.node(tree, "ShaderNodeSeparateXYZ", "Separate UV", (-1600, 0))

    def math_node(name: str, operation: str, x: float, y: float,
                  **inputs: float) -> bpy.types.Node:
        """A Math node; ``i1=``, ``i2=`` set its second and third inputs."""
        values = {int(k[1:]): v for k, v in inputs.items()}  # i1=..., i2=...
        return c.node(tree, "ShaderNodeMath", name, (x, y), operation=operation,
                      inputs=values)

    rows = math_node("Rows", "MULTIPLY", -1400, -150, i1=float(BRICK_ROWS))
    row = math_node("Row", "FLOOR", -1200, -150)
    parity = math_node("Row Parity", "FLOORED_MODULO", -1000, -150, i1=2.0)
    cols = math_node("Columns", "MULTIPLY", -1200, 150, i1=float(BRICK_COLS))
    along = math_node("Along Row", "MULTIPLY_ADD", -800, 150, i1=0.5)
    column = math_node("Column", "FLOOR", -600, 300)
    frac_x = math_node("Within Brick", "FRACT", -600, 150)
    frac_y = math_node("Within Row", "FRACT", -1000, -350)
    joint_x = math_node("Head Joint", "LESS_THAN", -400, 150, i1=BRICK_MORTAR[0])
    joint_y = math_node("Bed Joint", "LESS_THAN", -800, -350, i1=BRICK_MORTAR[1])
    mortar = math_node("Mortar", "MAXIMUM", -200, 0)
    cell = c.node(tree, "ShaderNodeCombineXYZ", "Brick Cell", (-400, 350))
    noise = c.node(tree, "ShaderNodeTexWhiteNoise", "Brick Noise", (-200, 350),
                   noise_dimensions="3D")
    tone = c.node(tree, "ShaderNodeMix", "Brick Tone", (0, 300), data_type="RGBA",
                  blend_type="MIX", inputs={"A_Color": (0.55, 0.16, 0.08, 1.0),
                                            "B_Color": (0.3, 0.09, 0.05, 1.0)})
    colour = c.node(tree, "ShaderNodeMix", "Brick And Mortar", (200, 150),
                    data_type="RGBA", blend_type="MIX",
                    inputs={"B_Color": (0.62, 0.6, 0.55, 1.0)})
    bsdf.location = (450, 0)
    tree.nodes["Material Output"].location = (750, 0)
    c.link(tree, coords, "UV", uv, "Vector")
    c.link(tree, uv, "Y", rows, 0)
    c.link(tree, rows, "Value", row, 0)
    c.link(tree, rows, "Value", frac_y, 0)
    c.link(tree, row, "Value", parity, 0)
    c.link(tree, uv, "X", cols, 0)
    c.link(tree, parity, "Value", along, 0)
    c.link(tree, cols, "Value", along, 2)
    c.link(tree, along, "Value", column, 0)
    c.link(tree, along, "Value", frac_x, 0)
    c.link(tree, frac_x, "Value", joint_x, 0)
    c.link(tree, frac_y, "Value", joint_y, 0)
    c.link(tree, joint_x, "Value", mortar, 0)
    c.link(tree, joint_y, "Value", mortar, 1)
    c.link(tree, column, "Value", cell, "X")
    c.link(tree, row, "Value", cell, "Y")
    c.link(tree, cell, "Vector", noise, "Vector")
    c.link(tree, noise, "Value", tone, "Factor_Float")
    c.link(tree, tone, "Result_Color", colour, "A_Color")
    c.link(tree, mortar, "Value", colour, "Factor_Float")
    c.link(tree, colour, "Result_Color", bsdf, "Base Color")
    return mat


def _pixel_box(name: str, image: bpy.types.Image, interpolation: str
               ) -> bpy.types.Material:
    """The packed pixel-art image on every face of a box, with ``interpolation``."""
    mat, tree, bsdf = c.principled(name, roughness=0.45)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-800, 0))
    tex = c.node(tree, "ShaderNodeTexImage", "Pixels Texture", (-500, 0), image=image,
                 interpolation=interpolation, extension="REPEAT")
    c.link(tree, coords, "UV", tex, "Vector")
    c.link(tree, tex, "Color", bsdf, "Base Color")
    return mat


def _coat_sphere() -> bpy.types.Material:
    """A UV checker under a sharp clear coat."""
    mat, tree, bsdf = c.principled("CoatSphere", roughness=0.35, Coat_Weight=1.0,
                                   Coat_Roughness=0.05)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-800, 0))
    checker = c.node(tree, "ShaderNodeTexChecker", "Checker", (-500, 0),
                     inputs={"Scale": 10.0, "Color1": (0.75, 0.1, 0.1, 1.0),
                             "Color2": (0.9, 0.85, 0.7, 1.0)})
    c.link(tree, coords, "UV", checker, "Vector")
    c.link(tree, checker, "Color", bsdf, "Base Color")
    return mat


def _metal_sphere() -> bpy.types.Material:
    """Metal whose roughness is noise through a steep ramp (0.08 .. 0.45)."""
    mat, tree, bsdf = c.principled("MetalSphere", (0.9, 0.75, 0.45), roughness=0.2,
                                   metallic=1.0)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-1000, 0))
    noise = c.node(tree, "ShaderNodeTexNoise", "Noise", (-750, 0), noise_dimensions="3D",
                   inputs={"Scale": 4.0, "Detail": 2.0, "Roughness": 0.5})
    ramp = c.node(tree, "ShaderNodeValToRGB", "Roughness Ramp", (-450, 0))
    ramp.color_ramp.interpolation = "LINEAR"
    ramp.color_ramp.elements[0].position = 0.45
    ramp.color_ramp.elements[0].color = (0.08, 0.08, 0.08, 1.0)
    ramp.color_ramp.elements[1].position = 0.55
    ramp.color_ramp.elements[1].color = (0.45, 0.45, 0.45, 1.0)
    c.link(tree, coords, "Object", noise, "Vector")
    c.link(tree, noise, "Factor", ramp, "Factor")
    c.link(tree, ramp, "Color", bsdf, "Roughness")
    return mat


def build(assets_dir: str) -> bpy.types.Scene:
    """Build the detail-textures scene (no assets on disk: the image is packed)."""
    scene = c.new_scene(NAME)
    col = c.collection(scene, "Objects")
    lights = c.collection(scene, "Lights")

    pixels = c.packed_image("Pixels", _pixel_art(), "sRGB")

    c.assign(c.add_object("Floor", c.grid_mesh("Floor", 12.0, 12.0), col),
             _checker_floor())
    c.assign(c.add_object("BrickWall", c.grid_mesh("BrickWall", 8.0, 4.0), col,
                          (0.0, 3.0, 2.0), (90, 0, 0)), _brick_wall())
    c.assign(c.add_object("ClosestBox", c.box_mesh("ClosestBox", (1.2, 1.2, 1.2)), col,
                          (-2.1, 0.4, 0.6), (0, 0, 25)),
             _pixel_box("ClosestPixels", pixels, "Closest"))
    c.assign(c.add_object("LinearBox", c.box_mesh("LinearBox", (1.2, 1.2, 1.2)), col,
                          (2.1, 0.4, 0.6), (0, 0, -25)),
             _pixel_box("LinearPixels", pixels, "Linear"))
    c.assign(c.add_object("CoatSphere", c.uv_sphere_mesh("CoatSphere", 0.6, 48, 24),
                          col, (-0.7, -0.6, 0.6)), _coat_sphere())
    c.assign(c.add_object("MetalSphere", c.uv_sphere_mesh("MetalSphere", 0.6, 48, 24),
                          col, (0.7, -0.6, 0.6)), _metal_sphere())

    target = (0.0, 0.0, 0.5)
    c.make_light("Key", "POINT", lights, (-2.5, -3.0, 3.5), energy=400.0,
                 color=(1.0, 0.95, 0.88), shadow_soft_size=0.15)
    c.make_light("Spot", "SPOT", lights, (3.5, -2.5, 4.0), (1.0, 0.0, 0.5),
                 energy=600.0, color=(0.85, 0.9, 1.0), shadow_soft_size=0.1,
                 spot_size=math.radians(45.0), spot_blend=0.15)
    c.make_light("Area", "AREA", lights, (0.0, -4.0, 2.5), target, energy=150.0,
                 color=(1.0, 1.0, 1.0), shape="RECTANGLE", size=1.0, size_y=0.5)
    c.make_light("Sun", "SUN", lights, (0.0, 0.0, 8.0), (-1.0, 1.5, 0.0), energy=1.0,
                 color=(1.0, 0.96, 0.9), angle=math.radians(1.0))

    c.make_camera(scene, (0.0, -6.5, 2.8), (0.0, 0.3, 0.7), lens=35.0)
    return scene


if __name__ == "__main__":
    c.main(NAME)
