"""transparency: several layers of partial coverage in front of each other.

Exercises: three overlapping, alpha-blended Principled planes ("LayerRed", "LayerGreen",
"LayerBlue", Alpha 0.35-0.6, surface render method BLENDED) stacked in depth in front of a
checkered backdrop; a card whose Mix Shader blends a Transparent BSDF with a Diffuse BSDF
by a checker factor ("Lattice": fully open and fully solid cells); a sphere with a
coloured Transparent BSDF mixed with a glossy Principled ("TintedBubble": two coloured
layers, front and back); an opaque sphere seen through all of it. Transparent shadows
fall on the floor. Cycles' transparent bounce limit (16) allows every layer. Lights: area
"Key", point "Fill".

Removed to match Lightspeed: the bubble casts no shadow (Ray Visibility: Shadow off).
Its shadow would be coloured -- Cycles attenuates shadow rays by the transparent
closure's RGB weight -- while Lightspeed's shadow term is one number per light sample
(the mean over RGB), which turns the orange shadow grey. The planes and the lattice,
whose transparency is the same in every channel, still cast transparent shadows.
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__" and not __package__:  # run as a file, not with -m:
    # import this folder as the package it is (blender_scenes in a checkout)
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    __package__ = os.path.basename(os.path.dirname(os.path.abspath(__file__)))

import bpy

from . import _common as c

NAME = "transparency"


def _blended(mat: bpy.types.Material) -> None:
    """Mark a material as alpha-blended (EEVEE's setting; Cycles blends regardless)."""
    mat.surface_render_method = "BLENDED"
    mat.use_transparent_shadow = True
    mat.use_backface_culling = False


def build(assets_dir: str) -> bpy.types.Scene:
    """Build the transparency scene (no assets on disk). Returns the scene."""
    scene = c.new_scene(NAME)
    scene.cycles.transparent_max_bounces = 16
    col = c.collection(scene, "Objects")
    lights = c.collection(scene, "Lights")

    floor_mat = c.principled("Floor", (0.6, 0.6, 0.58), roughness=0.8)[0]

    backdrop_mat, tree, bsdf = c.principled("Backdrop", roughness=0.9)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-700, 0))
    checker = c.node(tree, "ShaderNodeTexChecker", "Checker", (-450, 0),
                     inputs={"Scale": 10.0, "Color1": (0.85, 0.85, 0.85, 1.0),
                             "Color2": (0.15, 0.15, 0.15, 1.0)})
    c.link(tree, coords, "UV", checker, "Vector")
    c.link(tree, checker, "Color", bsdf, "Base Color")

    layers = []
    for name, color, alpha in (("LayerRed", (0.9, 0.1, 0.1), 0.5),
                               ("LayerGreen", (0.1, 0.8, 0.2), 0.35),
                               ("LayerBlue", (0.1, 0.2, 0.9), 0.6)):
        mat = c.principled(name, color, roughness=0.5, Alpha=alpha)[0]
        _blended(mat)
        layers.append(mat)

    # Transparent BSDF mixed with a Diffuse BSDF by a checker: holes and solid cells.
    lattice, tree = c.new_material("Lattice")
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-800, 200))
    checker = c.node(tree, "ShaderNodeTexChecker", "Checker", (-550, 200),
                     inputs={"Scale": 6.0, "Color1": (1.0, 1.0, 1.0, 1.0),
                             "Color2": (0.0, 0.0, 0.0, 1.0)})
    transparent = c.node(tree, "ShaderNodeBsdfTransparent", "Transparent BSDF",
                         (-300, 0), inputs={"Color": (1.0, 1.0, 1.0, 1.0)})
    diffuse = c.node(tree, "ShaderNodeBsdfDiffuse", "Diffuse BSDF", (-300, -150),
                     inputs={"Color": (0.9, 0.7, 0.3, 1.0)})
    mix = c.node(tree, "ShaderNodeMixShader", "Mix Shader", (0, 0))
    c.link(tree, coords, "UV", checker, "Vector")
    c.link(tree, checker, "Factor", mix, "Factor")
    c.link(tree, transparent, "BSDF", mix, 1)  # Factor 0 -> transparent
    c.link(tree, diffuse, "BSDF", mix, 2)  # Factor 1 -> diffuse
    c.link(tree, mix, "Shader", tree.nodes["Material Output"], "Surface")
    _blended(lattice)

    # A coloured Transparent BSDF, with a little gloss on top.
    bubble, tree = c.new_material("TintedBubble")
    transparent = c.node(tree, "ShaderNodeBsdfTransparent", "Transparent BSDF",
                         (-300, 100), inputs={"Color": (1.0, 0.55, 0.2, 1.0)})
    gloss = c.node(tree, "ShaderNodeBsdfPrincipled", "Principled BSDF", (-300, -200),
                   inputs={"Base Color": (0.9, 0.9, 0.9, 1.0), "Roughness": 0.2})
    mix = c.node(tree, "ShaderNodeMixShader", "Mix Shader", (0, 0),
                 inputs={"Factor": 0.2})
    c.link(tree, transparent, "BSDF", mix, 1)
    c.link(tree, gloss, "BSDF", mix, 2)
    c.link(tree, mix, "Shader", tree.nodes["Material Output"], "Surface")
    _blended(bubble)

    solid = c.principled("SolidBall", (0.2, 0.5, 0.8), roughness=0.35)[0]

    # --- geometry ------------------------------------------------------------------
    c.assign(c.add_object("Floor", c.grid_mesh("Floor", 12.0, 12.0), col), floor_mat)
    c.assign(c.add_object("Backdrop", c.grid_mesh("Backdrop", 8.0, 4.0), col,
                          (0.0, 3.0, 2.0), (90, 0, 0)), backdrop_mat)
    c.assign(c.add_object("SolidBall", c.uv_sphere_mesh("SolidBall", 0.6, 32, 16), col,
                          (-0.6, 2.0, 0.6)), solid)
    # Overlapping vertical planes, 0.4 apart in depth, offset sideways and in height.
    for k, mat in enumerate(layers):
        plane = c.add_object(mat.name, c.grid_mesh(mat.name, 1.6, 1.6), col,
                             (-1.4 + 0.7 * k, 0.6 - 0.4 * k, 0.9 + 0.15 * k), (90, 0, 0))
        c.assign(plane, mat)
    c.assign(c.add_object("Lattice", c.grid_mesh("Lattice", 1.6, 1.6), col,
                          (1.5, 0.4, 0.9), (90, 0, -15)), lattice)
    bubble_obj = c.add_object("TintedBubble", c.uv_sphere_mesh("TintedBubble", 0.55, 32, 16),
                              col, (1.3, -1.0, 0.55))
    c.assign(bubble_obj, bubble)
    bubble_obj.visible_shadow = False  # a coloured shadow Lightspeed cannot match (above)

    # --- lights ----------------------------------------------------------------------
    c.make_light("Key", "AREA", lights, (-2.5, -4.0, 4.5), (0.0, 0.5, 0.8),
                 energy=400.0, shape="SQUARE", size=1.0)
    c.make_light("Fill", "POINT", lights, (3.5, -3.0, 2.0), energy=200.0,
                 color=(0.9, 0.95, 1.0), shadow_soft_size=0.3)

    c.make_camera(scene, (0.0, -7.0, 2.2), (0.0, 0.8, 1.0), lens=40.0)
    return scene


if __name__ == "__main__":
    c.main(NAME)
