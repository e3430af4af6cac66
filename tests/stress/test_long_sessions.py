"""Long edit sessions through the whole ``Session`` and its light cache.

DESIGN.md's bar: 100,000 random light edits through the light cache drift no more than
1e-5 (relative to the image max) from a fresh render.  ``tests/unit/test_light_cache.py``
checks the cache class alone; here every edit goes through ``Session.set_light`` and a
level-0 render (light cache sync: the newly edited light is subtracted, the previously
edited one added back, the edited one shaded), on a tiny cache (8x6 pixels, 8 lights of
every type, two materials) so an edit costs well under a millisecond on the GL backend:

* GL backend: 100,000 edits, compared every 20,000 edits with a fresh GL session
  given the same lights (same backend: the GL-vs-numpy difference is not drift);
* numpy backend (the definition, ~4 ms an edit): 3,000 edits, compared every 1,000.

Edits: energy log-uniform over 1e-3..1e3 W (contributions six decades apart, as in the
unit test), colour, and every 25th edit a move (new shadows); every 10,000th edit a
material input (which drops the cache).  Light samples: 1 per light, to keep an edit
cheap (the sums do not depend on the sample count).  Every image must be finite with
no pixel zeroed, and the cache must still load and verify at the end.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lightspeed.compiler.scene import Light
from lightspeed.runtime.session import Session

from tests.support import stresslib as sl

REPO_ROOT = Path(__file__).resolve().parents[2]

DRIFT_BAR = 1e-5
EDITS = {"gl": (100_000, 20_000), "numpy": (3_000, 1_000)}
LIGHTS = 8
ROUGHNESS = "Box.Principled BSDF.Roughness"


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory, gl_ctx):
    lights = [Light(f"L{i}", type=("POINT", "SPOT", "AREA", "SUN")[i % 4], energy=10.0,
                    matrix_world=sl.look_at((1.5 * math.cos(i), 1.5 * math.sin(i),
                                             2.0 + 0.1 * i), (0.0, 0.0, 0.0)),
                    size=0.3, size_y=0.2, radius=0.05) for i in range(LIGHTS)]
    scene = sl.stress_scene(lights=lights, world=None, resolution=(8, 6))
    path = str(tmp_path_factory.mktemp("long") / "cache")
    # One subpixel sample and no edge samples: at 8x6 two pixels in three are edges,
    # and 64 there made 373 shading samples and 1,714 IFB entries of 63 and 331 (the
    # 100,000 GL edits took 508 s in CI with them; 231 s alone without).
    result = sl.bake_cache(scene, path, gl_ctx, spp=1, adaptive_spp=0,
                           dynamic=(ROUGHNESS,))
    return path, result.scene.content_hash()


def _fresh_image(path: str, backend: str, gl_ctx, session: Session) -> np.ndarray:
    """Level 0 of a new session given ``session``'s lights and material inputs."""
    fresh = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None,
                    light_samples=1)
    try:
        for name in session.lights:
            lt = session.light(name)
            fresh.set_light(name, energy=lt.energy, color=lt.color,
                            matrix_world=lt.matrix_world)
        for k, v in session.material_params.items():
            fresh.set_material_input(k, v)
        return sl.render_checked(fresh, 0)
    finally:
        fresh.release()


def run_edits(path: str, scene_hash: str, backend: str, gl_ctx) -> None:
    """The edit session of :func:`test_random_edits_do_not_drift` (asserts the bar)."""
    total, every = EDITS[backend]
    seed = int(os.environ.get("LIGHTSPEED_STRESS_SEED", "0"))
    rng = np.random.default_rng(seed)
    s = Session(path, backend=backend, ctx=gl_ctx, light_samples=1)
    worst, drifts = 0.0, []
    try:
        sl.render_checked(s, 0)
        names = s.lights
        for step in range(1, total + 1):
            name = names[int(rng.integers(len(names)))]
            if step % 10_000 == 0:
                s.set_material_input(ROUGHNESS, float(rng.uniform(0.05, 1.0)))
            elif step % 25 == 0:
                s.set_light(name, location=tuple(float(x) for x in
                                                 rng.uniform([-2, -2, 1.5], [2, 2, 3.5])))
            else:
                s.set_light(name, energy=float(10.0 ** rng.uniform(-3, 3)),
                            color=tuple(float(x) for x in rng.uniform(0.05, 1.0, 3)))
            img = s.render(0).image
            if step % every == 0:
                assert s.stats.get("nonfinite_pixels", 0) == 0
                assert np.all(np.isfinite(img))
                ref = _fresh_image(path, backend, gl_ctx, s)
                drift = sl.rel_error(img, ref)
                drifts.append(drift)
                worst = max(worst, drift)
                assert drift <= DRIFT_BAR, (
                    f"{backend}: drift {drift:.3g} after {step} edits (bar {DRIFT_BAR:g}; "
                    f"seed {seed}); cache rebases {s.stats.get('rebases')}")
        print(f"\n{backend}: {total} edits, drift at checkpoints "
              f"{', '.join(f'{d:.2g}' for d in drifts)}, worst {worst:.3g}, "
              f"cache updates {s.stats['cache_updates']}, rebases {s.stats['rebases']}")
        assert s.stats["cache_updates"] >= total  # the edits went through the light cache
        assert s.stats["rebases"] > 0  # re-basing is what bounds the drift
    finally:
        s.release()
    sl.assert_cache_intact(path, scene_hash)


def test_random_edits_do_not_drift(backend, backend_ctx, tiny_cache) -> None:
    """The drift bar; the GL session runs in a fresh interpreter with its own context:
    inside a long suite the same 100,000 edits took 1.6-2x as long (state of the
    process, not of the session), which is minutes of CI."""
    path, scene_hash = tiny_cache
    if backend != "gl":
        run_edits(path, scene_hash, backend, backend_ctx)
        return
    child = subprocess.run([sys.executable, "-m", "tests.stress.test_long_sessions", path,
                            scene_hash], cwd=REPO_ROOT, capture_output=True, text=True)
    print(child.stdout)
    assert child.returncode == 0, (f"the GL edit session failed (exit "
                                   f"{child.returncode}):\n{child.stdout[-4000:]}"
                                   f"\n{child.stderr[-8000:]}")


if __name__ == "__main__":  # the GL case's child process
    from lightspeed.compiler.gl_context import create_context

    ctx = create_context()
    try:
        run_edits(sys.argv[1], sys.argv[2], "gl", ctx)
    finally:
        ctx.release()
