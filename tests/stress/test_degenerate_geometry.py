"""Degenerate geometry: zero-area and sliver triangles, zero, flipped and unnormalised
normals, coincident vertices; and non-finite geometry, which must be refused.

Finite but degenerate meshes must bake and relight to finite images equal to the
in-house reference (max |error| <= 1e-4 x image max, DESIGN.md's bar) on both
backends.  Non-finite input (NaN positions, normals or UVs, an Inf transform) must stop
the bake with an error naming the object and saying what to do, and leave the cache of
the previous bake exactly as it was.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, note
from hypothesis import strategies as st

from lightspeed.compiler.bake.baker import BakeError
from lightspeed.compiler.scene import Image, SnapshotError
from lightspeed.runtime.session import Session

from tests.support import stresslib as sl
from tests.support.synthetic import grid

BOUND = sl.REFERENCE_BAR
worst: dict[str, float] = {}


def _scene():
    """The stress scene with a finer floor (more vertices to break)."""
    scene = sl.stress_scene()
    scene.meshes["grid"] = grid(8, size=2.0)
    return scene


@st.composite
def mutations(draw):
    """A list of (kind, mesh, indices, amount) edits that keep every number finite."""
    out = []
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["coincident", "collinear", "sliver", "zero_normal",
                                     "flipped_normal", "scaled_normal", "degenerate_tri"]))
        mesh = draw(st.sampled_from(["grid", "box"]))
        out.append((kind, mesh, draw(st.integers(0, 10 ** 6)), draw(st.integers(0, 10 ** 6)),
                    draw(st.integers(0, 10 ** 6)),
                    draw(st.one_of(st.just(0.0), st.floats(-9, 0).map(lambda e: 10.0 ** e)))))
    return out


def _apply(scene, muts) -> None:
    for kind, key, a, b, c, amount in muts:
        mesh = scene.meshes[key]
        nv, nt = len(mesh.positions), mesh.triangle_count
        i, j, k = a % nv, b % nv, c % nv
        t = a % nt
        if kind == "coincident":  # two vertices at one place: zero-area triangles
            mesh.positions[i] = mesh.positions[j]
        elif kind == "collinear":  # a vertex on the line through two others
            mesh.positions[i] = mesh.positions[j] + np.float32(amount * 3.0) * (
                mesh.positions[k] - mesh.positions[j])
        elif kind == "sliver":  # a triangle squashed to height ``amount`` of its base
            v0, v1, v2 = mesh.triangles[t]
            mid = 0.5 * (mesh.positions[v0] + mesh.positions[v1])
            mesh.positions[v2] = mid + np.float32(amount) * (mesh.positions[v2] - mid)
        elif kind == "degenerate_tri":  # all three corners one vertex
            mesh.triangles[t] = mesh.triangles[t][0]
        elif kind == "zero_normal":
            mesh.corner_normals[t, a % 3] = 0.0
        elif kind == "flipped_normal":
            mesh.corner_normals[t] *= -1.0
        else:  # finite but far from unit length
            mesh.corner_normals[t] *= np.float32(1e-30 if amount < 1e-4 else 1e30)


@sl.stress_settings(max_examples=10)
@given(muts=mutations())
def test_degenerate_meshes_bake_and_relight_exactly(gl_ctx, tmp_path_factory, muts) -> None:
    note(f"mutations {muts}")
    scene = _scene()
    _apply(scene, muts)
    path = str(tmp_path_factory.mktemp("degenerate") / "cache")
    result = sl.bake_cache(scene, path, gl_ctx)
    ref = sl.Reference(result)
    for backend in ("numpy", "gl"):
        s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
        try:
            img = sl.render_checked(s, 3)
            sl.render_checked(s, 0)
            reference = ref.image(s)
            assert np.all(np.isfinite(reference)), "the reference is not finite"
            err = sl.assert_close_to_reference(img, reference, BOUND,
                                               f"geometry-{backend}", [str(muts)])
            worst[backend] = max(worst.get(backend, 0.0), err)
        finally:
            s.release()
    sl.assert_cache_intact(path, result.scene.content_hash())


def _nan_position(scene):
    scene.meshes["box"].positions[3, 1] = np.nan


def _inf_normal(scene):
    scene.meshes["grid"].corner_normals[5, 1, 2] = np.inf


def _nan_uv(scene):
    scene.meshes["grid"].uv_maps["UVMap"][2, 0, 0] = np.nan


def _inf_transform(scene):
    scene.instances[1].matrix_world[0, 3] = np.inf


def _nan_light(scene):
    scene.lights[0].energy = math.nan


def _nan_light_colour(scene):
    scene.lights[1].color = (1.0, math.nan, 1.0)


BAD = {"nan-position": (_nan_position, r"'Box'.*(NaN|Inf)"),
       "inf-normal": (_inf_normal, r"'Floor'.*(NaN|Inf)"),
       "nan-uv": (_nan_uv, r"'Floor'.*(NaN|Inf)"),
       "inf-transform": (_inf_transform, r"'Box'.*(NaN|Inf)"),
       "nan-light-energy": (_nan_light, r"light 'Key'.*not finite"),
       "nan-light-colour": (_nan_light_colour, r"light 'Spot'.*not finite")}


@pytest.fixture(scope="module")
def good_cache(tmp_path_factory, gl_ctx):
    """A good bake whose cache every failing bake below must leave intact."""
    path = str(tmp_path_factory.mktemp("good") / "cache")
    result = sl.bake_cache(_scene(), path, gl_ctx, spp=1)
    return path, result.scene.content_hash()


@pytest.mark.parametrize("case", sorted(BAD))
def test_non_finite_input_is_refused_and_the_cache_kept(case, good_cache, gl_ctx) -> None:
    path, good_hash = good_cache
    spoil, message = BAD[case]
    scene = _scene()
    spoil(scene)
    with pytest.raises((SnapshotError, BakeError), match=message):
        sl.bake_cache(scene, path, gl_ctx, spp=1)
    sl.assert_cache_intact(path, good_hash)


def test_a_bake_failing_late_keeps_the_cache(good_cache, gl_ctx) -> None:
    """NaN found only when the deep framebuffer is computed (a texture)."""
    path, good_hash = good_cache
    px = np.full((4, 4, 4), 0.5, np.float32)
    px[1, 2, 0] = np.nan
    scene = _scene()
    scene.images["Bad"] = Image("Bad", source="GENERATED", colorspace="Linear Rec.709",
                                pixels=px, size=(4, 4))
    from tests.support.synthetic import principled

    scene.materials["Floor"] = principled("Floor", (0.6, 0.6, 0.6), 0.5, image="Bad")
    with pytest.raises(BakeError, match="material 'Floor'.*not finite"):
        sl.bake_cache(scene, path, gl_ctx, spp=1)  # would replace the cache on success
    sl.assert_cache_intact(path, good_hash)
