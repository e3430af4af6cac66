"""Bakes of small synthetic scenes: lossless compression, caches, bad input."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from lightspeed.compiler.bake import shade
from lightspeed.compiler.bake.baker import BakeError, BakeOptions, bake
from lightspeed.compiler.bake.cache import CacheError
from lightspeed.compiler.bake.cache_io import load_bake, write_bake
from lightspeed.compiler.reference import reference_visibility
from lightspeed.compiler.scene import Image
from tests.support.synthetic import scene as _scene


def _preview(result) -> np.ndarray:
    lights = shade.scene_lights(result.scene, 2, result.background, 4)
    vis = reference_visibility(result, lights)
    return shade.gather(result, shade.preview_colors(result, lights, vis))


def test_compression_is_lossless_and_survives_the_cache(gl_ctx, tmp_path) -> None:
    scene = _scene()
    packed = bake(scene, BakeOptions(spp=4), ctx=gl_ctx)
    plain = bake(scene, BakeOptions(spp=4, compress=False), ctx=gl_ctx)
    for m in packed.materials:
        assert m.compression.scalars_unique <= m.compression.scalars_dynamic
    assert sum(m.layout.scalars for m in packed.materials) < \
        sum(m.layout.scalars for m in plain.materials)
    a, b = _preview(packed), _preview(plain)
    assert np.abs(a - b).max() <= 1e-6 * max(np.abs(b).max(), 1.0)
    write_bake(packed, str(tmp_path / "c"))
    back = load_bake(str(tmp_path / "c"))
    assert np.array_equal(_preview(back), a)
    with pytest.raises(CacheError, match="stale"):
        load_bake(str(tmp_path / "c"), scene_hash="0" * 64)


def test_transparency_composites_and_opaque_scenes_peel_nothing(gl_ctx) -> None:
    opaque = bake(_scene(), BakeOptions(spp=4), ctx=gl_ctx)
    assert opaque.visibility_stats["layers"] == 1
    glass = bake(_scene(alpha=0.4), BakeOptions(spp=4), ctx=gl_ctx)
    assert glass.visibility_stats["layers"] >= 2
    assert not next(m for m in glass.materials if m.name == "Box").opaque


def test_nan_in_a_texture_is_a_clear_error(gl_ctx) -> None:
    px = np.full((4, 4, 4), 0.5, np.float32)
    px[1, 2, 0] = np.nan
    img = Image("Bad", source="GENERATED", colorspace="Linear Rec.709", pixels=px,
                size=(4, 4))
    with pytest.raises(BakeError, match="material 'Floor'.*not finite"):
        bake(_scene(image=img), BakeOptions(spp=2), ctx=gl_ctx)


def test_degenerate_triangles_bake_to_finite_images(gl_ctx) -> None:
    scene = _scene()
    mesh = scene.meshes["grid"]
    mesh.positions[7] = mesh.positions[8]  # zero-area and sliver triangles
    mesh.corner_normals[3] = 0.0  # zero normals
    mesh.corner_normals[4] *= -1  # flipped normals
    result = bake(scene, BakeOptions(spp=4), ctx=gl_ctx)
    assert np.all(np.isfinite(_preview(result)))


def test_a_bake_killed_while_writing_leaves_the_old_cache(gl_ctx, tmp_path) -> None:
    path = str(tmp_path / "cache")
    first = bake(_scene(), BakeOptions(spp=2), ctx=gl_ctx)
    write_bake(first, path)
    code = f"""
import os
from lightspeed.compiler.bake import cache as c
from lightspeed.compiler.bake.cache_io import load_bake, write_bake
r = load_bake({path!r})
r.background = (0.5, 0.5, 0.5)
def dying_checksum(path):
    os.kill(os.getpid(), 9)  # every array is written, the manifest is not
c._sha = dying_checksum
write_bake(r, {path!r})
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    back = load_bake(path, scene_hash=first.scene.content_hash())
    assert back.background == first.background
    assert any(n.startswith(".cache.partial-") for n in os.listdir(tmp_path))


def test_editable_alpha_is_refused_with_the_material_named(gl_ctx) -> None:
    with pytest.raises(BakeError, match="material 'Box': its transparency depends on"):
        bake(_scene(alpha=0.5), BakeOptions(spp=2, dynamic=("Box.Principled BSDF.Alpha",)),
             ctx=gl_ctx)


