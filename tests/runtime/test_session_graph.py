"""The session runs its cache's computation graph: an edit runs only what it reaches."""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import write_bake
from lightspeed.compiler.scene import Link, LinkSet, Material, Node, NodeTree, Socket
from lightspeed.runtime import session as session_mod
from lightspeed.runtime.session import Session

from tests.support.synthetic import scene as _scene, scene_with_panel

ROUGH = "Box.Principled BSDF.Roughness"


def _hard_sun_scene():
    """The synthetic scene with its sun made hard (angle 0, one light sample), Key soft.

    A frozen light's coarse levels keep the shadows they were shaded with, and a soft
    light's coarse levels shaded before its full trace use its first samples only: the
    tests below compare every level with a fresh session's, which only agree level by
    level where the lights they do not edit look the same traced coarse or in full.
    """
    sc = _scene()
    sc.lights[1].angle = 0.0
    return sc


@pytest.fixture(scope="module")
def cache(tmp_path_factory, gl_ctx):
    path = str(tmp_path_factory.mktemp("graph") / "cache")
    sc = _hard_sun_scene()
    sc.lights[1].receivers = LinkSet("SunOnly", include=["Box"])  # the sun lights the box only
    write_bake(bake(sc, BakeOptions(spp=4, dynamic=(ROUGH,)), ctx=gl_ctx), path)
    return path


def _close(a: np.ndarray, b: np.ndarray, rtol: float = 1e-5) -> None:
    assert np.abs(a - b).max() <= rtol * max(np.abs(b).max(), 1e-12)


def _levels(s: Session) -> list[np.ndarray]:
    return [s.render(lv).image for lv in range(4)]


def _fresh_levels(cache: str, backend: str, ctx, props: dict,
                  inputs: dict | None = None) -> list[np.ndarray]:
    """Every level of a new session with only Key's ``props`` and ``inputs`` set, its
    full level rendered first: the edited sessions have traced every light sample
    before their edit, and a coarse level shades with what is traced (Key's 16 samples
    over its radius: a coarse level before the full trace uses its prefix)."""
    fresh = Session(cache, backend=backend, ctx=ctx)
    try:
        fresh.set_light("Key", **props)
        for name, value in (inputs or {}).items():
            fresh.set_material_input(name, value)
        fresh.render(3)
        return _levels(fresh)
    finally:
        fresh.release()


def test_the_cache_graph_has_what_the_scene_needs(cache, gl_ctx) -> None:
    s = Session(cache, backend="gl", ctx=gl_ctx)
    try:
        d = s.graph.desc
        assert d.successors("light:Sun") == ["shadow:Sun", "shade:Box"]  # linked to the box
        assert set(d.successors("light:Key")) == {"shadow:Key", "shade:Floor", "shade:Box"}
        assert d.get("material:Box") is not None and d.get("material:Floor") is None
    finally:
        s.release()


def test_colour_edit_runs_no_shadow_pass_and_one_material_edit_one_slice(cache, gl_ctx) -> None:
    s = Session(cache, backend="gl", ctx=gl_ctx)
    try:
        s.render(3)
        s.set_light("Key", energy=300.0)
        s.render(3)
        passes = s.stats["shadow_passes"]
        s.set_light("Key", color=(1.0, 0.5, 0.2))
        s.render(3)
        trail = s.graph.trail
        assert s.stats["shadow_passes"] == passes and not any(t.startswith("shadow") for t in trail)
        s.set_light("Key", location=(0.5, -1.0, 2.5))
        s.render(3)
        # Key's first samples, then the rest where they disagree (the adaptive rule)
        assert s.stats["shadow_passes"] == passes + 2 and "shadow:Key" in s.graph.trail
        assert "shadow:Sun" not in s.graph.trail
        s.set_light("Sun", energy=2.5)  # Sun unfrozen, Key into the light cache
        s.render(3)
        assert not any(t.startswith("shadow") for t in s.graph.trail)
        s.set_light("Sun", energy=3.0)  # reaches only the box: the floor is not shaded
        s.render(3)
        assert "shade:Floor" not in s.graph.trail and "shade:Box" in s.graph.trail
        s.set_material_input(ROUGH, 0.8)
        s.render(3)
        assert "material:Box" in s.graph.trail and "light:Key" not in s.graph.trail
        again = s.render(3)
        assert again.timings["nodes_run"] == 0.0
        fresh = Session(cache, backend="gl", ctx=gl_ctx)
        try:
            fresh.set_light("Key", energy=300.0, color=(1.0, 0.5, 0.2), location=(0.5, -1.0, 2.5))
            fresh.set_light("Sun", energy=3.0)
            fresh.set_material_input(ROUGH, 0.8)
            _close(again.image, fresh.render(3).image)
        finally:
            fresh.release()
    finally:
        s.release()


