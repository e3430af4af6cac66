"""compiler.blackbody against Cycles: the Blackbody node, and a light with use_temperature.

The node: Cycles renders ShaderNodeBlackbody over per-pixel temperatures (see
tests/support/cycles_harness.py: exact float32 inputs from face attributes, the node's
output from the Combined pass), across every segment of the fit, its breakpoints and both
constant ends.  Our scalar function (float64) and the library op's numpy definition
(float32, what the IR runs) must match Cycles to rtol 1e-5 + atol 1e-6: Cycles evaluates
the same fit in float32 (with fused multiply-adds), so the differences are rounding.

The light: a white diffuse plane under a sun of strength 1 with use_temperature, seen
straight down with no bounces, one sample: the sun is a delta light, so each pixel is
exactly temperature_color / pi.  Compared with blackbody_rgb(T) / pi to rtol 1e-5.
"""

from __future__ import annotations

import math
import os
import tempfile

import bpy  # noqa: F401  (CI must have bpy: this file never skips)
import numpy as np
import OpenImageIO as oiio
import pytest

from lightspeed.compiler.blackbody import blackbody_rgb
from lightspeed.compiler.nodelib import LIBRARY, load_all
from tests.support.cycles_harness import render_values, reset_scene

load_all()

pytestmark = [pytest.mark.blender, pytest.mark.cycles]

RTOL, ATOL = 1e-5, 1e-6
NAMED_K = (700.0, 1000.0, 1500.0, 2500.0, 4000.0, 6500.0, 10000.0, 15000.0)
# The fit's breakpoints and ends, each with its neighbours one float32 step away.
EDGES_K = (800.0, 965.0, 1167.0, 1449.0, 1902.0, 3315.0, 6365.0, 12000.0)


def _temperatures() -> np.ndarray:
    edges = np.array(EDGES_K, dtype=np.float32)
    around = np.concatenate([np.nextafter(edges, np.float32(0)), edges,
                             np.nextafter(edges, np.float32(np.inf))])
    sweep = np.geomspace(300.0, 30000.0, 160).astype(np.float32)
    odd = np.float32([0.0, -100.0, 1.0, 1e6])
    return np.concatenate([np.float32(NAMED_K), around, sweep, odd])


def test_blackbody_node_matches_cycles() -> None:
    temps = _temperatures()
    got = render_values({"T": temps}, [lambda g: g.out(g.node(
        "ShaderNodeBlackbody", {"Temperature": g.inp("T")}))])[0].astype(np.float64)
    scalar = np.array([blackbody_rgb(float(t)) for t in temps])
    (op,) = LIBRARY["blackbody"].numpy(temps)
    for name, ours in (("blackbody_rgb", scalar), ("nodelib blackbody", op)):
        err = np.abs(ours - got)
        bad = np.argwhere(err > ATOL + RTOL * np.abs(got))
        assert bad.size == 0, (
            f"{name}: {len(bad)} values beyond rtol={RTOL} atol={ATOL}; first at "
            f"{temps[bad[0][0]]} K: cycles {got[bad[0][0]]} ours {ours[bad[0][0]]}")
    # The named temperatures are where users look: say what Cycles gave.
    warm, white, hot = (got[NAMED_K.index(k)] for k in (1500.0, 6500.0, 15000.0))
    assert warm[0] > warm[1] > warm[2] >= 0.0
    assert hot[2] > hot[1] > hot[0]
    assert not np.allclose(white, 1.0, atol=0.01)  # no normalisation to white at 6500 K


def _render_sun_on_plane(kelvin: float) -> np.ndarray:
    """Mean RGB of a white diffuse plane lit by a unit sun at ``kelvin`` (Cycles)."""
    sc = reset_scene()
    sc.render.resolution_x = sc.render.resolution_y = 4
    sc.world = None  # no world light: the sun alone

    mesh = bpy.data.meshes.new("plane")
    mesh.from_pydata([(-2, -2, 0), (2, -2, 0), (2, 2, 0), (-2, 2, 0)], [], [(0, 1, 2, 3)])
    mat = bpy.data.materials.new("white")
    tree = mat.node_tree
    for nd in list(tree.nodes):
        tree.nodes.remove(nd)
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(diffuse.outputs[0], out.inputs["Surface"])
    mesh.materials.append(mat)
    sc.collection.objects.link(bpy.data.objects.new("plane", mesh))

    sun = bpy.data.lights.new("sun", "SUN")
    sun.energy = 1.0
    sun.angle = 0.0
    sun.color = (1.0, 1.0, 1.0)
    sun.use_temperature = True
    sun.temperature = kelvin
    sc.collection.objects.link(bpy.data.objects.new("sun", sun))  # points down -z

    cam = bpy.data.cameras.new("cam")
    cam.type = "ORTHO"
    cam.ortho_scale = 1.0
    cam_obj = bpy.data.objects.new("cam", cam)
    cam_obj.location = (0.0, 0.0, 5.0)
    sc.collection.objects.link(cam_obj)
    sc.camera = cam_obj

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "sun.exr")
        sc.render.filepath = path
        bpy.ops.render.render(write_still=True)
        img = oiio.ImageInput.open(path)
        assert img is not None, oiio.geterror()
        px = np.asarray(img.read_image(0, 0, 0, 3, "float"), dtype=np.float64)
        img.close()
    return px.reshape(-1, 3)


@pytest.mark.parametrize("kelvin", [1500.0, 4000.0, 10000.0])
def test_light_temperature_matches_cycles(kelvin: float) -> None:
    px = _render_sun_on_plane(kelvin)
    assert np.ptp(px, axis=0).max() <= 1e-6, "a delta sun on a flat plane is uniform"
    want = np.array(blackbody_rgb(kelvin)) / math.pi
    np.testing.assert_allclose(px.mean(axis=0), want, rtol=RTOL, atol=ATOL)
