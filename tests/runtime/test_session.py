"""Relighting sessions: preview equals the reference, GL equals numpy, edits behave."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import write_bake
from lightspeed.compiler.bake.shade import WORLD_LIGHT
from lightspeed.compiler.reference import CpuTracer, render_reference
from lightspeed.compiler.scene import Light
from lightspeed.runtime.session import NeedsRebake, Session, SessionError

from tests.support.synthetic import scene as _scene


@pytest.fixture(scope="module")
def cache(tmp_path_factory, gl_ctx):
    path = str(tmp_path_factory.mktemp("session") / "cache")
    result = bake(_scene(), BakeOptions(spp=4, dynamic=("Box.Principled BSDF.Roughness",)),
                  ctx=gl_ctx)
    write_bake(result, path)
    return path, result


def _reference(result, session: Session) -> np.ndarray:
    """The numpy-traced reference of the session's current lights and material inputs."""
    return render_reference(result, [session.light(n) for n in session.lights
                                     if n != WORLD_LIGHT], CpuTracer.for_bake(result),
                            light_samples=session.light_samples,
                            world_samples=session.world_samples,
                            params=session.material_params)


def test_preview_equals_reference_after_edits(cache, backend, backend_ctx) -> None:
    path, result = cache
    s = Session(path, backend=backend, ctx=backend_ctx)
    try:
        s.set_light("Key", energy=350.0, color=(1.0, 0.7, 0.5), location=(-1.0, -0.5, 2.5))
        s.set_light("Sun", energy=1.0)
        s.set_material_input("Box.Principled BSDF.Roughness", 0.15)
        img = s.render(3).image
        ref = _reference(result, s)
        assert np.abs(img[..., :3] - ref[..., :3]).max() <= 1e-4 * np.abs(ref).max()
    finally:
        s.release()


def test_gl_equals_numpy_at_every_level(cache, gl_ctx) -> None:
    path, _ = cache
    a, b = Session(path, backend="numpy"), Session(path, backend="gl", ctx=gl_ctx)
    try:
        for s in (a, b):
            s.set_light("Key", energy=123.0, location=(0.5, 1.0, 2.0), radius=0.4)
        for level in range(4):
            x, y = a.render(level).image, b.render(level).image
            np.testing.assert_allclose(y, x, rtol=1e-4, atol=1e-5 * np.abs(x).max())
    finally:
        a.release()
        b.release()


def test_add_then_remove_a_light_restores_the_image(cache, gl_ctx) -> None:
    path, _ = cache
    s = Session(path, backend="gl", ctx=gl_ctx)
    try:
        before = s.render(3).image
        for kind in ("POINT", "SPOT", "AREA", "SUN"):
            m = np.eye(4)
            m[:3, 3] = (0.3, -0.2, 2.0)
            s.add_light(Light(f"New{kind}", type=kind, energy=50.0, matrix_world=m,
                              shape="ELLIPSE", size=0.5, size_y=0.3,
                              spot_size=math.radians(60)))
            lit = s.render(3).image
            assert lit[..., :3].sum() > before[..., :3].sum()
        for kind in ("POINT", "SPOT", "AREA", "SUN"):
            s.remove_light(f"New{kind}")
        after = s.render(3).image
        np.testing.assert_allclose(after, before, rtol=1e-5, atol=1e-6)
    finally:
        s.release()


def test_only_moved_lights_trace_shadows_again(cache, gl_ctx) -> None:
    path, _ = cache
    s = Session(path, backend="gl", ctx=gl_ctx)
    try:
        s.render(3)
        traced = s.stats["shadow_passes"]
        s.set_light("Key", energy=80.0, color=(0.2, 0.4, 1.0))
        s.render(3)
        assert s.stats["shadow_passes"] == traced  # recoloured: same shadows
        s.set_light("Key", location=(2.0, 0.0, 2.0))
        s.render(3)
        # Key's first samples everywhere, then the rest where they disagree
        assert s.stats["shadow_passes"] == traced + 2
    finally:
        s.release()


def test_edits_the_cache_cannot_serve_are_refused(cache) -> None:
    path, _ = cache
    s = Session(path, backend="numpy")
    with pytest.raises(NeedsRebake, match="not marked editable"):
        s.set_material_input("Floor.Principled BSDF.Roughness", 0.2)
    with pytest.raises(SessionError, match="no light named 'Nope'"):
        s.set_light("Nope", energy=1.0)
    with pytest.raises(SessionError, match="unknown light property"):
        s.set_light("Key", wattage=5.0)
    with pytest.raises(SessionError, match="not finite"):
        s.set_light("Key", energy=float("nan"))
    with pytest.raises(NeedsRebake, match="camera changed"):
        s.require_same("camera")


def test_a_session_without_a_given_context_makes_its_own(cache) -> None:
    # In a child process: a second context made current here would unseat the fixture's.
    import subprocess
    import sys

    path, _ = cache
    code = ("from lightspeed.runtime.session import Session\n"
            f"s = Session({path!r}, backend='auto')\n"
            "r = s.render(3)\n"
            "print(s.backend, 'OpenGL' in s.backend_note, float(r.image[..., :3].max()) > 0)\n"
            "s.release()\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["gl", "False", "True"], out.stdout + out.stderr


def test_a_light_given_a_radius_becomes_soft_and_back(cache, backend, backend_ctx) -> None:
    """Samples follow the light's extent through edits (``lights.default_light_samples``):
    a point light given a radius is sampled over it, as a fresh reference samples it
    (with the count kept from before it was 10 % off), and one sample again at radius 0."""
    path, result = cache
    s = Session(path, backend=backend, ctx=backend_ctx)
    try:
        for radius, samples in ((0.0, 1), (0.4, 16), (0.0, 1), (0.3, 16)):
            s.set_light("Key", radius=radius)
            img = s.render(3).image
            assert s._lights["Key"].instance.samples == samples
            ref = _reference(result, s)
            assert np.abs(img - ref).max() <= 1e-4 * np.abs(ref).max(), radius
    finally:
        s.release()
