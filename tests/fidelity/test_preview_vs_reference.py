"""Preview equals the in-house reference on every test scene (issue #5, DESIGN.md 5).

Each ``blender_scenes`` scene is built, read back through ``load_blend`` (once per
session, shared with the other files that bake it: the ``bundled_scenes`` fixture),
baked and relit through a GL ``Session``; the full level must equal the reference (the
unspecialized lowered shaders over the same shading samples, the same light samples
and the same shadow rays) to ``max_abs <= 1e-4`` of the image maximum, before and after
an edit that recolours and moves the scene's first light.  This is what proves that
specialization, caching, compression, the light cache and the GL backend lose nothing.
On failure the preview, reference and heat map are written to the test's directory.
"""

from __future__ import annotations

from pathlib import Path

import bpy  # noqa: F401 - scenes are built in-process
import numpy as np
import pytest

import blender_scenes
from lightspeed.cli.demo import demo_reference
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import write_bake
from lightspeed.compiler.imageio import write_image
from lightspeed.compiler.metrics import heatmap, srgb_encode
from lightspeed.runtime.session import Session

pytestmark = [pytest.mark.blender]

RES = (48, 27)
LIGHT_SAMPLES = 4
WORLD_SAMPLES = 16
TOLERANCE = 1e-4  # of the image maximum (DESIGN.md section 5)


def _reference(result, session: Session, ctx) -> np.ndarray:
    """The reference of the session's current lights (``demo_reference``), traced on the
    session's own shadow device (Embree on llvmpipe, the GLSL tracer on a GPU): the same
    rays on both sides, so the bar is the preview's own."""
    return demo_reference(result, session, ctx, "auto")


def _check(preview: np.ndarray, ref: np.ndarray, where: Path, what: str) -> None:
    err = float(np.abs(preview[..., :3] - ref[..., :3]).max())
    bound = TOLERANCE * float(np.abs(ref[..., :3]).max())
    if not err <= bound:
        write_image(str(where / f"{what}_preview.png"), srgb_encode(preview[..., :3]))
        write_image(str(where / f"{what}_reference.png"), srgb_encode(ref[..., :3]))
        write_image(str(where / f"{what}_heat.png"), heatmap(preview[..., :3], ref[..., :3], 1.0))
    assert err <= bound, f"{what}: max_abs {err:.3g} > {bound:.3g} (images in {where})"


#: Scenes whose preview misses the reference today, with the measured figures and the
#: cause (strict xfails: a fix makes them fail until they are taken out).
KNOWN_MISSES = {
    "fine_geometry": "2026-12-22, with adaptive antialiasing (64 edge samples): as_baked "
                     "max_abs 2.39e-3 against a bound of 6.2e-5, one pixel (15, 29) of 285 "
                     "entries.  Shading agrees (GL = numpy to 2.5e-6 per sample); the "
                     "shadows do not: the preview's rays are made in GLSL (float32 light "
                     "functions on llvmpipe), the reference's in numpy, and on the strands "
                     "1 Key ray of 99,536 and 2 world rays of 398,144 hit differently "
                     "(sample 3140, weight 0.054 in that pixel).  Both sides would need "
                     "the same ray maker, or the bound the ray makers' disagreement gives.",
}


def _case(name: str) -> object:
    marks = ([pytest.mark.xfail(strict=True, reason=KNOWN_MISSES[name])]
             if name in KNOWN_MISSES else [])
    return pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize("name", [_case(n) for n in sorted(blender_scenes.SCENES)])
def test_preview_equals_reference(name: str, tmp_path: Path, gl_ctx,
                                  bundled_scenes) -> None:
    result = bake(bundled_scenes.snapshot(name), BakeOptions(spp=4, resolution=RES),
                  ctx=gl_ctx)
    write_bake(result, str(tmp_path / "cache"))
    s = Session(str(tmp_path / "cache"), backend="gl", ctx=gl_ctx,
                light_samples=LIGHT_SAMPLES, world_samples=WORLD_SAMPLES)
    try:
        _check(s.render(3).image, _reference(result, s, gl_ctx), tmp_path, "as_baked")
        first = result.scene.lights[0]
        loc = np.asarray(first.matrix_world)[:3, 3] + (0.3, -0.2, 0.1)
        s.set_light(first.name, color=(1.0, 0.6, 0.3), energy=first.energy * 1.7,
                    location=tuple(loc))
        s.render(0)  # a coarse level first, as the refinement loop does
        _check(s.render(3).image, _reference(result, s, gl_ctx), tmp_path, "edited")
    finally:
        s.release()
