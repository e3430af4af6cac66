"""The default bake against converged Cycles (DESIGN.md section 5, issue #14).

What an artist gets without touching a knob: each scene is baked with the default
:class:`BakeOptions` (16 subpixel samples, 64 where they disagree, shading rate 1,
detail tolerance 0.1) at
160x90 -- where a micro-polygon covers a few pixels, so detail finer than one is
visible (64x36 hides it) -- relit through a GL :class:`Session` with its default light
samples (16 per light with an extent, 1 for one without, 16 for the world) and its full
level (3)
compared with Cycles (direct lighting, matched settings: ``compiler.cycles.render_cycles``)
at :data:`CYCLES_SPP` samples.  The bound of every case is the bar itself, mean_8bit_pct
<= 0.5 and p99_8bit_pct <= 3; a case that misses it today is marked
``xfail(strict=True)`` with its measured figures.  On failure (expected or not) the
Lightspeed image, the Cycles image and the heat map (10 % = white) are written into the
test's tmp directory.

Cycles renders in child processes on one worker thread, started for every selected
scene when the first case asks (the session fixture :func:`cycles_references`), so it
runs while the bakes do; a reference is rendered once per session and never committed.

Measured at 160x90 (2026-12-22, adaptive antialiasing on: ``BakeOptions.adaptive_spp``
64, the hider's pixels whose first 16 samples disagree take 64; ``python
bench/detail_bench.py SCENE... --tolerances 0,0.1 --adaptive-spp 0,64 --repeats 2``, one
process for all scenes, against one 2048-spp Cycles render each).  "fixed" is the fixed
shading rate 1 with 16 samples everywhere (``--detail-tolerance 0 --adaptive-spp 0``);
"default" content-adaptive dicing at 0.1 and adaptive antialiasing at 64; "x" the
default's shading samples and full-level time as multiples of the fixed bake's; "share"
the pixels that took 64; "rate 0" and "Cycles noise" are the 2026-12-21 figures below
(rate 0 at 16 spp; Cycles seed 0 against seed 1 at 1024 spp).

===============  ============  =======  ============  ======  ==========  =====  ===========  ===========
scene            fixed         samples  default       samples full level  share  rate 0       Cycles
                 mean / p99             mean / p99    x       x                  mean / p99   noise
===============  ============  =======  ============  ======  ==========  =====  ===========  ===========
basic            0.41 / 5.88    17,892  0.27 / 2.75   1.69    1.50        0.138  0.30 / 2.75  0.21 / 1.96
textured         1.84 / 15.7    18,133  0.80 / 5.10   2.91    2.78        0.464  0.43 / 3.92  0.25 / 1.57
transparency     1.14 / 13.3    27,352  0.23 / 1.57   1.47    1.57        0.472  0.30 / 2.75  0.13 / 0.78
motion_dof       0.55 / 7.45    18,827  0.31 / 3.14   1.84    1.68        0.219  0.38 / 3.53  0.22 / 2.35
many_lights      0.51 / 9.02    22,346  0.30 / 2.35   1.74    1.62        0.197  0.32 / 2.75  0.45 / 4.71
fine_geometry    1.15 / 6.27    83,936  0.66 / 3.53   1.62    1.60        0.574  1.12 / 5.88  0.30 / 1.18
demo             0.59 / 5.88    22,764  0.29 / 2.35   2.10    1.65        0.283  0.36 / 2.75  0.19 / 1.57
detail_textures  3.98 / 24.7    21,802  0.56 / 3.92   1.89    1.89        0.797  0.60 / 3.92  0.41 / 2.35
small_lights     1.05 / 27.1    22,616  0.47 / 7.84   2.54    2.71        0.140  0.46 / 7.45  0.59 / 8.24
subsurface       0.31 / 2.75    18,232  0.28 / 2.35   1.21    1.16        0.087  --           --
===============  ============  =======  ============  ======  ==========  =====  ===========  ===========

The same run without adaptive antialiasing (tolerance 0.1, 16 samples everywhere):
basic 0.31 / 2.75 at 1.46x the fixed samples, textured 0.88 / 5.49 at 2.14x,
transparency 0.30 / 2.75 at 1.38x, motion_dof 0.39 / 3.53 at 1.54x, many_lights 0.32 /
2.75 at 1.48x, fine_geometry 1.07 / 5.88 at 0.90x, demo 0.33 / 2.75 at 1.77x,
detail_textures 0.74 / 4.71 at 1.46x, small_lights 0.49 / 7.85 at 1.98x, subsurface 0.29
/ 2.35 at 1.11x.  So adaptive antialiasing lowers every scene's error and takes
fine_geometry (its strands are edges in 57 % of the pixels), transparency and
motion_dof's means well under the bar, for 1.06-1.81x the samples of 16 everywhere;
it puts the default over issue #14's 2x-samples bound on demo (2.10x), small_lights
(2.54x; its extra samples land on glossy-refined highlights) and textured (2.91x, over
before it: 2.14x).  Small_lights' p99 is its reference's: Cycles at 2048 spp against
8192 spp is 0.397 / 6.67, the preview against 8192 spp 0.403 / 6.27 at 16 spp.

The 2026-12-21 measurements, before adaptive antialiasing and the soft lights below:


Measured at 160x90 (the tree of 2026-12-21, with the contact criterion of the dicing
and Cycles' bump shadowing term: ``python bench/detail_bench.py SCENE... --tolerances
0,0.1 --repeats 3``, re-run on 629eb8f: every scene's mean / p99 and samples as in
the first run (within 0.01) but textured's, 0.95 / 5.49 -> 0.92 / 5.88 with the term
on its bumped tiles; the full-level ratios moved by up to 0.3 between the runs (timing
noise on the shared machine);
one process per run, both tolerances baked and their full levels timed in turns, so the
ratios are one run's) against one 2048-spp Cycles render.  "fixed" is the fixed shading
rate 1 (``--detail-tolerance 0``, the default before #14), "default" content-adaptive
dicing at 0.1 (0.02 is closer to Cycles on textured, 0.59 / 4.31, and detail_textures,
0.76 / 5.10, but textured then takes 4.3x the samples and the demo's 960x540 bake 3.2x
the time); "x" is the default's shading samples and full-level time (every light
shaded and gathered) as a multiple of the fixed rate's; "rate 0" is one shading sample
per hit (the best dicing can reach at 16 spp), "Cycles noise" seed 0 against seed 1 at
1024 spp (about twice what one 2048-spp render has against the truth).  Before the
contact criterion (``compiler.bake.detail``: micro-triangles with other geometry close
above them diced finer) the default measured basic 0.43 / 4.31 at 1.27x, textured 0.98
/ 5.88 at 2.02x, transparency 0.38 / 2.75 at 1.25x, motion_dof 0.43 / 3.92 at 1.46x,
many_lights 0.39 / 3.53 at 1.22x, fine_geometry 1.48 / 8.24 at 0.92x, demo 0.55 / 5.10
at 1.44x, detail_textures 0.82 / 5.49 at 1.34x, small_lights 0.55 / 8.63 at 1.90x and
subsurface 0.34 / 2.75 at 1.06x the fixed rate's samples.  What is left at
rate 0 is the 16-spp visibility: on detail_textures rate 0 at 64 spp gives 0.34 / 1.96
(16 spp: 0.60 / 3.92); 64 light samples per light at rate 0 change small_lights only
from 0.46 / 7.45 to 0.42 / 6.67, so light sampling is not it; its p99 is Cycles' own
noise.  The default's error beyond rate 0 sits on spot-cone and shadow edges (lighting,
which a bake-time criterion cannot see: lights move) and on fine_geometry's strands.

===============  ============  =======  ============  ======  ===========  ==========  ==========
scene            fixed         samples  default       samples full level   rate 0      Cycles
                 mean / p99             mean / p99    x       x            mean / p99  noise
===============  ============  =======  ============  ======  ===========  ==========  ==========
basic            0.51 / 5.49    17,892  0.40 / 3.53   1.46    1.20         0.30 / 2.75 0.21 / 1.96
textured         1.88 / 15.7    18,133  0.92 / 5.88   2.13    1.95         0.43 / 3.92 0.25 / 1.57
transparency     1.20 / 13.0    27,352  0.37 / 2.75   1.38    1.40         0.30 / 2.75 0.13 / 0.78
motion_dof       0.58 / 7.45    18,827  0.43 / 3.92   1.54    1.43         0.38 / 3.53 0.22 / 2.35
many_lights      0.55 / 9.02    22,346  0.38 / 3.14   1.48    1.47         0.32 / 2.75 0.45 / 4.71
fine_geometry    1.49 / 8.63    83,936  1.38 / 7.45   0.90    0.88         1.12 / 5.88 0.30 / 1.18
demo             0.75 / 7.45    22,764  0.51 / 4.71   1.77    1.87         0.36 / 2.75 0.19 / 1.57
detail_textures  4.04 / 25.1    21,802  0.80 / 5.10   1.46    1.49         0.60 / 3.92 0.41 / 2.35
small_lights     1.05 / 27.1    22,616  0.51 / 7.84   1.98    1.85         0.46 / 7.45 0.59 / 8.24
subsurface       0.36 / 3.14    18,232  0.34 / 2.75   1.11    1.18         --          --
===============  ============  =======  ============  ======  ===========  ==========  ==========

The light criterion of the dicing (the bake's lights' shadow and cone edges, 2026-12-21,
``BakeOptions.light_edges``, opt-in: ``compiler.bake.detail.LIGHT_TOLERANCE`` 0.02,
split 4; one process, off then on, the samples then mean / p99 against the same
2048-spp render):
basic 26,093 -> 31,235, 0.40 / 3.53 -> 0.38 / 3.14; textured 38,689 -> 41,045 (2.26x the
fixed rate's), 0.92 / 5.88 -> 0.90 / 5.49; transparency 37,711 -> 43,308, 0.37 / 2.75
both; motion_dof 28,938 -> 29,551, 0.43 / 3.92 -> 0.42 / 3.92; many_lights 32,981 ->
39,126, 0.38 / 3.14 both; fine_geometry 75,207 -> 94,314, 1.38 / 7.45 -> 1.28 / 7.06;
demo 40,364 -> 42,630, 0.52 / 4.71 -> 0.50 / 3.92; detail_textures 31,747 -> 34,523,
0.80 / 5.10 -> 0.82 / 5.10; small_lights 44,733 -> 50,285, 0.51 / 7.84 -> 0.53 / 8.63
(within its Cycles noise); subsurface 20,162 -> 23,260, 0.34 / 2.75 -> 0.33 / 2.75. A
changed sample set also changes every sample's
light-sample rotation, so means move by about 0.02 either way for that alone.  It is
off by default: the gains are within one 8-bit level on most scenes for up to a
quarter more samples, and on the demo's glazed coat it put a sample on a highlight
whose GL and numpy values differ by 1.02e-4 of the image max (the preview =
reference bar is 1e-4; ``test_demo_writes_frames_latency_and_error``).

Soft lights (2026-12-21): the table above was measured while point and spot lights had
one sample over their radius and suns one over their angle (area lights 16), so every
soft shadow but an area light's was one random light point per shading sample.  With
16 for every light with an extent (``lights.SOFT_LIGHT_SAMPLES``), the default bake at
160x90 against the same 2048-spp renders (one process per scene, mean / p99): basic
0.40 / 3.92 -> 0.34 / 3.14, demo 0.51 / 4.71 -> 0.41 / 3.14, textured 0.92 / 5.88 ->
0.88 / 5.49, fine_geometry 1.38 / 7.45 -> 1.07 / 5.88, many_lights 0.35 / 3.14 -> 0.33 /
2.75, detail_textures 0.79 / 4.71 -> 0.73 / 4.71, motion_dof 0.42 / 3.53 -> 0.39 / 3.53,
transparency 0.37 / 2.75 -> 0.33 / 2.75, subsurface 0.34 / 2.75 -> 0.31 / 2.35,
small_lights 0.51 / 7.84 -> 0.49 / 7.84 (its lights are 2-5 cm: Cycles' noise).

Which scenes run here: :data:`TESTED`, basic and the two of issue #14, so that the file stays
under 3 minutes (each further scene costs 35-80 s of Cycles at 2048 spp; transparency,
which meets the bar now, is a candidate once the budget allows).  The other scenes are
in the table and are compared at their own settings by ``test_reference_vs_cycles.py``.
small_lights' Cycles reference is not converged in p99 at 2048 spp (see above): before
its marker can go, it needs about 32k spp or a committed 8-bit reference (160x90, a few
tens of KB).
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

#: The scenes compared here, in the order their Cycles references are rendered: basic
#: (18 s of Cycles at 2048 spp; it meets the bar since adaptive antialiasing) and the two
#: of issue #14 (each further scene costs 35-65 s of Cycles on 2 idle cores).
TESTED: tuple[str, ...] = ("basic", "detail_textures", "small_lights")

#: Why each tested scene misses the bar today (measured mean / p99 8-bit %, see the
#: table); a scene absent from here meets it.
MISSES: dict[str, str] = {
    "detail_textures": "default 0.56 / 3.92 (2026-12-22, adaptive antialiasing to 64 "
                       "on 80 % of its pixels; 16 everywhere: 0.74 / 4.71; fixed rate 1: "
                       "3.98 / 24.7; shading rate 0: 0.60 / 3.92; rate 0 at 64 spp: "
                       "0.34 / 1.96): texture detail shaded at the dicing's rate, and "
                       "spot/shadow edges interpolated at rate 1, are left",
    "small_lights": "default 0.47 / 7.84 (2026-12-22; 0.49 / 7.85 before adaptive "
                    "antialiasing; fixed rate 1: 1.05 / 27.1; shading rate 0: 0.46 / "
                    "7.45): Cycles' own noise at 2048 spp is 0.59 / 8.24, and 2048 "
                    "against 8192 spp 0.40 / 6.67",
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
    marks = ([pytest.mark.xfail(strict=True, reason=MISSES[name])]
             if name in MISSES else [])
    return pytest.param(name, marks=marks, id=name)


def test_defaults_are_the_measured_ones() -> None:
    """The table above was measured at these defaults; re-measure when they change."""
    opts = BakeOptions()
    assert (opts.spp, opts.adaptive_spp, opts.shading_rate, opts.detail_tolerance) == \
        (16, 64, 1.0, 0.1)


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