def test_material_edit_with_the_cache_built_patches_it_exactly(cache, gl_ctx) -> None:
    s = Session(cache, backend="numpy")
    try:
        for lv in range(4):
            s.render(lv)
        s.set_light("Key", energy=123.0)  # Key unfrozen; Sun in the cache
        for value in (0.05, 0.9, 0.4):
            s.set_material_input(ROUGH, value)
            for lv in range(4):
                img = s.render(lv).image
        ref = _fresh_levels(cache, "numpy", None, {"energy": 123.0}, {ROUGH: 0.4})
        for lv in range(4):
            _close(img if lv == 3 else s.render(lv).image, ref[lv])
    finally:
        s.release()


def test_refinement_scheduler_restarts_on_each_edit(cache, gl_ctx) -> None:
    s = Session(cache, backend="gl", ctx=gl_ctx)
    try:
        assert [r.level for r in s.refine()] == [0, 1, 2, 3]
        assert list(s.refine()) == [] and s.next_level() is None
        s.set_light("Key", energy=50.0)
        assert s.next_level() == 0
        first = next(s.refine())
        assert first.level == 0 and s.next_level() == 1
        s.set_light("Key", energy=60.0)  # a new edit before the refinement finished
        assert [r.level for r in s.refine()] == [0, 1, 2, 3]
    finally:
        s.release()


def test_light_groups_sum_to_the_image(cache, gl_ctx) -> None:
    s = Session(cache, backend="gl", ctx=gl_ctx)
    try:
        full = s.render(3).image
        parts = [s.render_lights([n]).image for n in s.lights]
        total = sum(p[..., :3] for p in parts)
        bg = s.render_lights([]).image  # no light: black (the background is not a group)
        assert np.abs(bg[..., :3]).max() == 0.0
        _close(total + _background_part(s), full[..., :3], rtol=1e-4)
    finally:
        s.release()


def _background_part(s: Session) -> np.ndarray:
    from lightspeed.compiler.bake import shade

    zero = np.zeros((s.n, 3))
    return shade.gather(s.bake, zero, 3)[..., :3]


def test_auto_backend_falls_back_to_numpy_without_gl(cache, monkeypatch) -> None:
    import lightspeed.runtime.gl_backend as glb

    def no_gl(*a, **k):
        raise RuntimeError("cannot create an OpenGL 4.3 context")

    monkeypatch.setattr(glb, "GLBackend", no_gl)
    s = Session(cache, backend="auto")
    assert s.backend == "numpy" and "OpenGL 4.3" in s.backend_note
    assert np.isfinite(s.render(0).image).all()
    with pytest.raises(RuntimeError, match="OpenGL 4.3"):
        Session(cache, backend="gl")
    with pytest.raises(session_mod.SessionError, match="needs the GL backend"):
        Session(cache, backend="numpy", shadow_mode="maps")


def test_a_cache_with_an_old_graph_is_refused(cache, tmp_path) -> None:
    import json
    import shutil

    from lightspeed.compiler.bake.cache import CacheError

    bad = tmp_path / "old"
    shutil.copytree(cache, bad)
    m = json.loads((bad / "manifest.json").read_text())
    m["format"] = 1
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(CacheError, match="bake again"):
        Session(str(bad), backend="numpy")


