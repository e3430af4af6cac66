"""motion_dof: object motion blur and camera depth of field in one frame.

Exercises: "MovingBall" translates and "SpinningCube" rotates, keyframed (linear) at
frames 0 and 2, so rendering frame 1 with motion blur on (shutter 0.5, centred) smears
them over [0.75, 1.25]; the camera focuses on "FocusBall" (focus object) at f/1.8 with six
aperture blades rotated 15 degrees, so "NearCone" in front and "FarTorus" behind are out
of focus. The other objects are static. Lights: area "Key", point "Fill", sun "Sun".

Removed to match Lightspeed: the moving ball casts no shadow (Ray Visibility: Shadow
off). Cycles traces each shadow ray at its camera ray's time, so the shadow of a moving
object is motion blurred; Lightspeed shades and traces shadows once, at the shutter
centre, which would give a sharp shadow (the spinning cube's shadow, which barely
changes over the shutter, is kept).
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
from bpy_extras import anim_utils

from . import _common as c

NAME = "motion_dof"
FRAME = 1
SHUTTER = 0.5


def _keyframe_linear(obj: bpy.types.Object, path: str,
                     keys: list[tuple[int, tuple[float, float, float]]]) -> None:
    """Keyframe ``obj.<path>`` at the given frames with linear interpolation.

    bpy 5.0 has layered (slotted) actions only: ``Action.fcurves`` is gone, the F-curves
    live in the channelbag of the object's action slot.
    """
    for frame, value in keys:
        setattr(obj, path, value)
        obj.keyframe_insert(path, frame=frame)
    anim = obj.animation_data
    bag = anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot)
    for fcurve in bag.fcurves:
        if fcurve.data_path == path:
            for key in fcurve.keyframe_points:
                key.interpolation = "LINEAR"
            fcurve.update()


def build(assets_dir: str) -> bpy.types.Scene:
    """Build the motion blur / depth of field scene (no assets). Returns the scene."""
    scene = c.new_scene(NAME)
    scene.frame_start, scene.frame_end = 0, 2
    render = scene.render
    render.use_motion_blur = True
    render.motion_blur_shutter = SHUTTER
    render.motion_blur_position = "CENTER"
    col = c.collection(scene, "Objects")
    lights = c.collection(scene, "Lights")

    floor = c.principled("Floor", (0.5, 0.5, 0.5), roughness=0.85)[0]
    red = c.principled("RedPaint", (0.8, 0.1, 0.05), roughness=0.35)[0]
    blue = c.principled("BluePlastic", (0.1, 0.25, 0.8), roughness=0.5)[0]
    white = c.principled("WhiteCeramic", (0.85, 0.85, 0.8), roughness=0.2)[0]
    green = c.principled("GreenMatte", (0.15, 0.6, 0.2), roughness=0.7)[0]
    gold = c.principled("Brass", (0.9, 0.7, 0.35), roughness=0.3, metallic=1.0)[0]

    c.assign(c.add_object("Floor", c.grid_mesh("Floor", 20.0, 20.0), col), floor)

    ball = c.add_object("MovingBall", c.uv_sphere_mesh("MovingBall", 0.45, 32, 16), col)
    c.assign(ball, red)
    ball.visible_shadow = False  # a motion-blurred shadow Lightspeed cannot match (above)
    _keyframe_linear(ball, "location", [(0, (-1.6, 0.0, 0.45)), (2, (1.6, 0.0, 0.45))])

    cube = c.add_object("SpinningCube", c.box_mesh("SpinningCube", (0.8, 0.8, 0.8)), col)
    c.assign(cube, blue)
    cube.location = (-1.2, 1.5, 0.4)
    _keyframe_linear(cube, "rotation_euler",
                     [(0, (0.0, 0.0, 0.0)), (2, (0.0, 0.0, math.radians(90.0)))])

    focus = c.add_object("FocusBall", c.uv_sphere_mesh("FocusBall", 0.5, 32, 16), col,
                         (1.3, 1.2, 0.5))
    c.assign(focus, white)
    c.assign(c.add_object("NearCone", c.cylinder_mesh("NearCone", 0.3, 0.0, 0.9, 32),
                          col, (-0.9, -2.8, 0.0)), green)
    c.assign(c.add_object("FarTorus", c.torus_mesh("FarTorus", 0.7, 0.25, 48, 16), col,
                          (0.5, 6.0, 0.8), (70, 0, 0)), gold)

    c.make_light("Key", "AREA", lights, (-3.0, -3.0, 5.0), (0.0, 0.5, 0.5),
                 energy=500.0, shape="RECTANGLE", size=2.0, size_y=1.0)
    c.make_light("Fill", "POINT", lights, (4.0, -2.0, 2.0), energy=150.0,
                 color=(0.85, 0.9, 1.0), shadow_soft_size=0.4)
    c.make_light("Sun", "SUN", lights, (0.0, 0.0, 8.0), (1.0, 2.0, 0.0), energy=0.5,
                 angle=math.radians(3.0))

    cam = c.make_camera(scene, (0.0, -6.5, 1.8), (0.2, 1.0, 0.5), lens=50.0)
    dof = cam.data.dof
    dof.use_dof = True
    dof.focus_object = focus
    dof.focus_distance = (focus.location - cam.location).length  # used if unset
    dof.aperture_fstop = 1.8
    dof.aperture_blades = 6
    dof.aperture_rotation = math.radians(15.0)
    dof.aperture_ratio = 1.0

    scene.frame_set(FRAME)
    return scene


if __name__ == "__main__":
    c.main(NAME)
