"""The scene camera: projection, depth of field, shutter (motion: :mod:`.motion`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from lightspeed.compiler.scene import Camera, DepthOfField

from .common import matrix
from .context import ExportContext


def read_camera(ctx: ExportContext) -> Camera:
    """The scene camera as the snapshot holds it (a default camera if there is none)."""
    cam_obj = ctx.scene.camera
    if cam_obj is None:
        ctx.diag.append(f"scene '{ctx.scene.name}' has no camera: default camera used")
        return Camera()
    ob = cam_obj.evaluated_get(ctx.dg)
    data = ob.data
    r = ctx.scene_eval.render
    cam_type = data.type
    if cam_type not in ("PERSP", "ORTHO"):
        ctx.diag.append(f"camera '{ob.name}': type {cam_type} is not supported; "
                        "exported as perspective")
        cam_type = "PERSP"
    mw = matrix(ob.matrix_world)
    dof = data.dof
    return Camera(
        name=ob.name,
        type=cam_type,
        matrix_world=mw,
        lens=float(data.lens),
        sensor_width=float(data.sensor_width),
        sensor_height=float(data.sensor_height),
        sensor_fit=data.sensor_fit,
        ortho_scale=float(data.ortho_scale),
        shift_x=float(data.shift_x),
        shift_y=float(data.shift_y),
        clip_start=float(data.clip_start),
        clip_end=float(data.clip_end),
        dof=DepthOfField(
            use=bool(dof.use_dof),
            focus_distance=focus_distance(ctx, dof, mw),
            fstop=float(dof.aperture_fstop),
            blades=int(dof.aperture_blades),
            rotation=float(dof.aperture_rotation),
            ratio=float(dof.aperture_ratio),
        ),
        shutter=float(r.motion_blur_shutter),
        shutter_position=r.motion_blur_position,
        motion_times=np.zeros(1),
        motion_matrices=mw[None].copy(),
    )


def focus_distance(ctx: ExportContext, dof: Any, mw: np.ndarray) -> float:
    """Focus distance; with a focus object, its distance along the camera axis.

    As Cycles: ``|dot(normalize(camera z), camera position - focus position)|``; a
    bone sub-target of an armature focus object uses the bone's head.
    """
    target = dof.focus_object
    if target is None:
        return float(dof.focus_distance)
    t_eval = target.evaluated_get(ctx.dg)
    tm = matrix(t_eval.matrix_world)
    sub = dof.focus_subtarget
    if sub and t_eval.type == "ARMATURE" and t_eval.pose and sub in t_eval.pose.bones:
        tm = tm @ matrix(t_eval.pose.bones[sub].matrix)
    axis = mw[:3, 2]
    n = float(np.linalg.norm(axis))
    if n == 0.0:
        return float(dof.focus_distance)
    return float(abs(np.dot(axis / n, mw[:3, 3] - tm[:3, 3])))