def test_coarse_levels_trace_a_prefix_of_the_light_samples(tmp_path, gl_ctx) -> None:
    from lightspeed.runtime.visibility import coarse_shadow_samples

    sc = scene_with_panel()
    path = str(tmp_path / "c")
    write_bake(bake(sc, BakeOptions(spp=4), ctx=gl_ctx), path)
    for backend in ("numpy", "gl"):
        s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
        try:
            samples = s._lights["Panel"].instance.samples
            assert [coarse_shadow_samples(lv, samples) for lv in range(4)] == [1, 1, 4, 16]
            coarse = s._visibility("Panel", 2)
            full = s._visibility("Panel", 3)
            idx = np.nonzero(s._prefix_mask[2])[0]
            assert np.array_equal(coarse[idx, :4], full[idx, :4])  # the same rays
            assert np.allclose(coarse[idx, 4:], coarse[idx, :4].mean(axis=1, keepdims=True))
            assert 0.0 < full.mean() < 1.0  # the panel does cast shadows here
        finally:
            s.release()


def test_shadow_maps_fall_back_to_rays_for_transparent_shadows(tmp_path, gl_ctx) -> None:
    path = str(tmp_path / "c")
    write_bake(bake(_scene(alpha=0.5), BakeOptions(spp=4), ctx=gl_ctx), path)
    s = Session(path, backend="gl", ctx=gl_ctx, shadow_mode="maps")
    rays = Session(path, backend="gl", ctx=gl_ctx)
    try:
        img = s.render(3).image
        assert s.shadow_mode == "rays" and "transparent shadows" in s.backend_note
        _close(img, rays.render(3).image)
    finally:
        s.release()
        rays.release()


def test_colour_and_energy_edits_rescale_without_shading(cache, backend, backend_ctx) -> None:
    ctx = backend_ctx
    s = Session(cache, backend=backend, ctx=ctx)
    try:
        s.set_light("Key", energy=150.0)
        for lv in range(4):
            s.render(lv)
        # Coarse levels shaded before the full trace used coarse shadows: once more.
        s.set_light("Key", energy=160.0)
        for lv in range(4):
            s.render(lv)
        passes = s.stats["shading_passes"]
        for k, (col, e) in enumerate([((1.0, 0.4, 0.2), 90.0), ((0.2, 0.5, 1.0), 400.0)]):
            s.set_light("Key", color=col, energy=e, exposure=0.5 * k)
            imgs = _levels(s)
        assert s.stats["shading_passes"] == passes  # rescaled, not shaded
        s.set_light("Key", specular_factor=0.3)  # the specular component: shaded once
        s.render(3)
        assert s.stats["shading_passes"] == passes + 1
        ref = _fresh_levels(cache, backend, ctx,
                            {"color": (0.2, 0.5, 1.0), "energy": 400.0, "exposure": 0.5})
        for lv in range(4):
            _close(imgs[lv], ref[lv], rtol=1e-5)
    finally:
        s.release()


def test_a_colour_temperature_light_is_tinted_and_rescales(cache, gl_ctx) -> None:
    import dataclasses

    s = Session(cache, backend="gl", ctx=gl_ctx)
    plain = Session(cache, backend="gl", ctx=gl_ctx)
    try:
        key = s.light("Key")
        s.add_light(dataclasses.replace(key, name="Warm", use_temperature=True,
                                        temperature_color=(1.5, 0.8, 0.3)))
        s.render(3)
        passes = s.stats["shading_passes"]
        s.set_light("Warm", color=(0.5, 1.0, 1.0))
        img = s.render(3).image
        assert s.stats["shading_passes"] == passes  # a colour edit: rescaled
        plain.add_light(dataclasses.replace(key, name="Warm", color=(0.75, 0.8, 0.3)))
        _close(img, plain.render(3).image)
    finally:
        s.release()
        plain.release()



