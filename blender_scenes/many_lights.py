"""many_lights: 44 lights of every type, some without shadows, with light and shadow
linking.

Exercises: the light cache and per-light costs (DESIGN.md: editing one light in a 40-light
scene costs one light). Lights, all named by type and index: a spot "Key", points
"Point00".."Point11", spots "Spot00".."Spot10", area lights of all four shapes
"AreaSquare00".."03", "AreaRect00".."03", "AreaDisk00".."03", "AreaEllipse00".."03", and
suns "Sun00".."Sun03"; every fifth light casts no shadow. Linking (Cycles light linking):

* "Key": receivers "KeyReceivers" = INCLUDE Ball00..Ball03 and the child collection
  "BackRow" -> Key lights only those objects.
* "Point03": receivers "Point03Receivers" = EXCLUDE Floor -> lights everything but the floor.
* "Spot02": blockers "Spot02Blockers" = EXCLUDE Box01, Box03 -> those cast no shadow from it.
* "AreaDisk01": blockers "AreaDisk01Blockers" = INCLUDE Ball02 -> only Ball02 casts shadows
  from it.

Objects: a floor and a 4 x 5 grid of spheres "BallNN" and boxes "BoxNN" (the back row,
row 3, is also in the collection "BackRow").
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

NAME = "many_lights"
ROWS, COLS = 4, 5


def _hue(k: int, sat: float = 0.35) -> tuple[float, float, float]:
    """Evenly spread, gently saturated light colours."""
    return colorsys.hsv_to_rgb((k * 0.618034) % 1.0, sat, 1.0)


def _link_set(name: str, members: list[bpy.types.Object | bpy.types.Collection],
              state: str) -> bpy.types.Collection:
    """A light/shadow linking collection (not shown in the scene) with every member in
    link state ``state`` (INCLUDE or EXCLUDE).

    bpy 5.0: the state lives on the membership, ``collection.collection_objects[i]
    .light_linking.link_state`` (and ``collection_children`` for child collections).
    """
    col = c.unlinked_collection(name)
    for member in members:
        if isinstance(member, bpy.types.Collection):
            col.children.link(member)
        else:
            col.objects.link(member)
    for entry in (*col.collection_objects, *col.collection_children):
        entry.light_linking.link_state = state
    return col


def build(assets_dir: str) -> bpy.types.Scene:
    """Build the many-lights scene (no assets on disk). Returns the scene."""
    scene = c.new_scene(NAME)
    col = c.collection(scene, "Objects")
    back_row = c.collection(scene, "BackRow", parent=col)
    lights = c.collection(scene, "Lights")

    floor_mat = c.principled("Floor", (0.45, 0.45, 0.45), roughness=0.7)[0]
    mats = [c.principled("Matte", (0.7, 0.7, 0.7), roughness=0.9)[0],
            c.principled("Satin", (0.6, 0.3, 0.2), roughness=0.4)[0],
            c.principled("Steel", (0.8, 0.8, 0.82), roughness=0.25, metallic=1.0)[0],
            c.principled("Glaze", (0.2, 0.4, 0.7), roughness=0.1, Coat_Weight=0.5)[0]]

    floor = c.add_object("Floor", c.grid_mesh("Floor", 16.0, 16.0), col)
    c.assign(floor, floor_mat)

    objs: dict[str, bpy.types.Object] = {}
    ball_mesh = c.uv_sphere_mesh("Ball", 0.35, 24, 12)  # shared mesh data
    box_mesh = c.box_mesh("Box", (0.6, 0.6, 0.6))
    for mesh in (ball_mesh, box_mesh):
        mesh.materials.append(None)  # one slot, filled per object
    n_ball = n_box = 0
    for r in range(ROWS):
        for k in range(COLS):
            x, y = (k - (COLS - 1) / 2) * 1.3, (r - (ROWS - 1) / 2) * 1.3
            target = back_row if r == ROWS - 1 else col
            if (r + k) % 2 == 0:
                name, n_ball = f"Ball{n_ball:02d}", n_ball + 1
                obj = c.add_object(name, ball_mesh, target, (x, y, 0.35))
            else:
                name, n_box = f"Box{n_box:02d}", n_box + 1
                obj = c.add_object(name, box_mesh, target, (x, y, 0.3), (0, 0, 20 * k))
            objs[name] = obj
            # The mesh data is shared, so the material is linked to the object's slot.
            obj.material_slots[0].link = "OBJECT"
            obj.material_slots[0].material = mats[(r * COLS + k) % len(mats)]

    # --- lights ----------------------------------------------------------------------
    specs: list[tuple[str, str, dict]] = [("Key", "SPOT", {})]
    specs += [(f"Point{i:02d}", "POINT", {}) for i in range(12)]
    specs += [(f"Spot{i:02d}", "SPOT", {}) for i in range(11)]
    for shape, label in (("SQUARE", "Square"), ("RECTANGLE", "Rect"),
                         ("DISK", "Disk"), ("ELLIPSE", "Ellipse")):
        specs += [(f"Area{label}{i:02d}", "AREA", {"shape": shape}) for i in range(4)]
    specs += [(f"Sun{i:02d}", "SUN", {}) for i in range(4)]

    made: dict[str, bpy.types.Object] = {}
    n = len(specs)
    for idx, (name, kind, props) in enumerate(specs):
        angle = 2 * math.pi * idx / n
        radius = 5.0 + 1.5 * (idx % 3)
        loc = (radius * math.cos(angle), radius * math.sin(angle), 2.5 + (idx % 4) * 0.8)
        target = (0.5 * math.cos(3 * angle), 0.5 * math.sin(3 * angle), 0.3)
        shadow = idx % 5 != 4
        color = _hue(idx)
        if kind == "POINT":
            obj = c.make_light(name, kind, lights, loc, energy=25.0, color=color,
                               shadow=shadow, shadow_soft_size=0.1 + 0.05 * (idx % 4))
        elif kind == "SPOT":
            obj = c.make_light(name, kind, lights, loc, target, energy=60.0,
                               color=color, shadow=shadow,
                               shadow_soft_size=0.05 + 0.05 * (idx % 3),
                               spot_size=math.radians(30 + 5 * (idx % 5)),
                               spot_blend=0.1 + 0.1 * (idx % 4))
        elif kind == "AREA":
            size = 0.5 + 0.25 * (idx % 3)
            extra = {"size": size}
            if props["shape"] in ("RECTANGLE", "ELLIPSE"):
                extra["size_y"] = size * 0.5
            obj = c.make_light(name, kind, lights, loc, target, energy=35.0,
                               color=color, shadow=shadow, **props, **extra)
        else:
            obj = c.make_light(name, kind, lights, (0.0, 0.0, 10.0),
                               (loc[0] * 0.6, loc[1] * 0.6, 0.0), energy=0.025,
                               color=color, shadow=shadow,
                               angle=math.radians(1.0 + 2.0 * (idx % 3)))
        made[name] = obj
    made["Key"].data.energy = 600.0
    made["Key"].data.use_shadow = True

    # --- light and shadow linking ----------------------------------------------------
    balls = [objs[f"Ball{i:02d}"] for i in range(4)]
    made["Key"].light_linking.receiver_collection = _link_set(
        "KeyReceivers", [*balls, back_row], "INCLUDE")
    made["Point03"].light_linking.receiver_collection = _link_set(
        "Point03Receivers", [floor], "EXCLUDE")
    made["Spot02"].light_linking.blocker_collection = _link_set(
        "Spot02Blockers", [objs["Box01"], objs["Box03"]], "EXCLUDE")
    made["AreaDisk01"].light_linking.blocker_collection = _link_set(
        "AreaDisk01Blockers", [objs["Ball02"]], "INCLUDE")
    for name in ("Point03", "Spot02", "AreaDisk01"):
        made[name].data.use_shadow = True  # linking is moot on a shadowless light

    c.make_camera(scene, (0.0, -9.0, 5.5), (0.0, 0.0, 0.3), lens=40.0)
    return scene


if __name__ == "__main__":
    c.main(NAME)
