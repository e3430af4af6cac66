"""The reference hider's visibility against real Cycles, on emission-only scenes.

Every mesh gets its own Emission material, so each Cycles camera ray returns exactly the
colour of the surface it hits (or the world); the hider's image with the same colours
per shading sample must then converge to Cycles' image.  This checks the camera, the
pixel filter, motion blur and depth of field independently of shading.  Tolerances are
per scene (fine strands and defocus converge slower); on failure the images and the
heat map are written next to the test's tmp dir.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import blender_scenes
import bpy
from lightspeed.compiler.bake.hider import HiderOptions, run_hider
from lightspeed.compiler.bake.ifb import build_ifb, resolve
from lightspeed.compiler.blendfile import load_blend
from lightspeed.compiler.cycles import render_cycles
from lightspeed.compiler.imageio import read_image, write_image
from lightspeed.compiler.metrics import compare_images, heatmap, srgb_encode

# scene: (hider passes, Cycles spp, mean_8bit_pct bound, p99_8bit_pct bound).
# Measured when written (96x54): basic 0.042 / 0.78, motion_dof 0.115 / 1.57,
# fine_geometry 0.63 / 4.3 -- mostly the noise of both estimates; bounds are about 2x.
CASES = {
    "basic": (64, 256, 0.1, 1.6),
    "motion_dof": (144, 256, 0.25, 3.0),
    "fine_geometry": (144, 256, 1.2, 8.0),
}
RES = (96, 54)


def _emission_only(name: str, assets, path) -> None:
    scene = blender_scenes.build(name, str(assets))
    rng = np.random.default_rng(7)
    for ob in list(bpy.data.objects):
        if ob.type != "MESH":
            continue
        mat = bpy.data.materials.new("Emit_" + ob.name)
        nodes = mat.node_tree.nodes
        nodes.clear()
        emit = nodes.new("ShaderNodeEmission")
        out = nodes.new("ShaderNodeOutputMaterial")
        emit.inputs["Color"].default_value = (*rng.random(3), 1.0)
        emit.inputs["Strength"].default_value = 1.0
        mat.node_tree.links.new(emit.outputs[0], out.inputs["Surface"])
        if not ob.material_slots:
            ob.data.materials.append(mat)
        for slot in ob.material_slots:
            slot.link = "OBJECT"
            slot.material = mat
    scene.render.resolution_x, scene.render.resolution_y = RES
    scene.render.resolution_percentage = 100
    bpy.ops.wm.save_as_mainfile(filepath=str(path))


def _emission_color(snapshot, instance_name: str) -> np.ndarray:
    inst = snapshot.instance(instance_name)
    tree = snapshot.materials[inst.materials[0]].node_tree
    node = next(n for n in tree.nodes if n.type == "ShaderNodeEmission")
    return np.asarray(node.input("Color").default[:3], dtype=np.float64)


@pytest.mark.parametrize("name", sorted(CASES))
def test_hider_visibility_matches_cycles(name, tmp_path, gl_ctx) -> None:
    passes, cycles_spp, mean_tol, p99_tol = CASES[name]
    blend = tmp_path / f"{name}.blend"
    _emission_only(name, tmp_path / "assets", blend)
    with ThreadPoolExecutor(1) as pool:  # Cycles renders in a child process meanwhile
        job = pool.submit(render_cycles, str(blend), str(tmp_path / "cycles.exr"),
                          spp=cycles_spp)
        snap = load_blend(str(blend))
        vis = run_hider(gl_ctx, snap, HiderOptions(spp=passes))
        ifb = build_ifb(vis.width, vis.height, vis.entry_pixel, vis.entry_sample,
                        vis.entry_weight, vis.background_weight, len(vis.sample_triangle))
        table = np.array([_emission_color(snap, n) for n in vis.instances])
        img = resolve(ifb, table[vis.sample_instance][ifb.order],
                      np.asarray(snap.world.color))
        job.result()
    ref = read_image(str(tmp_path / "cycles.exr"))[..., :3]
    m = compare_images(img, ref)
    if not (m["mean_8bit_pct"] <= mean_tol and m["p99_8bit_pct"] <= p99_tol):
        write_image(str(tmp_path / "hider.png"), srgb_encode(img))
        write_image(str(tmp_path / "cycles.png"), srgb_encode(ref))
        write_image(str(tmp_path / "heat.png"), heatmap(img, ref, 5.0))
    print(name, {k: round(v, 4) for k, v in m.items() if isinstance(v, float)})
    assert m["finite"]
    assert m["mean_8bit_pct"] <= mean_tol, (m, tmp_path)
    assert m["p99_8bit_pct"] <= p99_tol, (m, tmp_path)