def test_a_light_removed_and_added_again_is_a_new_light(cache, backend, backend_ctx) -> None:
    """A light removed and added again under its name (moved, same settings) is shaded
    and shadowed anew: every level after edits equals a fresh session's, whether the
    light is unfrozen or in the light cache (the old one's entries are never reused)."""
    import dataclasses

    where = (1.0, 1.5, 2.0)

    def fresh_levels(key_props: dict, sun_energy: float) -> list[np.ndarray]:
        """Key's full level first (the edited session traced it already), then every
        level."""
        fresh = Session(cache, backend=backend, ctx=backend_ctx)
        try:
            fresh.set_light("Key", location=where, **key_props)
            fresh.set_light("Sun", energy=sun_energy)
            fresh.render(3)
            return _levels(fresh)
        finally:
            fresh.release()

    s = Session(cache, backend=backend, ctx=backend_ctx)
    try:
        old = s.light("Key")
        s.set_light("Key", energy=200.0)  # unit contributions and shadows of the old Key
        _levels(s)
        s.set_light("Sun", energy=2.0)  # the old Key into the light cache
        _levels(s)
        old_shape = s.contributions.shape_key("Key")
        s.remove_light("Key")
        _levels(s)
        m = np.array(old.matrix_world, dtype=np.float64)
        m[:3, 3] = where
        s.add_light(dataclasses.replace(old, energy=200.0, matrix_world=m))
        assert s.contributions.shape_key("Key") != old_shape
        s.set_light("Key", energy=300.0)  # unfrozen: a rescale of the new light's units
        # Its full level first: a soft light's coarse levels before its full trace are
        # estimates that differ between the light cache's path and the unfrozen one.
        s.render(3)
        for lv, (img, ref) in enumerate(zip(_levels(s), fresh_levels({"energy": 300.0}, 2.0))):
            _close(img, ref)
        s.set_light("Sun", energy=2.5)  # the new Key into the light cache
        s.set_light("Key", color=(1.0, 0.5, 0.25))  # and out again
        s.set_light("Sun", energy=2.5)
        refs = fresh_levels({"energy": 300.0, "color": (1.0, 0.5, 0.25)}, 2.5)
        for lv, (img, ref) in enumerate(zip(_levels(s), refs)):
            _close(img, ref)
    finally:
        s.release()


# --------------------------------------------------------------------------- light factors


def test_factor_terms_make_every_factor_vector_from_at_most_two_bases() -> None:
    from lightspeed.runtime.contributions import factor_terms, next_basis

    rng = np.random.default_rng(7)
    values = [0.0, 0.25, 1.0, 2.5, -0.5]
    for _ in range(300):
        bases: list[tuple[float, float]] = []
        for _ in range(8):
            f = (float(rng.choice(values)), float(rng.choice(values)))
            terms = factor_terms(f, bases)
            if terms is None:
                new = next_basis(f, bases)
                assert new == f if not bases else new in ((1.0, 0.0), (0.0, 1.0))
                bases.append(new)
                terms = factor_terms(f, bases)
            assert terms is not None and len(bases) <= 2
            got = sum((np.array(b) * a for b, a in terms), np.zeros(2))
            assert np.allclose(got, f, rtol=0, atol=1e-12), (f, bases, terms)
    # Only the specular factor changed: its unit vector is the one shaded next.
    assert next_basis((1.0, 0.3), [(1.0, 1.0)]) == (0.0, 1.0)
    assert next_basis((0.2, 1.0), [(1.0, 1.0)]) == (1.0, 0.0)
    assert factor_terms((0.5, 0.5), [(1.0, 1.0)]) == [((1.0, 1.0), 0.5)]  # a plain scale
    assert factor_terms((0.0, 0.0), [(1.0, 1.0)]) == []


#: A sequence of factor and colour edits of Key; each is served from what is shaded.
FACTOR_EDITS = [dict(specular_factor=0.7), dict(diffuse_factor=0.5),
                dict(color=(0.3, 0.6, 1.0), energy=220.0),
                dict(diffuse_factor=1.6, specular_factor=0.0),
                dict(diffuse_factor=0.0, specular_factor=0.0),
                dict(specular_factor=1.2, exposure=0.5),
                dict(diffuse_factor=0.8, specular_factor=2.0)]