def test_a_small_memory_budget_tiles_the_cache(gl_ctx, tmp_path) -> None:
    from lightspeed.compiler.bake.tiles import resolve_tiled
    from lightspeed.compiler.bake.ifb import resolve

    result = bake(_scene(), BakeOptions(spp=4, memory_budget_mb=0.02), ctx=gl_ctx)
    assert len(result.tiles) > 1 and result.stats()["tiles"] == len(result.tiles)
    write_bake(result, str(tmp_path / "c"))
    back = load_bake(str(tmp_path / "c"))
    assert [t.samples.tolist() for t in back.tiles] == [t.samples.tolist() for t in result.tiles]
    cols = np.random.default_rng(0).random((len(result.sample_triangle), 3))
    np.testing.assert_allclose(resolve_tiled(back.ifb, back.tiles, cols, np.zeros(3)),
                               resolve(result.ifb, cols, np.zeros(3)), rtol=1e-6)
    assert len(bake(_scene(), BakeOptions(spp=4), ctx=gl_ctx).tiles) == 1


def test_scaled_vertex_normals_lift_shadow_rays_as_unit_ones(gl_ctx) -> None:
    # The terminator offset is made from the normals' directions: custom normals scaled
    # by 1e30 (or 1e-30) used to lift shadow-ray origins to infinity.
    import copy
    import dataclasses

    result = bake(_scene(), BakeOptions(spp=1, resolution=(24, 16)), ctx=gl_ctx)
    # Smooth-shading normals tilted away from each mesh's centre: a non-zero lift.
    meshes = {}
    for k, m in result.scene.meshes.items():
        corners = m.positions[m.triangles].astype(np.float64)
        tilt = m.corner_normals + 0.5 * (corners - corners.reshape(-1, 3).mean(axis=0))
        unit = tilt / np.linalg.norm(tilt, axis=2, keepdims=True)
        meshes[k] = dataclasses.replace(m, corner_normals=unit.astype(np.float32))
    result = copy.copy(result)
    result.scene = dataclasses.replace(result.scene, meshes=meshes)
    ref = shade.shading_points(result)["P"]
    assert np.abs(shade.terminator_offset(result, np.tile([0.0, 0.0, 1.0], (len(ref), 1)))
                  ).max() > 1e-4, "a meaningful test needs a lift"
    for factor in (1e30, 1e-30, 3.0):
        res = copy.copy(result)
        meshes = {k: dataclasses.replace(m, corner_normals=(m.corner_normals.astype(
            np.float64) * factor).astype(np.float32)) for k, m in result.scene.meshes.items()}
        res.scene = dataclasses.replace(result.scene, meshes=meshes)
        with np.errstate(all="raise"):
            got = shade.shading_points(res)["P"]
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5)


def _camera_at(scene, matrix) -> None:
    scene.camera.matrix_world = np.array(matrix, dtype=np.float64)


def test_a_material_no_sample_sees_bakes_and_relights(gl_ctx, tmp_path) -> None:
    """From below the floor the box is out of view: its material has no shading sample
    (every channel then folds to a constant); the bake stores it empty and both backends
    relight the cache (it used to fail reshaping zero channels)."""
    from lightspeed.runtime.session import Session

    sc = _scene()
    _camera_at(sc, [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, -5], [0, 0, 0, 1]])
    r = bake(sc, BakeOptions(spp=1), ctx=gl_ctx)
    by_name = {m.name: m for m in r.materials}
    assert by_name["Box"].channels.shape[0] == 0 and by_name["Floor"].channels.shape[0] > 0
    write_bake(r, str(tmp_path / "c"))
    for backend in ("gl", "numpy"):
        s = Session(str(tmp_path / "c"), backend=backend, ctx=gl_ctx if backend == "gl" else None)
        try:
            assert np.all(np.isfinite(s.render(3).image))
        finally:
            s.release()


def test_a_camera_that_sees_nothing_is_a_clear_error(gl_ctx) -> None:
    sc = _scene()
    _camera_at(sc, [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -5], [0, 0, 0, 1]])  # looks down, away
    with pytest.raises(BakeError, match="camera 'Camera' sees no geometry at 48x32"):
        bake(sc, BakeOptions(spp=1), ctx=gl_ctx)
