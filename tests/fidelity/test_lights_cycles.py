"""Light conventions against Cycles: a white diffuse plane under each light type.

With one shading sample per hit (rate 0) the reference image is the light's irradiance
field as Lightspeed computes it; Cycles (1024 spp, bounces 0) must agree within the
tolerance below, set by Cycles' own noise at that sample count.  This is where the area
light's ``strength / (pi A)`` radiance was measured.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import bpy
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.blendfile import load_blend
from lightspeed.compiler.cycles import render_cycles
from lightspeed.compiler.imageio import read_image
from lightspeed.compiler.reference import render_reference

RTOL = 0.01  # relative, on pixels brighter than 2% of the maximum


def _scene(kind: str, path, soft_falloff: bool = True) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.render.resolution_x = sc.render.resolution_y = 32
    world = bpy.data.worlds.new("W")
    sc.world = world
    for n in world.node_tree.nodes:
        if n.type == "BACKGROUND":
            n.inputs["Color"].default_value = (0.5, 0.5, 0.5, 1.0) if kind == "WORLD" \
                else (0.0, 0.0, 0.0, 1.0)
    bpy.ops.mesh.primitive_plane_add(size=20)
    plane = bpy.context.object
    mat = bpy.data.materials.new("White")
    nodes = mat.node_tree.nodes
    nodes.clear()
    d = nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (1, 1, 1, 1)
    mat.node_tree.links.new(d.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs[0])
    plane.data.materials.append(mat)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    sc.collection.objects.link(cam)
    sc.camera = cam
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = 8
    cam.location = (0, 0, 10)
    if kind != "WORLD":
        data = bpy.data.lights.new("L", kind)
        ob = bpy.data.objects.new("L", data)
        sc.collection.objects.link(ob)
        ob.location = (0.5, -0.3, 2.0)
        if kind == "AREA":
            data.energy, data.size, data.size_y, data.shape = 100, 1.5, 0.6, "RECTANGLE"
            ob.rotation_euler = (0.3, 0.0, 0.4)
        elif kind == "POINT":
            data.energy, data.shadow_soft_size = 100, 0.6
            data.use_soft_falloff = soft_falloff
        elif kind == "SPOT":
            data.energy, data.shadow_soft_size = 100, 0.0
            data.spot_size, data.spot_blend = math.radians(120), 0.4
        else:
            data.energy, data.angle = 3.0, math.radians(5)
            ob.rotation_euler = (0.5, 0.2, 0)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))


@pytest.mark.parametrize("kind, soft", [("POINT", True), ("POINT", False), ("SPOT", True),
                                        ("AREA", True), ("SUN", True), ("WORLD", True)])
def test_light_matches_cycles_on_a_diffuse_plane(kind, soft, tmp_path, gl_ctx) -> None:
    blend = tmp_path / "light.blend"
    _scene(kind, blend, soft)
    with ThreadPoolExecutor(1) as pool:  # Cycles renders in a child process meanwhile
        job = pool.submit(render_cycles, str(blend), str(tmp_path / "c.exr"), spp=1024)
        result = bake(load_blend(str(blend)), BakeOptions(spp=16, shading_rate=0.0),
                      ctx=gl_ctx)
        ref = render_reference(result, result.scene.lights, light_samples=256,
                               world_samples=256)[..., :3]
        job.result()
    cyc = read_image(str(tmp_path / "c.exr"))[..., :3]
    lit = cyc > 0.02 * cyc.max()
    rel = np.abs(ref - cyc)[lit] / cyc[lit]
    assert lit.mean() > 0.2
    assert np.median(rel) < RTOL / 2 and np.percentile(rel, 95) < 2 * RTOL, \
        (kind, float(np.median(rel)), float(np.percentile(rel, 95)))
