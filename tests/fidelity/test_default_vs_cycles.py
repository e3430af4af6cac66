"""The default bake against converged Cycles (DESIGN.md section 5, issue #14).

What an artist gets without touching a knob: each scene is baked with the default
:class:`BakeOptions` (16 subpixel samples, shading rate 1) at 160x90 -- where a
micro-polygon covers a few pixels, so detail finer than one is visible (64x36 hides it)
-- relit through a GL :class:`Session` with its default light samples (16 per area
light, 1 for the others, 16 for the world) and its full level (3) compared with Cycles
(direct lighting, matched settings: ``compiler.cycles.render_cycles``) at
:data:`CYCLES_SPP` samples.  The bound of every case is the bar itself, mean_8bit_pct
<= 0.5 and p99_8bit_pct <= 3; a case that misses it today is marked
``xfail(strict=True)`` with its measured figures, so the marker must go when
content-adaptive dicing (#14) makes it pass.  On failure (expected or not) the
Lightspeed image, the Cycles image and the heat map (10 % = white) are written into the
test's tmp directory.

Cycles renders in child processes on one worker thread, started for every selected
scene when the first case asks (the session fixture :func:`cycles_references`), so it
runs while the bakes do; a reference is rendered once per session and never committed.

Measured at 160x90 (the tree of 2026-12-20) against the mean of two 1024-spp Cycles
renders (seeds 0 and 1: 2048 samples).  "Cycles noise" is seed 0 against seed 1 at 1024
spp, about twice what one 2048-spp render has against the truth: :data:`CYCLES_SPP`
leaves about 0.1-0.3 % mean and 0.4-1.2 % p99 in the figures, but about 4 % p99 on
small_lights and 2.4 % on many_lights, where Cycles picks one of 16 or 44 lights per
sample, so each small highlight gets a small share of them.  "default" is the default
bake (shading rate 1), "rate 0" the same with one shading sample per hit; samples are
shading samples; times are the bake's and the first level-3 render's (GLSL compilation
included), in seconds, on the 2-core machine while other jobs ran (load 5-9): rough.
Every scene misses the bar at the default; several miss it even at rate 0, where what
is left is the 16-spp visibility (edges, texel steps, subpixel highlights and strands)
and, on small_lights, Cycles' own noise.

===============  ============  =======  ===========  ============  ========  ==========
scene            default       samples  bake/render  rate 0        samples   Cycles
                 mean / p99             (default)    mean / p99              noise
===============  ============  =======  ===========  ============  ========  ==========
basic            0.53 / 5.10    17,892  24 / 0.8     0.30 / 2.75   172,858   0.21 / 1.96
textured         1.87 / 15.3    18,133  41 / 1.7     0.43 / 3.92   176,713   0.25 / 1.57
transparency     1.21 / 13.3    27,352  43 / 2.9     0.30 / 2.75   333,137   0.13 / 0.78
motion_dof       0.59 / 7.45    18,827  50 / 1.4     0.38 / 3.53   162,238   0.22 / 2.35
many_lights      0.55 / 9.02    22,346  45 / 3.1     0.32 / 2.75   217,059   0.45 / 4.71
fine_geometry    1.49 / 8.63    83,936  17 / 3.0     1.12 / 5.88   179,539   0.30 / 1.18
demo             0.78 / 7.45    22,764  62 / 2.7     0.36 / 2.75   237,269   0.19 / 1.57
detail_textures  4.04 / 25.1    21,802  30 / 1.4     0.60 / 3.92   221,041   0.41 / 2.35
small_lights     1.07 / 27.1    22,616  25 / 1.0     0.48 / 7.85   166,602   0.59 / 8.24
===============  ============  =======  ===========  ============  ========  ==========

Which scenes run here: :data:`TESTED`, the two of issue #14, so that the file stays
under 3 minutes: 2 min 44 s at load 3-4 (Cycles 79 + 79 s, overlapping bakes of 13 +
14 s and level-3 renders of 0.8 + 0.7 s; 4.04 / 25.1 and 1.05 / 27.1 against the one
2048-spp render), 5 min 11 s at load 8 beside the full suite.  The other scenes are in
the table and are compared at their own settings by ``test_reference_vs_cycles.py``;
each would add 35-80 s of Cycles at 2048 spp.  small_lights' Cycles reference is not
converged in p99 at 2048 spp (see above): before its marker can go, it needs about 32k
spp or a committed 8-bit reference (160x90, a few tens of KB).
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Iterator

import bpy  # noqa: F401 - scenes are built in-process
import numpy as np
import pytest

import blender_scenes
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import write_bake
from lightspeed.compiler.blendfile import load_blend
from lightspeed.compiler.cycles import render_cycles
from lightspeed.compiler.imageio import read_image, write_image
from lightspeed.compiler.metrics import compare_images, heatmap, srgb_encode
from lightspeed.runtime.session import Session

pytestmark = [pytest.mark.blender, pytest.mark.cycles]

RES = (160, 90)
LEVEL = 3  # the session's full level
CYCLES_SPP = 2048
BAR_MEAN_PCT = 0.5  # DESIGN.md section 5: the bound of every case
BAR_P99_PCT = 3.0
TEST_NAME = "test_default_bake_matches_cycles"

#: The scenes compared here, in the order their Cycles references are rendered: the two
#: of issue #14 (each further scene costs 35-65 s of Cycles at 2048 spp on 2 idle cores).
TESTED: tuple[str, ...] = ("detail_textures", "small_lights")

#: Why each tested scene misses the bar today (measured mean / p99 8-bit %, see the
#: table); a scene absent from here meets it.
MISSES: dict[str, str] = {
    "detail_textures": "default 4.04 / 25.1 (shading rate 0: 0.60 / 3.92)",
    "small_lights": "default 1.07 / 27.1 (shading rate 0: 0.48 / 7.85)",
}


class CyclesReferences:
    """Cycles renders of the selected scenes, started at once on one worker thread
    (each in a child process) and waited for one by one."""

    def __init__(self, names: list[str], workdir: Path) -> None:
        self.workdir = workdir
        self._blends: dict[str, Path] = {}
        for name in names:  # bpy builds in this process, before any child starts
            blend = workdir / name / f"{name}.blend"
            blend.parent.mkdir(parents=True, exist_ok=True)
            blender_scenes.save(name, str(blend))
            self._blends[name] = blend
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="cycles")
        self._jobs: dict[str, Future] = {
            name: self._pool.submit(render_cycles, str(blend),
                                    str(blend.with_suffix(".exr")), spp=CYCLES_SPP,
                                    res=RES)
            for name, blend in self._blends.items()}

    def blend(self, name: str) -> Path:
        """The saved .blend of scene ``name`` (the one Cycles renders)."""
        return self._blends[name]

    def image(self, name: str) -> tuple[np.ndarray, dict]:
        """Scene ``name``'s Cycles image (RGB, linear) and the child's report."""
        report = self._jobs[name].result()
        return read_image(report["output"])[..., :3], report

    def close(self) -> None:
        """Cancel the renders nobody waited for and wait for the running one."""
        self._pool.shutdown(wait=True, cancel_futures=True)


def _selected_scenes(session: pytest.Session) -> list[str]:
    """The scenes of this file's selected cases, in :data:`TESTED` order."""
    chosen = {item.callspec.params["name"] for item in session.items
              if getattr(item, "originalname", "") == TEST_NAME
              and hasattr(item, "callspec")}
    return [n for n in TESTED if n in chosen]


