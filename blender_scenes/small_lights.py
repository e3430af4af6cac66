"""small_lights: sixteen small lights in low-roughness surfaces, one light linked.

The second scene of issue #14: the highlights of small lights in glossy surfaces are a
few pixels wide, far narrower than a micro-polygon at the default shading rate.

Exercises: points "Point00".."Point09" (radius 0.02 .. 0.05) in a ring above the
objects, spots "Spot00".."Spot03" (radius 0.03, cones of 25 .. 40 degrees), a small disk
area light "Disk" (0.3 across) and a sun "Sun" (0.5 degrees), in different colours.
Surfaces, all of roughness 0.05 .. 0.2: a grey glossy floor "Floor" (0.12), metallic
spheres "Chrome" (0.05), "Gold" (0.1) and "Copper" (0.2), a coated box "CoatBox"
(base 0.3, coat 0.05) and a glossy plastic torus "Torus" (0.08).  Light linking:
"Point00" lights only the spheres (receivers "Point00Receivers" = INCLUDE Chrome, Gold,
Copper).  The world is black (the one scene without the shared dim world), so the
glossy surfaces reflect only the lights.
"""

from __future__ import annotations

import colorsys
import math
import os
import sys

if __name__ == "__main__" and not __package__:  # run as a file, not with -m:
    # import this folder as the package it is (blender_scenes in a checkout)
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    __package__ = os.path.basename(os.path.dirname(os.path.abspath(__file__)))

import bpy

from . import _common as c

NAME = "small_lights"
N_POINTS = 10
N_SPOTS = 4


def _hue(k: int, sat: float = 0.4) -> tuple[float, float, float]:
    """Evenly spread light colours (golden-ratio hues)."""
    return colorsys.hsv_to_rgb((k * 0.618034) % 1.0, sat, 1.0)


def _receivers(name: str, members: list[bpy.types.Object]) -> bpy.types.Collection:
    """A light-linking receiver collection (shown in no scene) that INCLUDEs ``members``.

    bpy 5.0: the state lives on the membership, ``collection.collection_objects[i]
    .light_linking.link_state``.
    """
    col = c.unlinked_collection(name)
    for member in members:
        col.objects.link(member)
    for entry in col.collection_objects:
        entry.light_linking.link_state = "INCLUDE"
    return col


def build(assets_dir: str) -> bpy.types.Scene:
    """Build the small-lights scene (no assets on disk). Returns the scene."""
    scene = c.new_scene(NAME)
    # A black world: a uniform world reflected in these sharp lobes is a separate
    # problem (sampled uniformly over the sphere, DESIGN.md's known limitation) and
    # would swamp the highlights this scene is about.
    scene.world.node_tree.nodes["Background"].inputs["Color"].default_value = (
        0.0, 0.0, 0.0, 1.0)
    col = c.collection(scene, "Objects")
    lights = c.collection(scene, "Lights")

    floor_mat = c.principled("GlossyFloor", (0.25, 0.25, 0.27), roughness=0.12)[0]
    chrome = c.principled("Chrome", (0.9, 0.9, 0.92), roughness=0.05, metallic=1.0)[0]
    gold = c.principled("Gold", (1.0, 0.78, 0.35), roughness=0.1, metallic=1.0)[0]
    copper = c.principled("Copper", (0.95, 0.55, 0.4), roughness=0.2, metallic=1.0)[0]
    coat = c.principled("CoatBlue", (0.1, 0.2, 0.55), roughness=0.3, Coat_Weight=1.0,
                        Coat_Roughness=0.05)[0]
    plastic = c.principled("GlossyRed", (0.6, 0.05, 0.05), roughness=0.08)[0]

    c.assign(c.add_object("Floor", c.grid_mesh("Floor", 12.0, 12.0), col), floor_mat)
    spheres = []
    for name, mat, x in (("Chrome", chrome, -1.4), ("Gold", gold, 0.0),
                         ("Copper", copper, 1.4)):
        obj = c.add_object(name, c.uv_sphere_mesh(name, 0.55, 48, 24), col,
                           (x, 0.0, 0.55))
        c.assign(obj, mat)
        spheres.append(obj)
    c.assign(c.add_object("CoatBox", c.box_mesh("CoatBox", (0.9, 0.9, 0.9)), col,
                          (-2.6, 1.3, 0.45), (0, 0, 30)), coat)
    c.assign(c.add_object("Torus", c.torus_mesh("Torus", 0.5, 0.18, 48, 16), col,
                          (2.6, 1.2, 0.3), (20, 0, 0)), plastic)

    # --- lights ----------------------------------------------------------------------
    made: dict[str, bpy.types.Object] = {}
    for i in range(N_POINTS):
        angle = 2 * math.pi * (i + 0.5) / N_POINTS
        loc = (3.2 * math.cos(angle), 3.2 * math.sin(angle) - 0.5, 1.6 + 0.5 * (i % 3))
        made[f"Point{i:02d}"] = c.make_light(
            f"Point{i:02d}", "POINT", lights, loc, energy=40.0 + 10.0 * (i % 4),
            color=_hue(i), shadow_soft_size=0.02 + 0.01 * (i % 4))
    for i in range(N_SPOTS):
        x = -2.4 + 1.6 * i
        made[f"Spot{i:02d}"] = c.make_light(
            f"Spot{i:02d}", "SPOT", lights, (x, -2.5, 3.5), (0.6 * x, 0.3, 0.3),
            energy=150.0, color=_hue(N_POINTS + i, 0.25), shadow_soft_size=0.03,
            spot_size=math.radians(25.0 + 5.0 * i), spot_blend=0.1)
    made["Disk"] = c.make_light("Disk", "AREA", lights, (0.5, -1.5, 3.0), (0.0, 0.2, 0.4),
                                energy=60.0, color=(1.0, 0.97, 0.92), shape="DISK",
                                size=0.3)
    made["Sun"] = c.make_light("Sun", "SUN", lights, (0.0, 0.0, 8.0), (1.5, 2.0, 0.0),
                               energy=0.3, color=(0.9, 0.95, 1.0),
                               angle=math.radians(0.5))

    # --- light linking: Point00 lights the spheres only ------------------------------
    made["Point00"].light_linking.receiver_collection = _receivers("Point00Receivers",
                                                                   spheres)

    c.make_camera(scene, (0.0, -6.0, 2.6), (0.0, 0.4, 0.5), lens=40.0)
    return scene


if __name__ == "__main__":
    c.main(NAME)
