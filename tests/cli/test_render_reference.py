"""``lightspeed render`` (level 3, no edit) equals ``lightspeed reference`` of the same
scene and settings, at the commands' own defaults, on every bundled scene (DESIGN.md
section 5: ``max_abs <= 1e-4`` of the image max; issue #12).

Each ``blender_scenes`` scene is built in-process and saved; then, through the CLI entry
point (``lightspeed.cli.main.main``, in-process), it is exported once to a snapshot and
``bake SCENE -o CACHE`` + ``render CACHE`` and ``reference SCENE`` run with the same
sampling flags and no sample-count flags, so the defaults themselves are what is
compared: the session's light and world sample counts must be the reference's.  Small
(48x27, 1 spp) to stay quick: about 15 s a scene on an idle 2-core machine.  Measured
when written: at most 2.4e-6 of the image max (fine_geometry), most scenes about 5e-7.
On failure the two images and the heat map are written to the test's directory.
"""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import bpy  # noqa: F401 - scenes are built in-process
import numpy as np
import pytest

import blender_scenes
from lightspeed.compiler.bake import shade
from lightspeed.cli import main as cli
from lightspeed.cli import reference as reference_cmd
from lightspeed.compiler.imageio import read_image, write_image
from lightspeed.compiler.metrics import heatmap, srgb_encode
from lightspeed.compiler.reference import LIGHT_SAMPLES, WORLD_SAMPLES
from lightspeed.runtime.session import Session

pytestmark = [pytest.mark.blender, pytest.mark.gl]

SAMPLING = ["--res", "48x27", "--spp", "1"]
TOLERANCE = 1e-4  # of the image maximum (DESIGN.md section 5)


def _run(capsys, *argv: str) -> dict:
    """One ``lightspeed`` command with ``--json``; its JSON object (exit 0 asserted)."""
    code = cli.main([*argv, "--json"])
    out = capsys.readouterr().out
    assert code == 0, out
    return json.loads(out.strip().splitlines()[-1])


def test_defaults_have_one_home(capsys) -> None:
    """The session and the reference take the same sample counts unless told
    otherwise, and ``lightspeed reference --help`` says so."""
    params = inspect.signature(Session).parameters
    assert params["light_samples"].default == LIGHT_SAMPLES
    assert params["world_samples"].default == WORLD_SAMPLES
    assert reference_cmd.HELP_WORLD_SAMPLES == WORLD_SAMPLES
    with pytest.raises(SystemExit) as exc:
        cli.main(["reference", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "same light and world sample counts as `lightspeed bake`" in text
    assert "1e-4 of the image max" in text
    assert f"the session's, {WORLD_SAMPLES})" in text


def test_bad_sample_counts_are_refused(tmp_path: Path, capsys) -> None:
    code = cli.main(["reference", str(tmp_path / "x.blend"), "-o", str(tmp_path / "r.exr"),
                     "--light-samples", "0", "--json"])
    assert code != 0
    assert "--light-samples" in json.loads(capsys.readouterr().out)["error"]


@pytest.mark.parametrize("name", blender_scenes.SCENES)
def test_render_equals_reference(name: str, tmp_path: Path, capsys, monkeypatch,
                                 bundled_scenes) -> None:
    # The .blend is exported once (a Blender child process per load costs seconds) and
    # the reference's bake reuses the materials the first bake compiled (the shader
    # cache gives programs equal to a fresh compile): both halve the run time.  The
    # saved .blend is the session's (other files bake the same scenes); the export
    # stays this test's own, through the command.
    monkeypatch.setenv("LIGHTSPEED_SHADER_CACHE", str(tmp_path / "shaders"))
    blend = str(bundled_scenes.blend(name))
    snap = str(tmp_path / f"{name}.lssnap")
    _run(capsys, "export", blend, "-o", snap)
    cache, out, ref = (str(tmp_path / f) for f in ("cache", "render.exr", "reference.exr"))
    baked = _run(capsys, "bake", snap, "-o", cache, *SAMPLING)
    rendered = _run(capsys, "render", cache, "-o", out)
    refd = _run(capsys, "reference", snap, "-o", ref, *SAMPLING)
    # The same bake on both sides, and the tracer the reference used is reported.
    assert refd["stats"]["shading_samples_kept"] == baked["stats"]["shading_samples_kept"]
    assert refd["world_samples"] == WORLD_SAMPLES and refd["light_samples"] is None
    cpu = shade.resolve_cpu_tracer()
    assert refd["tracer"] == rendered["shadow_device"].replace("cpu", cpu), \
        "auto traces the reference's rays where the session traces its own"
    assert set(refd["tracers"].values()) <= {"gpu", cpu}
    img, want = read_image(out)[..., :3], read_image(ref)[..., :3]
    err = float(np.abs(img - want).max())
    scale = float(np.abs(want).max())
    print(name, f"render {rendered['backend']}, reference {refd['tracer']} tracer: "
          f"max_abs {err:.3g} = {err / scale:.3g} of the image max {scale:.3g}")
    if not err <= TOLERANCE * scale:
        write_image(str(tmp_path / "render.png"), srgb_encode(img))
        write_image(str(tmp_path / "reference.png"), srgb_encode(want))
        write_image(str(tmp_path / "heat.png"), heatmap(img, want, 1.0))
    assert scale > 0
    assert err <= TOLERANCE * scale, \
        f"{name}: max_abs {err:.3g} > {TOLERANCE * scale:.3g} (images in {tmp_path})"
    if name == "basic":
        # Once: the other device, when asked for, traces the same rays. The GLSL tracer
        # is bit-equal to the numpy BVH; Embree agrees with both on >= 99.9 % of rays
        # (tests/compiler/test_embree_rays.py), so against Embree a few pixels near a
        # shadow edge may differ: at most 0.5 % of them by more than the bar.
        other = "gpu" if refd["tracer"] != "gpu" else "cpu"
        other_ref = str(tmp_path / f"reference_{other}.exr")
        refo = _run(capsys, "reference", snap, "-o", other_ref, *SAMPLING, "--tracer", other)
        got = read_image(other_ref)[..., :3]
        if {refo["tracer"], refd["tracer"]} <= {"gpu", "numpy"}:
            assert np.array_equal(got, want)
        else:
            over = np.abs(got - want).max(axis=2) > TOLERANCE * scale
            print(name, f"{refo['tracer']} vs {refd['tracer']} tracer: "
                        f"{over.mean():.3%} of pixels differ by more than the bar")
            assert over.mean() <= 0.005