@pytest.fixture(scope="session")
def cycles_references(request: pytest.FixtureRequest,
                      tmp_path_factory: pytest.TempPathFactory
                      ) -> Iterator[CyclesReferences]:
    """The Cycles references of every selected scene, rendered once per session."""
    refs = CyclesReferences(_selected_scenes(request.session),
                            tmp_path_factory.mktemp("default_vs_cycles"))
    yield refs
    refs.close()


def _case(name: str) -> object:
    marks = ([pytest.mark.xfail(strict=True, reason=f"{MISSES[name]}; needs "
                                                     f"content-adaptive dicing (#14)")]
             if name in MISSES else [])
    return pytest.param(name, marks=marks, id=name)


def test_defaults_are_the_measured_ones() -> None:
    """The table above was measured at these defaults; re-measure when they change."""
    opts = BakeOptions()
    assert (opts.spp, opts.shading_rate) == (16, 1.0)


def test_every_tested_scene_is_bundled() -> None:
    assert set(TESTED) <= set(blender_scenes.SCENES)
    assert set(MISSES) <= set(TESTED)


def test_every_bundled_scene_is_measured() -> None:
    """A new bundled scene gets its row in the table above (measured, if not tested)."""
    rows = {line.split()[0] for line in __doc__.splitlines()
            if line.split() and line.split()[0] in blender_scenes.SCENES}
    assert rows == set(blender_scenes.SCENES)


@pytest.mark.parametrize("name", [_case(n) for n in TESTED])
def test_default_bake_matches_cycles(name: str, tmp_path: Path, gl_ctx,
                                     cycles_references: CyclesReferences) -> None:
    """Default bake, level 3, within the bar of Cycles at :data:`CYCLES_SPP`."""
    t0 = time.perf_counter()
    result = bake(load_blend(str(cycles_references.blend(name))),
                  BakeOptions(resolution=RES), ctx=gl_ctx)
    t1 = time.perf_counter()
    write_bake(result, str(tmp_path / "cache"))
    session = Session(str(tmp_path / "cache"), backend="gl", ctx=gl_ctx)
    try:
        t2 = time.perf_counter()
        image = session.render(LEVEL).image[..., :3]
        t3 = time.perf_counter()
    finally:
        session.release()
    cycles, report = cycles_references.image(name)
    m = compare_images(image, cycles)
    print(name, f"mean {m['mean_8bit_pct']:.3f} p99 {m['p99_8bit_pct']:.2f}",
          f"samples {len(result.sample_triangle)}", f"bake {t1 - t0:.1f} s",
          f"render {t3 - t2:.1f} s", f"cycles {report['render_s']:.1f} s")
    ok = (m["finite"] and m["mean_8bit_pct"] <= BAR_MEAN_PCT
          and m["p99_8bit_pct"] <= BAR_P99_PCT)
    if not ok:
        write_image(str(tmp_path / "lightspeed.png"), srgb_encode(image))
        write_image(str(tmp_path / "cycles.png"), srgb_encode(cycles))
        write_image(str(tmp_path / "heat.png"), heatmap(image, cycles, 10.0))
        write_image(str(tmp_path / "lightspeed.exr"), image)
    assert m["finite"], tmp_path
    assert m["mean_8bit_pct"] <= BAR_MEAN_PCT, (name, m, f"images in {tmp_path}")
    assert m["p99_8bit_pct"] <= BAR_P99_PCT, (name, m, f"images in {tmp_path}")
