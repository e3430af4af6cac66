"""The translucency pass through the cache and a relighting session (issue #16).

A bake with a subsurface material stores the pass, generates its ``translucency`` graph
node and needs-report entry, and a session (GL and numpy) adds its light exactly as the
in-house reference does (``max_abs <= 1e-4`` of the image max); a scene without
subsurface pays nothing: no entry, no node, no timing, no pass run.
"""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import load_bake, write_bake
from lightspeed.compiler.bake.needs import absent
from lightspeed.compiler.bake.translucency import coarse_point_stride, point_subset
from lightspeed.compiler.reference.render import render_reference
from lightspeed.runtime.session import Session

from tests.compiler.test_translucency import SCALE, few_points, sss_scene  # noqa: F401
from tests.support.synthetic import scene as plain_scene

pytestmark = pytest.mark.gl

#: Preview vs reference (DESIGN.md section 5).
TOLERANCE = 1e-4
RES = (48, 32)


def _bake(gl_ctx, tmp_path, scene, name, dynamic=()):
    path = str(tmp_path / name)
    result = bake(scene, BakeOptions(spp=4, resolution=RES, dynamic=dynamic), ctx=gl_ctx)
    write_bake(result, path)
    return path, result, load_bake(path)


def test_a_scene_without_subsurface_pays_nothing(gl_ctx, tmp_path) -> None:
    path, result, back = _bake(gl_ctx, tmp_path, plain_scene(), "plain")
    report = back.manifest["needs"]["report"]
    assert result.translucency is None and back.translucency is None
    assert absent(report, "passes", "translucency")
    assert "translucency_s" not in result.timings
    assert not any(n["kind"] == "translucency" for n in back.graph["nodes"])
    assert not any(k.startswith("translucency_") for k in back.manifest["stats"])
    s = Session(path, backend="gl", ctx=gl_ctx)
    try:
        s.render(3)
        assert s._translucency is None
    finally:
        s.release()


def test_session_adds_the_pass_as_the_reference_does(gl_ctx, tmp_path, few_points) -> None:
    path, result, back = _bake(gl_ctx, tmp_path, sss_scene(), "sss")
    report = back.manifest["needs"]["report"]
    entry = report["passes"]["translucency"]
    assert entry["needed"] and entry["cost"]["points"] > 0 and entry["cost"]["lookups"] > 0
    assert "'Box'" in entry["why"]
    assert any(n["kind"] == "translucency" for n in back.graph["nodes"])
    assert back.translucency is not None
    assert np.array_equal(back.translucency.lookup_node, result.translucency.lookup_node)
    ref = render_reference(back, back.scene.lights)
    for backend in ("gl", "numpy"):
        s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
        try:
            img = s.render(3).image
            assert s._translucency.stats["translucency_passes"] > 0
            err = np.abs(img[..., :3] - ref[..., :3]).max()
            assert err <= TOLERANCE * ref[..., :3].max(), (backend, err)
            # The pass is light: a session without it is darker on the box.
            s.set_light("Key", energy=400.0)
            brighter = s.render(3).image
            assert brighter[..., :3].sum() > img[..., :3].sum()
        finally:
            s.release()


def test_a_scattering_edit_gathers_again_without_shading_the_points(gl_ctx, tmp_path,
                                                                     few_points) -> None:
    """Radius, Scale and Weight change the profile, not the irradiance: the session
    keeps each light's point irradiance and only gathers again, and the result is the
    reference's for the edited input."""
    path, result, back = _bake(gl_ctx, tmp_path, sss_scene(), "sss", dynamic=(SCALE,))
    for backend in ("gl", "numpy"):
        s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
        try:
            s.render(3)
            stats = s._translucency.stats
            shaded, reused = stats["translucency_points_shaded"], stats["translucency_reused"]
            assert shaded > 0
            s.set_material_input(SCALE, 0.2)
            img = s.render(3).image
            assert stats["translucency_points_shaded"] == shaded, backend
            assert stats["translucency_reused"] > reused, backend
            ref = render_reference(back, back.scene.lights, params={SCALE: 0.2})
            err = np.abs(img[..., :3] - ref[..., :3]).max()
            assert err <= TOLERANCE * ref[..., :3].max(), (backend, err)
            # A moved light after it: the kept irradiance and gathers of the old
            # position must not be served again (only the other lights' are).
            key = s.light("Key")
            s.set_light("Key", location=tuple(float(v) + 0.3 for v in key.location))
            for level in range(4):
                img = s.render(level).image
            lights = [s.light(lt.name) for lt in back.scene.lights]
            ref = render_reference(back, lights, params={SCALE: 0.2})
            err = np.abs(img[..., :3] - ref[..., :3]).max()
            assert err <= TOLERANCE * ref[..., :3].max(), (backend, "moved", err)
        finally:
            s.release()


