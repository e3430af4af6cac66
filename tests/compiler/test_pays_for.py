"""What the scene pays for: a scene that lacks a feature bakes and relights without it.

For scenes with no shadows, opaque materials only, nothing moving and one material,
the needs report (``compiler.bake.needs``, stored in the manifest and printed by
``lightspeed info``) marks the pass, channels, shader variants or samples as not needed
with no cost, and the work itself is absent: no timing for it in the bake, no shadow
pass in a session, no light code or kernel for what is not there.  The same scene with
the feature shows the entry as needed and its cost.
"""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout

import numpy as np
import pytest

from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import load_bake, write_bake
from lightspeed.compiler.bake.needs import SECTIONS, absent
from lightspeed.compiler.bake.sampling import pass_samples, plan_for
from lightspeed.compiler.scene import Light
from lightspeed.runtime.session import Session

from tests.support.synthetic import scene as _scene


def _baked(gl_ctx, tmp_path, scene, name: str = "cache", **opts):
    path = str(tmp_path / name)
    result = bake(scene, BakeOptions(spp=4, **opts), ctx=gl_ctx)
    write_bake(result, path)
    back = load_bake(path)
    return path, result, back.manifest["needs"]["report"], back


def _no_shadows():
    s = _scene()
    for lt in s.lights:
        lt.cast_shadow = False
    return s  # synthetic scenes have no world: black, so no world light either


def _run_levels(path: str, backend: str, gl_ctx) -> dict:
    s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
    try:
        for level in range(4):
            s.render(level)
        s.set_light("Key", location=(0.5, -0.5, 2.5))  # a move: shadows would be traced
        s.render(3)
        return dict(s.stats)
    finally:
        s.release()


def test_a_scene_without_shadows_traces_none(gl_ctx, tmp_path) -> None:
    path, result, report, back = _baked(gl_ctx, tmp_path, _no_shadows())
    assert absent(report, "passes", "shadow_geometry")
    assert all(absent(report, "passes", f"shadow:{lt.name}") for lt in result.scene.lights)
    assert absent(report, "passes", "shadow:World") and absent(report, "passes", "world_light")
    assert not any(n["kind"] in ("shadow", "shadow_geometry") for n in back.graph["nodes"])
    for backend in ("numpy", "gl"):
        stats = _run_levels(path, backend, gl_ctx)
        assert stats["shadow_passes"] == 0 and "shadow_s" not in stats, (backend, stats)
    # The same scene with shadows: the passes and their cost are there.
    spath, sresult, sreport, sback = _baked(gl_ctx, tmp_path, _scene(), "shadowed")
    assert sreport["passes"]["shadow_geometry"]["needed"]
    assert sreport["passes"]["shadow_geometry"]["cost"]["triangles"] > 0
    # every sample of Key's 16 over its radius (the adaptive rule traces fewer)
    assert sreport["passes"]["shadow:Key"]["cost"]["rays"] == 16 * len(sresult.sample_triangle)
    for backend in ("numpy", "gl"):
        stats = _run_levels(spath, backend, gl_ctx)
        assert stats["shadow_passes"] > 0 and stats["shadow_s"] > 0, (backend, stats)


def test_an_opaque_scene_peels_and_evaluates_no_opacity(gl_ctx, tmp_path) -> None:
    _, opaque, report, _ = _baked(gl_ctx, tmp_path, _scene())
    assert opaque.visibility_stats["layers"] == 1
    assert "opacity_s" not in opaque.timings
    assert absent(report, "passes", "transparency_layers")
    assert absent(report, "passes", "opacity_evaluation")
    assert absent(report, "passes", "colored_ifb_weights")
    _, glass, greport, _ = _baked(gl_ctx, tmp_path, _scene(alpha=0.4), "glass")
    assert glass.visibility_stats["layers"] >= 2
    assert glass.timings["opacity_s"] > 0
    assert greport["passes"]["transparency_layers"]["cost"]["layers"] >= 2
    assert greport["passes"]["opacity_evaluation"]["cost"]["opacity_s"] > 0
    assert "'Box'" in greport["passes"]["opacity_evaluation"]["why"]


def _moving():
    s = _scene()
    s.render.use_motion_blur = True
    box = s.instance("Box")
    m1 = np.array(box.matrix_world)
    m1[0, 3] += 0.3
    box.motion_times = np.array([-0.5, 0.5])
    box.motion_matrices = np.stack([box.matrix_world, m1])
    return s


