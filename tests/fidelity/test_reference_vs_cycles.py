"""The in-house reference against Cycles on every test scene (DESIGN.md section 5).

For each scene of ``blender_scenes``: build and save it, render it with Cycles (direct
lighting, matched settings: ``compiler.cycles.render_cycles``) in a child process while
the scene is exported, baked and shaded here with the full reference
(``compiler.reference.render_reference``), then compare
the two images with the DESIGN.md metrics.  The saved scene and its export are the
session's (the ``bundled_scenes`` fixture): other files bake the same scenes.  Bounds
are per scene, about 1.3x what was measured when they were set (the measured values
are in the comments of ``CASES``); on failure the reference, the Cycles image and the
heat map (10 % = white) are written into the test's tmp directory.

Shadow rays are traced where a session on this GL device would trace them
(``runtime.tracers.tracer_for``): on llvmpipe by Embree on the CPU (the GLSL tracer took
about half of each scene's time here), on a hardware GPU by the GLSL tracer; Embree and
the GLSL tracer agree on >= 99.9 % of rays (``tests/compiler/test_embree_scenes.py``).

What the figures still contain (why some bounds are above the 0.5 % / 3 % bar):

* noise: Cycles' own at 2048 spp (basic at 96x54: about 0.15 % mean, 1.2 % p99; at
  64x36 p99 is the 23 worst pixels, in steps of 1/255 = 0.39 %) and the reference's:
  the hider's passes share one jitter across the image, so edges and texture steps are
  aliased alike along a whole row, and every shading sample uses the same light samples
  (the runtime's R2 sequence), so soft shadows and small highlights are banded rather
  than noisy -- 64 light samples instead of 16 take basic from 0.66 to 0.37 % and
  motion_dof from 0.59 to 0.38 % (mean);
* glossy reflections of the world: a uniform world is sampled uniformly over the sphere
  (light programs see only P), hopeless for sharp lobes (chrome, gold, the demo's vase);
* transparency: the inside of the tinted bubble.  Cycles shades a backfacing hit with
  N and Ng flipped toward the viewer, the geometry inputs keep the outward normals, so
  the bubble's back wall is dark where Cycles lights it through the front (a fix in
  ``bake/geometry.py`` measured 0.57 % / 1.96 % here);
* motion blur: shading happens at the shutter centre (motion_dof);
* subpixel strands (fine_geometry) and 44 lights with 8 samples each (many_lights).

Textures are shaded at rate 0 (one shading sample per hit): any larger rate filters them
across micro-polygons, which Cycles does not (textured at 96x54: 2.5 % mean at rate 1,
0.5 % at rate 0).  The whole file takes about 2-3 minutes on the 2-core machine.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import bpy  # noqa: F401 - this layer needs bpy (scenes are built in-process)
import pytest

import blender_scenes
from lightspeed.compiler.bake.baker import BakeOptions, bake, mesh_light_diagnostics
from lightspeed.compiler.blendfile import load_blend
from lightspeed.compiler.cycles import render_cycles
from lightspeed.compiler.imageio import read_image, write_image
from lightspeed.compiler.metrics import compare_images, heatmap, srgb_encode
from lightspeed.compiler.reference import render_reference
from lightspeed.runtime.tracers import tracer_for
from tests.support.scenes import BundledScenes

pytestmark = [pytest.mark.blender, pytest.mark.cycles]


@dataclass(frozen=True)
class Case:
    """How one scene is compared, and its bounds."""

    res: tuple[int, int]
    spp: int  # hider passes
    light_samples: int  # per light
    world_samples: int
    cycles_spp: int
    mean_pct: float  # bound on mean_8bit_pct
    p99_pct: float  # bound on p99_8bit_pct
    shading_rate: float = 0.0
    known: str = ""  # a known miss at the bounds: strict xfail, the figures and why


# Measured when set (mean / p99 8-bit %; the bounds are about 1.3x, p99 rounded up to
# whole 1/255 steps): basic 0.372 / 3.14, textured 0.456 / 3.14, transparency 0.914 /
# 10.2, motion_dof 0.384 / 3.14, many_lights 0.581 / 5.88, fine_geometry 0.785 / 3.92,
# demo 0.508 / 5.49, detail_textures 0.730 / 2.75, small_lights 1.63 / 43.1.  Textured's
# bumped tiles with Cycles' bump shadowing term (2026-12-21): 0.416 / 2.75 (0.445 / 3.14
# without it, the same run).
CASES: dict[str, Case] = {
    "basic": Case((64, 36), 32, 64, 64, 2048, 0.5, 4.1),
    "textured": Case((64, 36), 32, 64, 64, 2048, 0.6, 4.1),
    "transparency": Case((64, 36), 32, 8, 16, 2048, 1.2, 13.4),  # numpy shadows: few samples
    "motion_dof": Case((64, 36), 32, 64, 64, 2048, 0.5, 4.1),
    "many_lights": Case((64, 36), 16, 8, 64, 2048, 0.76, 7.7),
    "fine_geometry": Case((64, 36), 32, 16, 64, 2048, 1.05, 5.1),
    "demo": Case((64, 36), 32, 64, 64, 2048, 0.66, 7.2),
    "detail_textures": Case((64, 36), 32, 64, 64, 2048, 0.95, 3.6),
    # At the bar, not loosened to pass: a known miss.
    "small_lights": Case((64, 36), 32, 16, 64, 2048, 0.5, 3.0, known=(
        "measured 1.63 / 43.1: highlights of 2-5 cm lights in roughness 0.05-0.2 are "
        "subpixel at 64x36 (32 hider samples catch one or miss it), and Cycles at 2048 "
        "spp is not converged there (two 1024-spp seeds differ by 8.2 % p99 at 160x90)")),
}


#: Bundled scenes compared with Cycles by a file of their own (at 160x90, with the checks
#: their feature needs), so not rendered again here.
ELSEWHERE = {"subsurface": "tests/fidelity/test_subsurface_vs_cycles.py"}


def _cases() -> list:
    return [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=CASES[n].known))
            if n in CASES and CASES[n].known else n for n in blender_scenes.SCENES
            if n not in ELSEWHERE]


def measure(name: str, case: Case, workdir: Path, ctx, scenes: BundledScenes) -> dict:
    """Reference and Cycles images of scene ``name``, their metrics and timings.

    The .blend and its snapshot are the session's (``scenes``), saved and exported once
    for every file that bakes the bundled scenes; ``export`` times the snapshot's copy.
    """
    blend = scenes.blend(name)
    cycles_exr = workdir / "cycles.exr"
    t0 = time.perf_counter()
    with ThreadPoolExecutor(1) as pool:  # Cycles runs in a child process meanwhile
        job = pool.submit(render_cycles, str(blend), str(cycles_exr), spp=case.cycles_spp,
                          res=case.res)
        snap = scenes.snapshot(name)
        t1 = time.perf_counter()
        result = bake(snap, BakeOptions(spp=case.spp, shading_rate=case.shading_rate,
                                        resolution=case.res), ctx=ctx)
        t2 = time.perf_counter()
        stats: dict = {}
        tracer, _ = tracer_for(ctx, result)
        try:
            ref = render_reference(result, result.scene.lights, tracer,
                                   light_samples=case.light_samples,
                                   world_samples=case.world_samples, stats=stats)[..., :3]
        finally:
            tracer.release()
        t4 = time.perf_counter()
        t3 = t4 - stats["shading_s"]
        report = job.result()
    t5 = time.perf_counter()
    cycles = read_image(str(cycles_exr))[..., :3]
    return {"reference": ref, "cycles": cycles, "metrics": compare_images(ref, cycles),
            "diagnostics": result.diagnostics, "samples": len(result.sample_triangle),
            "times": {"export": t1 - t0, "bake": t2 - t1, "shadows": t3 - t2,
                      "shade": t4 - t3, "cycles_wait": t5 - t4,
                      "cycles": report["render_s"], "total": t5 - t0}}


def _write_failure(out: dict, where: Path) -> None:
    ref, cyc = out["reference"], out["cycles"]
    write_image(str(where / "reference.png"), srgb_encode(ref))
    write_image(str(where / "cycles.png"), srgb_encode(cyc))
    write_image(str(where / "heat.png"), heatmap(ref, cyc, 10.0))
    write_image(str(where / "reference.exr"), ref)


def test_every_scene_has_a_case() -> None:
    assert sorted([*CASES, *ELSEWHERE]) == sorted(blender_scenes.SCENES)
    assert not set(CASES) & set(ELSEWHERE)
    root = Path(__file__).resolve().parents[2]
    assert all((root / f).is_file() for f in ELSEWHERE.values())


@pytest.mark.parametrize("name", _cases())
def test_reference_matches_cycles(name: str, tmp_path: Path, gl_ctx,
                                  bundled_scenes: BundledScenes) -> None:
    case = CASES[name]
    out = measure(name, case, tmp_path, gl_ctx, bundled_scenes)
    m = out["metrics"]
    print(name, {k: round(v, 3) for k, v in m.items() if isinstance(v, float)},
          {k: round(v, 1) for k, v in out["times"].items()}, f"samples {out['samples']}")
    ok = m["finite"] and m["mean_8bit_pct"] <= case.mean_pct and m["p99_8bit_pct"] <= case.p99_pct
    if not ok:
        _write_failure(out, tmp_path)
    assert m["finite"], tmp_path
    assert m["mean_8bit_pct"] <= case.mean_pct, (name, m, f"images in {tmp_path}")
    assert m["p99_8bit_pct"] <= case.p99_pct, (name, m, f"images in {tmp_path}")
    # The scenes keep only what Lightspeed models: no emissive mesh lights the others.
    assert not [d for d in out["diagnostics"] if "mesh light not modelled" in d]


def test_mesh_light_diagnostic(tmp_path: Path) -> None:
    """An emitter visible to BSDF rays is named; the basic scene's cone is not one."""
    blend = tmp_path / "basic.blend"
    blender_scenes.save("basic", str(blend))
    cone = bpy.context.scene.objects["EmissiveCone"]
    assert not (cone.visible_diffuse or cone.visible_glossy or cone.visible_transmission)
    cone.visible_glossy = True
    lit = tmp_path / "lit.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(lit))
    from lightspeed.compiler.bake.baker import compile_scene_materials, used_materials

    for path, expected in ((blend, []), (lit, ["EmissiveCone"])):
        snap = load_blend(str(path))
        compiled, _ = compile_scene_materials(snap, used_materials(snap), ())
        diags = mesh_light_diagnostics(snap, compiled)
        assert [d.split("'")[1] for d in diags] == expected, diags
        assert all("mesh light not modelled" in d and "'Emissive'" in d and "glossy" in d
                   for d in diags)