def test_coarse_levels_shade_a_subset_of_the_points(gl_ctx, tmp_path, few_points) -> None:
    """A coarse level shades one point per ``coarse_point_stride`` (each stands for a
    patch of one instance), the full level every point; the coarse irradiance is the
    full one at the patch's middle point, and the gathered light stays close."""
    path, result, back = _bake(gl_ctx, tmp_path, sss_scene(), "sss")
    tr = back.translucency
    s = Session(path, backend="numpy")
    try:
        st = s._translucency
        s.render(0)
        coarse = st.stats["translucency_points_shaded"]
        stride = coarse_point_stride(0)
        runs = len(np.unique(tr.point_instance))
        n_lights = len(back.scene.lights) + 1  # and the world
        assert stride > 1
        assert 0 < coarse <= n_lights * (tr.points // stride + 2 * runs), (coarse, tr.points)
        subset, owner = point_subset(tr, stride)
        assert np.array_equal(tr.point_instance[subset][owner], tr.point_instance)
        assert np.all(np.abs(subset[owner] - np.arange(tr.points)) < stride)
        s.render(3)
        assert st.stats["translucency_points_shaded"] > coarse + tr.points
    finally:
        s.release()


def test_the_pass_uses_the_session_s_light_linking_and_cast_flags(gl_ctx, few_points) -> None:
    """The session hands its own lights to the pass (as the reference is given the
    edited lights): their linking and cast flags apply, and they key the kept
    irradiance, so an edit of them is not served from before."""
    import dataclasses

    from lightspeed.compiler.bake import shade
    from lightspeed.compiler.bake.translucency import point_irradiance
    from lightspeed.compiler.scene import LinkSet
    from lightspeed.runtime.translucency import SessionTranslucency

    result = bake(sss_scene(), BakeOptions(spp=4, resolution=RES), ctx=gl_ctx)
    tr = result.translucency
    key = next(lt for lt in result.scene.lights if lt.name == "Key")
    li = next(i for i in shade.scene_lights(result.scene) if i.name == "Key")
    lit = point_irradiance(result, tr, [li])[0]
    unlinked = dataclasses.replace(key, receivers=LinkSet("c", exclude=["Box"]))
    dark = point_irradiance(result, tr, [li], light_objects={"Key": unlinked})[0]
    assert lit.max() > 0 and dark.max() == 0.0
    no_shadow = dataclasses.replace(key, cast_shadow=False)
    k = SessionTranslucency._light_key
    assert k(li, {"Key": key}) != k(li, {"Key": no_shadow}) != k(li, {"Key": unlinked})


def test_the_points_shadows_are_traced_as_the_surfaces_are(gl_ctx, tmp_path,
                                                            few_points) -> None:
    """A GL session traces the irradiance points' shadow rays as it traces the surfaces'
    (rays made by the GLSL light function, then its shadow device), and they are the
    numpy definition's rays: the same irradiance, at every light and a coarse subset."""
    from lightspeed.compiler.bake.translucency import irradiance_geometry, point_irradiance

    path, result, back = _bake(gl_ctx, tmp_path, sss_scene(), "sss")
    s = Session(path, backend="gl", ctx=gl_ctx)
    try:
        s.render(0)
        called = []

        def traced(*args):
            called.append(args[0].name)
            return s._point_visibility(*args)

        tr = s.bake.translucency
        geo = irradiance_geometry(s.bake, tr)
        lights = [st.instance for st in s._lights.values()]
        objs = {n: st.light for n, st in s._lights.items()}
        for subset in (None, point_subset(tr, coarse_point_stride(0))[0]):
            want = point_irradiance(s.bake, tr, lights, s._shadow_ctx, subset, geo, objs)
            got = point_irradiance(s.bake, tr, lights, s._shadow_ctx, subset, geo, objs,
                                   visibility=traced)
            for li, a, b in zip(lights, want, got):
                assert np.abs(a - b).max() <= 1e-6 * max(np.abs(a).max(), 1e-12), li.name
        assert sorted(set(called)) == sorted(li.name for li in lights)
        # The session's pass goes through the same tracer.
        s.set_light("Key", location=tuple(np.add(s.light("Key").location, (0.1, 0.0, 0.0))))
        before = s._translucency.stats["translucency_points_shaded"]
        real = Session._point_visibility
        seen = []
        try:
            Session._point_visibility = lambda self, *a: seen.append(a[0].name) or real(self, *a)
            s.render(0)
        finally:
            Session._point_visibility = real
        assert "Key" in seen and s._translucency.stats["translucency_points_shaded"] > before
    finally:
        s.release()


def test_scattering_edits_reuse_the_accumulation_and_split_inputs(gl_ctx, tmp_path,
                                                                  few_points) -> None:
    """A scattering edit leaves the irradiance as it was: the GL twin keeps the node
    values of each light set and level and gathers from them, and the inputs'
    static part is evaluated once per sample (``ScatteringInputs``); every level
    equals a session that made its node values and inputs afresh (to rounding: the
    light cache sums the lights in another order there), and the inputs
    equal ``sample_parameters``, the definition."""
    from lightspeed.compiler.bake.translucency import sample_parameters
    from lightspeed.runtime.translucency import ScatteringInputs

    path, result, back = _bake(gl_ctx, tmp_path, sss_scene(), "sss", dynamic=(SCALE,))
    tr = back.translucency
    inputs = ScatteringInputs(back, tr)
    assert SCALE in inputs.read
    rows = np.arange(0, len(tr.samples), 3)
    for scale in (0.2, 0.05):
        got, want = inputs.evaluate({SCALE: scale}, rows), sample_parameters(
            back, tr.programs, {SCALE: scale}, rows=rows)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    s = Session(path, backend="gl", ctx=gl_ctx)
    try:
        for level in range(4):
            s.render(level)
        gl = s._translucency._gl
        strides = len({coarse_point_stride(level) for level in range(4)})
        for k, scale in enumerate((0.2, 0.1, 0.15)):
            reused = gl.stats["accumulations_reused"]
            s.set_material_input(SCALE, scale)
            images = [s.render(level).image for level in range(4)]
            if k:  # the first edit accumulated the re-summed light set once per stride
                assert gl.stats["accumulations_reused"] >= reused + strides, gl.stats
            fresh = Session(path, backend="gl", ctx=gl_ctx)
            try:
                fresh.set_material_input(SCALE, scale)
                for level in range(4):  # the light cache sums in another order there
                    other = fresh.render(level).image
                    err = np.abs(images[level] - other).max()
                    assert err <= 1e-6 * np.abs(other).max(), (level, err)
            finally:
                fresh.release()
    finally:
        s.release()


def test_coarse_levels_weigh_fewer_rings_until_a_full_level_has_exact_weights(
        gl_ctx, tmp_path, few_points, monkeypatch) -> None:
    """After a scattering edit, levels 0 and 1 evaluate ``COARSE_DISK_RINGS`` rings of
    each disk weight (the profile is most of their cost); once a full level has
    gathered a row its exact weights serve every level, until the inputs change again.
    GL and numpy follow the same rule, to the usual 1e-4 of the image max."""
    from lightspeed.compiler.bake.translucency import COARSE_DISK_RINGS
    from lightspeed.runtime import translucency as rt

    rings_asked: list = []
    gl_colors = rt.GLTranslucency.colors

    def spy(self, *args, **kwargs):
        rings_asked.append(kwargs.get("rings"))
        return gl_colors(self, *args, **kwargs)

    monkeypatch.setattr(rt.GLTranslucency, "colors", spy)
    path, result, back = _bake(gl_ctx, tmp_path, sss_scene(), "sss", dynamic=(SCALE,))
    images: dict = {}
    for backend in ("gl", "numpy"):
        s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
        try:
            for level in range(4):
                s.render(level)
            s.set_material_input(SCALE, 0.2)
            rings_asked.clear()
            coarse = s.render(0).image
            if backend == "gl":
                assert rings_asked and set(rings_asked) == {COARSE_DISK_RINGS}, rings_asked
            assert not s._translucency._exact.any()
            s.render(3)
            assert s._translucency._exact.any()
            key = s.light("Key")
            s.set_light("Key", location=tuple(float(v) + 0.2 for v in key.location))
            rings_asked.clear()
            exact = s.render(0).image
            if backend == "gl":
                assert rings_asked and set(rings_asked) == {None}, rings_asked
            images[backend] = (coarse, exact)
        finally:
            s.release()
    for k in range(2):
        gl, ref = images["gl"][k][..., :3], images["numpy"][k][..., :3]
        assert np.abs(gl - ref).max() <= TOLERANCE * ref.max(), k