def test_a_static_pinhole_scene_samples_no_time_and_no_lens(gl_ctx, tmp_path) -> None:
    scene = _scene()
    scene.render.use_motion_blur = True  # on, but nothing moves: still no time samples
    passes = pass_samples(scene, plan_for(scene, 8))
    assert all(p.time == 0.0 and p.lens == (0.0, 0.0) for p in passes)
    _, static, report, _ = _baked(gl_ctx, tmp_path, scene)
    for section, name in (("passes", "time_samples"), ("passes", "lens_samples"),
                          ("sample_sets", "time"), ("sample_sets", "lens")):
        assert absent(report, section, name), (section, name, report[section][name])
    assert "nothing moves" in report["passes"]["time_samples"]["why"]
    moving = _moving()
    moving.camera.dof.use = True
    moving.camera.dof.focus_distance = 5.0
    _, _, mreport, _ = _baked(gl_ctx, tmp_path, moving, "moving")
    assert mreport["passes"]["time_samples"]["cost"]["moving_instances"] == 1
    assert mreport["sample_sets"]["time"]["cost"]["strata"] == 4
    assert mreport["passes"]["lens_samples"]["needed"]
    assert mreport["sample_sets"]["lens"]["needed"]


def test_one_material_and_one_light_type_generate_one_of_each(gl_ctx, tmp_path) -> None:
    scene = _no_shadows()
    scene.instance("Box").materials = ["Floor"]
    del scene.materials["Box"]
    scene.lights = [lt for lt in scene.lights if lt.type == "POINT"]
    path, result, report, back = _baked(gl_ctx, tmp_path, scene)
    assert [m.name for m in result.materials] == ["Floor"]
    assert [k for k in report["channels"] if k.startswith("material:")] == ["material:Floor"]
    kernels = [k for k, e in report["shader_variants"].items() if k.startswith("kernel:")]
    assert kernels == ["kernel:Floor"]
    lights = {k: e["needed"] for k, e in report["shader_variants"].items()
              if k.startswith("light:")}
    assert lights == {"light:POINT": True, "light:SPOT": False, "light:AREA": False,
                      "light:SUN": False, "light:WORLD": False}
    # What is stored follows: one material program, the point light's code only.
    assert sorted(back.shaders) == ["light_point", "material0"]
    assert absent(report, "sample_sets", "light:World")
    # A second point light adds no variant; an area light adds its code and samples.
    two = _no_shadows()
    m = np.eye(4)
    m[:3, 3] = (0.0, 0.0, 3.0)
    two.lights.append(Light("Panel", type="AREA", energy=50.0, size=0.5, matrix_world=m))
    _, _, treport, tback = _baked(gl_ctx, tmp_path, two, "two")
    assert treport["shader_variants"]["light:AREA"]["needed"]
    assert "light_area" in tback.shaders
    assert treport["sample_sets"]["light:Panel"]["cost"]["samples"] == 16
    # Key has a radius: 16 samples (its highlights' shape), shadows or not; a point
    # without one is exact with one sample
    assert treport["sample_sets"]["light:Key"]["cost"]["samples"] == 16
    hard = _no_shadows()
    hard.lights[0].radius = 0.0
    _, _, hreport, _ = _baked(gl_ctx, tmp_path, hard, "hard")
    assert absent(hreport, "sample_sets", "light:Key")


def test_the_report_is_complete_and_info_prints_it(gl_ctx, tmp_path) -> None:
    from lightspeed.cli.main import main

    path, result, report, _ = _baked(gl_ctx, tmp_path, _scene(alpha=0.5))
    for section in SECTIONS:
        assert report[section], section
        for name, e in report[section].items():
            assert set(e) >= {"needed", "why", "cost"} and e["why"], (section, name)
            assert e["needed"] or not e["cost"], (section, name)  # no cost for no work
    for m in result.materials:
        chans = report["channels"][f"material:{m.name}"]["channels"]
        assert {n for n, c in chans.items() if c["needed"]} == set(m.layout.names)
    out = io.StringIO()
    with redirect_stdout(out):
        assert main(["info", path]) == 0
    text = out.getvalue()
    assert "what the scene pays for" in text and "shadow_geometry" in text
    assert "opacity_evaluation" in text and "[sample_sets]" in text
    out = io.StringIO()
    with redirect_stdout(out):
        assert main(["info", path, "--json"]) == 0
    doc = json.loads(out.getvalue())
    assert doc["needs"]["report"]["passes"]["opacity_evaluation"]["needed"]
    assert doc["needs"]["shadow_passes"] == ["Key", "Sun"]  # the existing keys stay


@pytest.mark.parametrize("half", [False, True])
def test_channel_storage_is_reported(gl_ctx, tmp_path, half) -> None:
    _, result, report, _ = _baked(gl_ctx, tmp_path, _scene(), half_channels=half)
    e = report["channels"]["half_storage"]
    assert e["needed"] == half
    for m in result.materials:
        cost = report["channels"][f"material:{m.name}"]["cost"]
        # Half storage is per channel: points and directions stay float32.
        assert cost["dtype"] == (m.storage.kind(m.layout) if half else "float32")
        assert cost["bytes"] == m.storage.nbytes(m.layout, m.count)
        for cname, ch in report["channels"][f"material:{m.name}"]["channels"].items():
            if ch["needed"]:
                assert ch["cost"]["dtype"] == m.storage.dtype(cname)
        if half:
            assert m.storage.dtype("geom.P") == "float32"
