"""Motion blur: instance and camera transforms sampled over the shutter.

When ``render.use_motion_blur`` is on, every instance's and the camera's
``matrix_world`` is sampled at shutter open, centre and close (Blender's
``motion_blur_shutter`` and ``motion_blur_position``), once per time for all objects,
by stepping the frame and re-evaluating the depsgraph; the frame is restored afterwards.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lightspeed.compiler.scene import SnapshotError

from .common import matrix, unique
from .context import ExportContext
from .objects import instance_name


def motion_times(render: Any) -> list[float]:
    """Shutter open, centre and close relative to the frame (Blender's positions)."""
    s = float(render.motion_blur_shutter)
    pos = render.motion_blur_position
    if pos == "START":
        return [0.0, 0.5 * s, s]
    if pos == "END":
        return [-s, -0.5 * s, 0.0]
    return [-0.5 * s, 0.0, 0.5 * s]


def sample_motion(ctx: ExportContext) -> None:
    """Sample instance and camera transforms over the shutter, once per time."""
    times = motion_times(ctx.scene_eval.render)
    scene = ctx.scene
    frame = int(scene.frame_current)
    subframe = float(scene.frame_subframe)
    frame_set = ctx.frame_set or (lambda f, sf: scene.frame_set(f, subframe=sf))
    by_time: list[dict[str, np.ndarray]] = []
    cam_by_time: list[np.ndarray] = []
    current = {inst.name: inst.matrix_world for inst in ctx.snap.instances}
    try:
        for t in times:
            if t == 0.0 and subframe == 0.0:
                by_time.append(current)
                cam_by_time.append(ctx.snap.camera.matrix_world)
                continue
            absolute = frame + subframe + t
            f = math.floor(absolute)
            sf = absolute - f
            frame_set(int(f), float(sf))
            got = int(ctx.dg.scene_eval.frame_current)
            if got != int(f):
                raise SnapshotError(
                    "motion blur: the depsgraph did not follow the frame change "
                    f"(asked for frame {int(f)}, it is at {got}); export a render "
                    "engine's depsgraph with frame_set=engine.frame_set")
            by_time.append(_matrices_now(ctx))
            cam_by_time.append(_camera_matrix_now(ctx))
    finally:
        frame_set(frame, subframe)
    nomotion = _objects_without_motion(ctx)
    missing = []
    for inst in ctx.snap.instances:
        if inst.object_name in nomotion:
            continue
        mats = []
        for d in by_time:
            m = d.get(inst.name)
            if m is None:
                missing.append(inst.name)
                m = inst.matrix_world
            mats.append(m)
        inst.motion_times = np.asarray(times, dtype=np.float64)
        inst.motion_matrices = np.stack(mats).astype(np.float64)
    if missing:
        names = sorted(set(missing))
        ctx.diag.append("motion blur: instance(s) not present at every shutter time "
                        f"(held still there): {', '.join(names[:10])}"
                        + (" ..." if len(names) > 10 else ""))
    cam = ctx.snap.camera
    if scene.camera is not None:
        cam.motion_times = np.asarray(times, dtype=np.float64)
        cam.motion_matrices = np.stack(cam_by_time).astype(np.float64)


def _matrices_now(ctx: ExportContext) -> dict[str, np.ndarray]:
    """Instance name -> matrix_world for the depsgraph's current time.

    Names are made exactly as :func:`.meshes.read_mesh_instance` makes them.
    """
    used: set[str] = set()
    out: dict[str, np.ndarray] = {}
    for inst in ctx.dg.object_instances:
        obj = inst.object
        if obj.type != "MESH" or obj.data is None:
            continue
        if not inst.is_instance and not inst.show_self:
            continue
        out[unique(instance_name(inst), used)] = matrix(inst.matrix_world)
    return out


def _camera_matrix_now(ctx: ExportContext) -> np.ndarray:
    cam = ctx.scene.camera
    if cam is None:
        return ctx.snap.camera.matrix_world
    return matrix(cam.evaluated_get(ctx.dg).matrix_world)


def _objects_without_motion(ctx: ExportContext) -> set[str]:
    """Objects with Cycles' per-object motion blur switched off."""
    out = set()
    for inst in ctx.snap.instances:
        ob = ctx.scene.objects.get(inst.object_name)
        cyc = getattr(ob, "cycles", None) if ob is not None else None
        if cyc is not None and not cyc.use_motion_blur:
            out.add(inst.object_name)
    return out
