"""Extreme material inputs: roughness 0 and 1, IOR near 1, metallic 1 with a black base.

Two routes, because they exercise different code: inputs baked in as constants (the
compiler folds them, the cache inlines them) and inputs marked editable (they stay
uniforms of the dynamic program and are set through the session).  Every image must be
finite with no pixel zeroed, the preview must equal the in-house reference within 1e-4
of the image max (DESIGN.md's bar), on the numpy and the GL backend, and the cache must
still load and verify afterwards.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, note
from hypothesis import strategies as st

from lightspeed.runtime.session import Session, SessionError

from tests.support import stresslib as sl

BOUND = sl.REFERENCE_BAR
EDITABLE = ("Box.Principled BSDF.Roughness", "Box.Principled BSDF.Metallic",
            "Box.Principled BSDF.IOR", "Box.Principled BSDF.Base Color")
worst: dict[str, float] = {}

# (roughness, metallic, ior, base colour): the corners the issue names, and their mixes.
CORNERS = {
    "mirror": (0.0, 0.0, 1.5, (0.8, 0.8, 0.8)),
    "rough": (1.0, 0.0, 1.5, (0.8, 0.8, 0.8)),
    "ior-1": (0.3, 0.0, 1.0, (0.5, 0.5, 0.5)),
    "ior-1+1e-6": (0.0, 0.0, 1.000001, (0.5, 0.5, 0.5)),
    "ior-below-1": (0.2, 0.0, 0.999, (0.5, 0.5, 0.5)),
    "black-metal": (0.0, 1.0, 1.5, (0.0, 0.0, 0.0)),
    "black-metal-rough": (1.0, 1.0, 1.5, (0.0, 0.0, 0.0)),
    "white-mirror-metal": (0.0, 1.0, 1.5, (1.0, 1.0, 1.0)),
}


def _check_sessions(path: str, result, ref: sl.Reference, gl_ctx, tag: str,
                    params: dict | None = None) -> None:
    for backend in ("numpy", "gl"):
        s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
        try:
            for k, v in (params or {}).items():
                s.set_material_input(k, v)
            img = sl.render_checked(s, 3)
            sl.render_checked(s, 1)
            reference = ref.image(s)
            assert np.all(np.isfinite(reference)), f"{tag}: the reference is not finite"
            err = sl.assert_close_to_reference(img, reference, BOUND, f"mat-{tag}-{backend}",
                                               [tag])
            worst[backend] = max(worst.get(backend, 0.0), err)
        finally:
            s.release()
    sl.assert_cache_intact(path, result.scene.content_hash())


@pytest.mark.parametrize("corner", sorted(CORNERS))
def test_baked_extreme_inputs_are_finite_and_exact(corner, gl_ctx, tmp_path) -> None:
    rough, metal, ior, color = CORNERS[corner]
    scene = sl.stress_scene(
        box=sl.principled("Box", color, rough, metallic=metal, ior=ior),
        floor=sl.principled("Floor", color, rough, metallic=metal, ior=ior))
    path = str(tmp_path / "cache")
    result = sl.bake_cache(scene, path, gl_ctx)
    _check_sessions(path, result, sl.Reference(result), gl_ctx, corner)


@pytest.fixture(scope="module")
def editable(tmp_path_factory, gl_ctx):
    """One bake with the box's roughness, metallic, IOR and base colour editable."""
    path = str(tmp_path_factory.mktemp("materials") / "cache")
    result = sl.bake_cache(sl.stress_scene(), path, gl_ctx, dynamic=EDITABLE)
    yield sl.Rig(path=path, result=result, ref=sl.Reference(result))
    print(f"\nworst preview vs reference over extreme materials: {worst}")


@sl.stress_settings(max_examples=12)
@given(rough=st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, 1.0)),
       metal=st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, 1.0)),
       ior=st.one_of(st.sampled_from([1.0, 1.0 + 1e-6, 1.001, 0.999]),
                     st.floats(0.5, 3.0)),
       color=st.one_of(st.just((0.0, 0.0, 0.0)), st.just((1.0, 1.0, 1.0)),
                       st.tuples(*[st.floats(0.0, 1.0)] * 3)))
def test_editable_extreme_inputs_are_finite_and_exact(editable, gl_ctx, rough, metal, ior,
                                                      color) -> None:
    path, result, ref = editable.path, editable.result, editable.ref
    params = {EDITABLE[0]: rough, EDITABLE[1]: metal, EDITABLE[2]: ior,
              EDITABLE[3]: tuple(color)}
    note(f"material inputs {params}")
    _check_sessions(path, result, ref, gl_ctx, "editable", params)


def test_material_inputs_are_checked_at_the_edit(editable) -> None:
    s = Session(editable.path, backend="numpy")
    try:
        with pytest.raises(SessionError, match="Roughness"):
            s.set_material_input(EDITABLE[0], float("nan"))
        s.set_material_input(EDITABLE[3], (0.2, 0.4, 0.6, 1.0))
        sl.render_checked(s, 0)
    finally:
        s.release()
