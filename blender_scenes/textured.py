"""textured: texture-driven materials on UV-mapped objects.

Exercises: image textures in sRGB ("Albedo", a PNG on disk in the assets dir) and
Non-Color ("Roughness" on disk, "NormalMap" packed into the .blend), Noise, Checker,
Color Ramp, Mix (colour, multiply and mix blends), Math, Bump and Normal Map nodes, Texture
Coordinate (UV, Object, Generated) and Mapping nodes. Objects: a UV-mapped box, a UV
sphere, a torus and a ground plane. Lights: area "Key", point "Fill", sun "Sun".
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__" and not __package__:  # run as a file, not with -m:
    # import this folder as the package it is (blender_scenes in a checkout)
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    __package__ = os.path.basename(os.path.dirname(os.path.abspath(__file__)))

import bpy
import numpy as np

from . import _common as c

NAME = "textured"
TEX_SIZE = 64


def _albedo_pixels(n: int = TEX_SIZE) -> np.ndarray:
    """Colourful brick-like tiles with mortar lines and fixed-seed speckle."""
    rng = np.random.default_rng(1234)
    y, x = np.mgrid[0:n, 0:n] / n
    row = np.floor(y * 4)
    u = (x * 4 + 0.5 * (row % 2)) % 1.0
    v = (y * 4) % 1.0
    tile = (np.floor(x * 4 + 0.5 * (row % 2)) + 4 * row) % 3
    palette = np.array([[0.75, 0.3, 0.18], [0.85, 0.65, 0.35], [0.4, 0.45, 0.6]])
    rgb = palette[tile.astype(int)]
    mortar = (u < 0.06) | (v < 0.08)
    rgb[mortar] = 0.85
    rgb = rgb * (0.85 + 0.15 * rng.random((n, n, 1)))
    return np.clip(rgb, 0.0, 1.0)


def _roughness_pixels(n: int = TEX_SIZE) -> np.ndarray:
    """Smooth stripes of roughness 0.15..0.85 (grey, stored as RGB)."""
    y, x = np.mgrid[0:n, 0:n] / n
    r = 0.5 + 0.35 * np.sin(2 * np.pi * (3 * x + y))
    return np.repeat(r[..., None], 3, axis=2)


def _normal_pixels(n: int = TEX_SIZE) -> np.ndarray:
    """A tangent-space normal map of a 4x4 grid of rounded bumps."""
    y, x = np.mgrid[0:n, 0:n] / n
    hx, hy = 2 * np.pi * 4 * x, 2 * np.pi * 4 * y
    # height h = 0.5 (1 - cos hx)(1 - cos hy) / 4 ; normal ~ (-dh/dx, -dh/dy, 1)
    dx = -0.35 * np.sin(hx) * (1 - np.cos(hy))
    dy = -0.35 * np.sin(hy) * (1 - np.cos(hx))
    nrm = np.stack([dx, dy, np.ones_like(dx)], -1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    return nrm * 0.5 + 0.5


def build(assets_dir: str) -> bpy.types.Scene:
    """Build the textured scene; writes two PNGs into ``assets_dir``. Returns the scene."""
    scene = c.new_scene(NAME)
    col = c.collection(scene, "Objects")
    lights = c.collection(scene, "Lights")

    albedo = c.disk_image("Albedo", _albedo_pixels(),
                          os.path.join(assets_dir, "textured_albedo.png"), "sRGB")
    rough_img = c.disk_image("Roughness", _roughness_pixels(),
                             os.path.join(assets_dir, "textured_roughness.png"),
                             "Non-Color")
    normal_img = c.packed_image("NormalMap", _normal_pixels(), "Non-Color")

    # --- TiledBox: UV -> Mapping -> image textures; normal map; math on roughness ----
    tiled, tree, bsdf = c.principled("TiledBox", roughness=0.5)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-1100, 0))
    mapping = c.node(tree, "ShaderNodeMapping", "Mapping", (-900, 0),
                     inputs={"Scale": (2.0, 2.0, 1.0), "Rotation": (0.0, 0.0, 0.1)})
    tex_albedo = c.node(tree, "ShaderNodeTexImage", "Albedo Texture", (-600, 300),
                        image=albedo, interpolation="Linear", extension="REPEAT")
    tex_rough = c.node(tree, "ShaderNodeTexImage", "Roughness Texture", (-600, 0),
                       image=rough_img, interpolation="Linear")
    tex_normal = c.node(tree, "ShaderNodeTexImage", "Normal Texture", (-600, -300),
                        image=normal_img, interpolation="Linear")
    rough_scale = c.node(tree, "ShaderNodeMath", "Roughness Scale", (-300, 0),
                         operation="MULTIPLY_ADD", use_clamp=True,
                         inputs={1: 0.8, 2: 0.1})
    normal_map = c.node(tree, "ShaderNodeNormalMap", "Normal Map", (-300, -300),
                        space="TANGENT", uv_map="UVMap", inputs={"Strength": 1.0})
    c.link(tree, coords, "UV", mapping, "Vector")
    for tex in (tex_albedo, tex_rough, tex_normal):
        c.link(tree, mapping, "Vector", tex, "Vector")
    c.link(tree, tex_albedo, "Color", bsdf, "Base Color")
    c.link(tree, tex_rough, "Color", rough_scale, 0)
    c.link(tree, rough_scale, "Value", bsdf, "Roughness")
    c.link(tree, tex_normal, "Color", normal_map, "Color")
    c.link(tree, normal_map, "Normal", bsdf, "Normal")

    # --- NoisyGround: object coords -> noise -> ramp, multiplied by a checker; bump --
    ground_mat, tree, bsdf = c.principled("NoisyGround", roughness=0.7)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-1200, 0))
    mapping = c.node(tree, "ShaderNodeMapping", "Mapping", (-1000, 0),
                     inputs={"Scale": (0.5, 0.5, 0.5)})
    noise = c.node(tree, "ShaderNodeTexNoise", "Noise", (-800, 100),
                   noise_dimensions="3D",
                   inputs={"Scale": 6.0, "Detail": 3.0, "Roughness": 0.5})
    ramp = c.node(tree, "ShaderNodeValToRGB", "Color Ramp", (-550, 200))
    ramp.color_ramp.interpolation = "LINEAR"
    ramp.color_ramp.elements[0].position = 0.3
    ramp.color_ramp.elements[0].color = (0.15, 0.22, 0.08, 1.0)
    ramp.color_ramp.elements[1].position = 0.7
    ramp.color_ramp.elements[1].color = (0.55, 0.45, 0.3, 1.0)
    mid = ramp.color_ramp.elements.new(0.5)
    mid.color = (0.35, 0.4, 0.15, 1.0)
    checker = c.node(tree, "ShaderNodeTexChecker", "Checker", (-550, -100),
                     inputs={"Scale": 4.0, "Color1": (1.0, 1.0, 1.0, 1.0),
                             "Color2": (0.6, 0.6, 0.6, 1.0)})
    mix = c.node(tree, "ShaderNodeMix", "Mix Color", (-250, 100), data_type="RGBA",
                 blend_type="MULTIPLY", clamp_result=False,
                 inputs={"Factor_Float": 1.0})
    bump = c.node(tree, "ShaderNodeBump", "Bump", (-250, -200),
                  inputs={"Strength": 0.4, "Distance": 0.05})
    c.link(tree, coords, "Object", mapping, "Vector")
    c.link(tree, mapping, "Vector", noise, "Vector")
    c.link(tree, mapping, "Vector", checker, "Vector")
    c.link(tree, noise, "Factor", ramp, "Factor")
    c.link(tree, ramp, "Color", mix, "A_Color")
    c.link(tree, checker, "Color", mix, "B_Color")
    c.link(tree, mix, "Result_Color", bsdf, "Base Color")
    c.link(tree, noise, "Factor", bump, "Height")
    c.link(tree, bump, "Normal", bsdf, "Normal")

    # --- CheckerSphere: UV checker mixed with a colour by a math-shaped factor -------
    sphere_mat, tree, bsdf = c.principled("CheckerSphere", roughness=0.3)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-1000, 0))
    checker = c.node(tree, "ShaderNodeTexChecker", "Checker", (-750, 150),
                     inputs={"Scale": 8.0, "Color1": (0.9, 0.85, 0.2, 1.0),
                             "Color2": (0.1, 0.3, 0.6, 1.0)})
    power = c.node(tree, "ShaderNodeMath", "Factor Power", (-750, -150),
                   operation="POWER", inputs={1: 2.0})
    separate = c.node(tree, "ShaderNodeSeparateXYZ", "Separate UV", (-950, -150))
    mix = c.node(tree, "ShaderNodeMix", "Mix Color", (-450, 100), data_type="RGBA",
                 blend_type="MIX",
                 inputs={"B_Color": (0.8, 0.1, 0.1, 1.0)})
    rough = c.node(tree, "ShaderNodeMath", "Roughness From Checker", (-450, -150),
                   operation="MULTIPLY_ADD", inputs={1: 0.4, 2: 0.15})
    c.link(tree, coords, "UV", checker, "Vector")
    c.link(tree, coords, "UV", separate, "Vector")
    c.link(tree, separate, "Y", power, 0)
    c.link(tree, power, "Value", mix, "Factor_Float")
    c.link(tree, checker, "Color", mix, "A_Color")
    c.link(tree, mix, "Result_Color", bsdf, "Base Color")
    c.link(tree, checker, "Factor", rough, 0)
    c.link(tree, rough, "Value", bsdf, "Roughness")

    # --- RampTorus: generated coordinates through a constant-interpolation ramp -------
    torus_mat, tree, bsdf = c.principled("RampTorus", roughness=0.4)
    coords = c.node(tree, "ShaderNodeTexCoord", "Texture Coordinate", (-900, 0))
    separate = c.node(tree, "ShaderNodeSeparateXYZ", "Separate Generated", (-700, 0))
    ramp = c.node(tree, "ShaderNodeValToRGB", "Color Ramp", (-450, 0))
    ramp.color_ramp.interpolation = "CONSTANT"
    ramp.color_ramp.elements[0].color = (0.8, 0.2, 0.5, 1.0)
    ramp.color_ramp.elements[1].position = 0.66
    ramp.color_ramp.elements[1].color = (0.2, 0.7, 0.9, 1.0)
    ramp.color_ramp.elements.new(0.33).color = (0.95, 0.8, 0.3, 1.0)
    c.link(tree, coords, "Generated", separate, "Vector")
    c.link(tree, separate, "X", ramp, "Factor")
    c.link(tree, ramp, "Color", bsdf, "Base Color")

    # --- geometry ------------------------------------------------------------------
    c.assign(c.add_object("Ground", c.grid_mesh("Ground", 12.0, 12.0), col), ground_mat)
    c.assign(c.add_object("TiledBox", c.box_mesh("TiledBox", (1.4, 1.4, 1.4)), col,
                          (-1.6, 0.3, 0.7), (0, 0, 30)), tiled)
    c.assign(c.add_object("CheckerSphere", c.uv_sphere_mesh("CheckerSphere", 0.8, 48, 24),
                          col, (0.6, 0.6, 0.8), (0, 0, -20)), sphere_mat)
    c.assign(c.add_object("RampTorus", c.torus_mesh("RampTorus", 0.6, 0.22, 48, 16),
                          col, (2.3, -0.6, 0.35), (15, 0, 0)), torus_mat)

    # --- lights ----------------------------------------------------------------------
    target = (0.2, 0.3, 0.5)
    c.make_light("Key", "AREA", lights, (-3.0, -3.5, 4.5), target, energy=500.0,
                 color=(1.0, 0.95, 0.9), shape="SQUARE", size=1.5)
    c.make_light("Fill", "POINT", lights, (4.0, -2.0, 2.5), energy=150.0,
                 color=(0.8, 0.9, 1.0), shadow_soft_size=0.5)
    c.make_light("Sun", "SUN", lights, (0.0, 0.0, 8.0), (1.0, 2.0, 0.0), energy=0.8,
                 color=(1.0, 0.97, 0.92), angle=0.02)

    c.make_camera(scene, (0.5, -7.0, 3.2), (0.3, 0.2, 0.5), lens=40.0)
    return scene


if __name__ == "__main__":
    c.main(NAME)
