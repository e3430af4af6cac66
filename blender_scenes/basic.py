"""basic: the smallest scene with every light type and the common surface models.

Exercises: a ground plane and seven objects (UV spheres, a cube, a torus, a cone, a
cylinder) whose materials cover the Principled BSDF's main lobes -- rough dielectric,
metal, low-roughness gloss with Specular IOR Level and Specular Tint, coat, sheen,
emission -- plus a plain Diffuse BSDF (the ground) and a Glossy BSDF. All four light types,
all casting shadows: point "Key" (with radius), spot "Spot" (size and blend), area "Area"
(rectangle), sun "Sun" (with angle).

The emissive material's Cycles emission sampling is off, so the cone glows to the camera
but is not sampled as a light. Removed to match Lightspeed (which has no mesh lights):
the cone is also invisible to diffuse, glossy and transmission rays, because Cycles'
BSDF rays otherwise still hit it and light the floor around it (and show it in the
chrome and gold) even with emission sampling off. It still casts shadows. Direct
lighting then comes only from the four lights and the world.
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

NAME = "basic"


def build(assets_dir: str) -> bpy.types.Scene:
    """Build the basic scene (no assets on disk). Returns the scene."""
    scene = c.new_scene(NAME)
    col = c.collection(scene, "Objects")
    lights = c.collection(scene, "Lights")

    # --- materials -----------------------------------------------------------------
    ground_mat, tree = c.new_material("GroundDiffuse")
    diffuse = c.node(tree, "ShaderNodeBsdfDiffuse", "Diffuse BSDF", (0, 0),
                     inputs={"Color": (0.5, 0.5, 0.5, 1.0), "Roughness": 0.0})
    c.link(tree, diffuse, "BSDF", tree.nodes["Material Output"], "Surface")

    chrome, tree = c.new_material("Chrome")
    # The Glossy BSDF's bl_idname is ShaderNodeBsdfAnisotropic since Blender 4.0
    # ("ShaderNodeBsdfGlossy" is only an alias accepted by nodes.new).
    glossy = c.node(tree, "ShaderNodeBsdfAnisotropic", "Glossy BSDF", (0, 0),
                    inputs={"Color": (0.9, 0.9, 0.92, 1.0), "Roughness": 0.15},
                    distribution="GGX")
    c.link(tree, glossy, "BSDF", tree.nodes["Material Output"], "Surface")

    plastic = c.principled("RoughPlastic", (0.7, 0.12, 0.08), roughness=0.65)[0]
    gold = c.principled("Gold", (1.0, 0.76, 0.33), roughness=0.3, metallic=1.0)[0]
    lacquer = c.principled("Lacquer", (0.05, 0.25, 0.1), roughness=0.08,
                           Specular_IOR_Level=0.8,
                           Specular_Tint=(0.6, 1.0, 0.7), IOR=1.6)[0]
    coated = c.principled("CoatedPaint", (0.1, 0.2, 0.7), roughness=0.45,
                          Coat_Weight=1.0, Coat_Roughness=0.05, Coat_IOR=1.5)[0]
    velvet = c.principled("Velvet", (0.35, 0.05, 0.3), roughness=0.8,
                          Sheen_Weight=1.0, Sheen_Roughness=0.4,
                          Sheen_Tint=(1.0, 0.8, 0.9))[0]
    emissive = c.principled("Emissive", (0.1, 0.1, 0.1), roughness=0.5,
                            Emission_Color=(1.0, 0.5, 0.15), Emission_Strength=3.0)[0]
    emissive.cycles.emission_sampling = "NONE"  # glows, but is not a light source

    # --- geometry ------------------------------------------------------------------
    ground = c.add_object("Ground", c.grid_mesh("Ground", 14.0, 14.0), col)
    c.assign(ground, ground_mat)

    objects = [
        ("PlasticSphere", c.uv_sphere_mesh("PlasticSphere", 0.6, 32, 16),
         (-3.0, 0.4, 0.6), (0, 0, 0), plastic),
        ("GoldSphere", c.uv_sphere_mesh("GoldSphere", 0.6, 32, 16),
         (-1.6, 1.2, 0.6), (0, 0, 0), gold),
        ("CoatCube", c.box_mesh("CoatCube", (1.0, 1.0, 1.0)),
         (-0.3, 0.3, 0.5), (0, 0, 25), coated),
        ("LacquerSphere", c.uv_sphere_mesh("LacquerSphere", 0.5, 32, 16),
         (1.0, -0.6, 0.5), (0, 0, 0), lacquer),
        ("SheenTorus", c.torus_mesh("SheenTorus", 0.55, 0.2, 40, 16),
         (1.4, 1.3, 0.2), (0, 0, 0), velvet),
        ("EmissiveCone", c.cylinder_mesh("EmissiveCone", 0.45, 0.0, 1.2, 32),
         (3.0, 0.6, 0.0), (0, 0, 0), emissive),
        ("ChromeCylinder", c.cylinder_mesh("ChromeCylinder", 0.3, 0.3, 0.9, 32),
         (-1.9, -1.0, 0.0), (0, 0, 0), chrome),
    ]
    for name, mesh, loc, rot, mat in objects:
        c.assign(c.add_object(name, mesh, col, loc, rot), mat)
    # Not a light in Cycles either: BSDF rays must not see the glowing cone (see above).
    cone = scene.objects["EmissiveCone"]
    cone.visible_diffuse = cone.visible_glossy = cone.visible_transmission = False

    # --- lights: all four types, all casting shadows --------------------------------
    target = (0.0, 0.3, 0.4)
    c.make_light("Key", "POINT", lights, (3.0, -3.0, 4.0), energy=450.0,
                 color=(1.0, 0.95, 0.85), shadow_soft_size=0.25)
    c.make_light("Spot", "SPOT", lights, (-4.5, -2.5, 4.5), target, energy=600.0,
                 color=(0.85, 0.9, 1.0), shadow_soft_size=0.1,
                 spot_size=0.75, spot_blend=0.3)  # spot_size is the full cone angle
    c.make_light("Area", "AREA", lights, (2.5, 4.0, 3.0), target, energy=300.0,
                 color=(1.0, 1.0, 1.0), shape="RECTANGLE", size=2.0, size_y=1.0)
    c.make_light("Sun", "SUN", lights, (0.0, 0.0, 8.0), (-1.5, 1.0, 0.0), energy=0.6,
                 color=(1.0, 0.98, 0.9), angle=0.0873)  # 5 degrees

    c.make_camera(scene, (0.0, -8.5, 3.6), (0.0, 0.4, 0.4), lens=40.0)
    return scene


if __name__ == "__main__":
    c.main(NAME)
