"""Content-adaptive dicing through the baker (issue #14): the materials' static values.

The synthetic floor carries a 4 x 4 ``Closest`` checker image, the box a plain colour:
the default bake refines the floor's texel edges and not the box's flat faces, reports
the shares per material in the stats and the needs report, and a tolerance of 0 is the
fixed shading rate (nothing refined, nothing reported as done).  A box resting on the
floor gets its contact band and its shadow's edges refined; a floor alone does not.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.needs import scene_report
from lightspeed.compiler.scene import Image

from tests.support.synthetic import scene as synthetic_scene

RES = (64, 36)


def _checker_scene():
    px = np.ones((4, 4, 4), np.float32)
    y, x = np.mgrid[0:4, 0:4]
    px[..., :3] = np.where(((x + y) % 2 == 0)[..., None], 0.85, 0.08)
    scene = synthetic_scene(image=Image("Checker", source="GENERATED", colorspace="Non-Color",
                                        size=(4, 4), pixels=px))
    tex = next(n for n in scene.materials["Floor"].node_tree.nodes if n.name == "Tex")
    tex.settings["interpolation"] = "Closest"
    return scene


@pytest.fixture(scope="module")
def bakes(gl_ctx):
    scene = _checker_scene()
    return {tol: bake(scene, BakeOptions(resolution=RES, spp=4, detail_tolerance=tol),
                      ctx=gl_ctx) for tol in (BakeOptions().detail_tolerance, 0.0)}


def test_texel_edges_are_refined_and_flat_faces_are_not(bakes) -> None:
    st = bakes[BakeOptions().detail_tolerance].stats()
    floor, box = st["detail"]["materials"]["Floor"], st["detail"]["materials"]["Box"]
    assert 0.02 < floor["refined_static"] < 0.5  # along the texel edges only
    assert box["refined_static"] == 0.0
    fixed = bakes[0.0].stats()
    assert "detail" not in fixed
    # Coalescing keeps the cost at the floor rate: texel steps reuse their corners (and
    # a corner only a refined hit would have interpolated may go unused).
    assert st["shading_samples_kept"] < 1.2 * fixed["shading_samples_kept"]


def test_the_needs_report_says_what_was_refined(bakes) -> None:
    on = scene_report(bakes[BakeOptions().detail_tolerance])["passes"]["detail_refinement"]
    assert on["needed"] and "'Floor'" in on["why"] and on["cost"]["hits_refined"] > 0
    off = scene_report(bakes[0.0])["passes"]["detail_refinement"]
    assert not off["needed"] and off["cost"] == {} and "fixed shading rate" in off["why"]


def test_info_prints_the_shares_per_material(bakes, tmp_path, capsys) -> None:
    import argparse

    from lightspeed.cli.info import cmd_info
    from lightspeed.compiler.bake.cache_io import write_bake

    write_bake(bakes[BakeOptions().detail_tolerance], str(tmp_path / "cache"))
    cmd_info(argparse.Namespace(cache=str(tmp_path / "cache"), json=False))
    out = capsys.readouterr().out
    floor = next(line for line in out.splitlines() if line.strip().startswith("Floor"))
    assert "% static" in floor and "micro-polygons" in floor
    assert "detail tolerance 0.1" in out and "detail_refinement" in out


def _block_scene(block: bool):
    """The synthetic floor (grey) under the camera, with a plain box resting on it."""
    from lightspeed.compiler.scene import Instance

    from tests.support.stresslib import box_mesh, translation

    scene = synthetic_scene()
    scene.instances = [i for i in scene.instances if i.name == "Floor"]
    if block:
        scene.meshes["block"] = box_mesh("block")
        scene.instances.append(Instance("Block", "Block", "block", 2,
                                        matrix_world=translation(0.0, 0.0, 0.4, 0.4),
                                        materials=["Box"]))
    return scene


@pytest.mark.parametrize("block", [True, False])
def test_contact_bands_are_refined_and_a_lone_floor_is_not(gl_ctx, block: bool) -> None:
    """A box resting on a floor: the floor around its foot and its sides just above the
    floor are refined for contact (a shadow there is narrower than a micro-polygon),
    the edges of its shadow for light (with ``light_edges``); the rest of the floor and
    a floor alone are not."""
    opts = BakeOptions(resolution=RES, spp=4, light_edges=True)
    st = bake(_block_scene(block), opts, ctx=gl_ctx).stats()
    fixed = bake(_block_scene(block), replace(opts, detail_tolerance=0.0), ctx=gl_ctx).stats()
    # Off by default: no light reason at all.
    off = bake(_block_scene(block), replace(opts, light_edges=False), ctx=gl_ctx).stats()
    assert off["detail"]["refined"]["light"] == 0
    detail = st["detail"]
    floor = detail["materials"]["Floor"]
    assert detail["probe_rays"] > 0  # the probe ran
    if not block:
        # Nor for light: the key's falloff and the sun are smooth on a bare floor.
        assert detail["refined"]["contact"] == 0 and detail["refined"]["light"] == 0
        assert st["shading_samples_kept"] == fixed["shading_samples_kept"]
        return
    box = detail["materials"]["Box"]
    # A band around the foot only (measured: 6.5 % of the floor's, 15 % of the box's
    # micro-polygons; 3386 samples, 2997 at the fixed rate).
    assert 0.0 < floor["refined_contact"] < 0.15
    assert 0.0 < box["refined_contact"] < 0.4
    # The box's shadow edges beyond the contact band, for the light criterion
    # (measured: 1.0 % of the floor's micro-polygons).
    assert 0.0 < floor["refined_light"] < 0.05
    assert st["shading_samples_kept"] > fixed["shading_samples_kept"]