def test_diffuse_and_specular_factor_edits_recombine_without_shading(cache, gl_ctx) -> None:
    finals = {}
    for backend in ("numpy", "gl"):
        ctx = gl_ctx if backend == "gl" else None
        s = Session(cache, backend=backend, ctx=ctx)
        try:
            s.set_light("Key", energy=150.0)
            _levels(s)
            s.set_light("Key", energy=160.0)  # coarse levels again, with the full shadows
            _levels(s)
            shading, shadows = s.stats["shading_passes"], s.stats["shadow_passes"]
            s.set_light("Key", specular_factor=0.4)  # the first: the specular component
            _levels(s)
            assert s.stats["shading_passes"] == shading + 4  # once per level
            assert s.stats["shadow_passes"] == shadows
            state = {"energy": 160.0, "specular_factor": 0.4}
            for props in FACTOR_EDITS:
                shading, rescaled = s.stats["shading_passes"], s.stats["rescaled"]
                s.set_light("Key", **props)
                imgs = _levels(s)
                state.update(props)
                assert s.stats["shading_passes"] == shading, (backend, props)
                assert s.stats["rescaled"] == rescaled + 4, (backend, props)
                assert s.stats["shadow_passes"] == shadows
                assert not any(t.startswith("shadow") for t in s.graph.trail)
                for lv, ref in enumerate(_fresh_levels(cache, backend, ctx, state)):
                    _close(imgs[lv], ref, rtol=1e-5)
            # The light's own factors and the specular unit.
            assert len(s.contributions.unit_bases(3)) == 2
            s.set_material_input(ROUGH, 0.8)  # new contributions, shaded for the box only
            _levels(s)
            s.set_light("Key", specular_factor=0.5)  # the floor's too, and the unit
            imgs = _levels(s)
            state["specular_factor"] = 0.5
            for lv, ref in enumerate(_fresh_levels(cache, backend, ctx, state, {ROUGH: 0.8})):
                _close(imgs[lv], ref, rtol=1e-5)
            finals[backend] = imgs
        finally:
            s.release()
    for lv in range(4):
        _close(finals["gl"][lv], finals["numpy"][lv], rtol=1e-4)


def _diffuse_only(name: str, color: tuple[float, float, float]) -> Material:
    """A material of one Diffuse BSDF: no glossy lobe, so no specular component."""
    bsdf = Node("Diffuse BSDF", "ShaderNodeBsdfDiffuse", inputs=[
        Socket("Color", "Color", "RGBA", (*color, 1.0)),
        Socket("Roughness", "Roughness", "VALUE", 0.0)],
        outputs=[Socket("BSDF", "BSDF", "SHADER")])
    out = Node("Material Output", "ShaderNodeOutputMaterial",
               inputs=[Socket("Surface", "Surface", "SHADER", linked=True)])
    return Material(name, NodeTree(name, [bsdf, out],
                                   [Link("Diffuse BSDF", "BSDF", "Material Output", "Surface")]))


def test_a_factor_no_material_reads_is_neither_shaded_nor_gathered(tmp_path, gl_ctx) -> None:
    sc = _hard_sun_scene()
    sc.materials = {"Floor": _diffuse_only("Floor", (0.6, 0.6, 0.6)),
                    "Box": _diffuse_only("Box", (0.8, 0.2, 0.1))}
    path = str(tmp_path / "c")
    write_bake(bake(sc, BakeOptions(spp=4), ctx=gl_ctx), path)
    finals = {}
    for backend in ("numpy", "gl"):
        ctx = gl_ctx if backend == "gl" else None
        s = Session(path, backend=backend, ctx=ctx)
        try:
            assert s._factor_inputs == [frozenset({"diffuse_factor"})] * len(s.bake.materials)
            s.set_light("Key", energy=150.0)
            _levels(s)
            s.set_light("Key", energy=160.0)
            before = _levels(s)
            shading = s.stats["shading_passes"]
            s.set_light("Key", specular_factor=0.2)  # no glossy lobe: changes nothing
            same = _levels(s)
            assert s.stats["shading_passes"] == shading
            assert all(np.array_equal(a, b) for a, b in zip(same, before))
            s.set_light("Key", diffuse_factor=0.3)  # a rescale of the one component
            imgs = _levels(s)
            assert s.stats["shading_passes"] == shading
            units = s.contributions.unit_bases(3)
            assert list(units) == [(1.0, 0.0)]  # one contribution shaded...
            assert units[(1.0, 0.0)].image is not None  # ...and gathered
            ref = _fresh_levels(path, backend, ctx, {"energy": 160.0, "specular_factor": 0.2,
                                                     "diffuse_factor": 0.3})
            for lv in range(4):
                _close(imgs[lv], ref[lv], rtol=1e-5)
            finals[backend] = imgs
        finally:
            s.release()
    _close(finals["gl"][3], finals["numpy"][3], rtol=1e-4)
