"""Time and memory per bake stage: recorded by the bake, kept in the manifest, printed by
``lightspeed info``; caches from before the profile still print."""

from __future__ import annotations

import argparse
import json
import os

from lightspeed.cli.info import cmd_info
from lightspeed.compiler.bake.cache_io import load_bake
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import write_bake
from tests.support.synthetic import scene as _scene

STAGES = ["compile", "visibility", "visibility/raster", "visibility/dice",
          "visibility/splat", "visibility/coalesce", "visibility/samples", "ifb",
          "deep_framebuffer", "tiles"]


def _info(cache: str, capsys) -> str:
    cmd_info(argparse.Namespace(cache=cache, json=False))
    return capsys.readouterr().out


def test_a_bake_profiles_its_stages_and_info_prints_them(gl_ctx, tmp_path, capsys) -> None:
    result = bake(_scene(alpha=0.4), BakeOptions(spp=2, shading_rate=1.0), ctx=gl_ctx)
    prof = result.stats()["profile"]
    names = [s["name"] for s in prof["stages"]]
    assert [n for n in STAGES if n in names] == [n for n in names if n in STAGES]
    assert set(STAGES) <= set(names) and "visibility/opacity" in names  # transparent
    assert prof["memory"] == "ru_maxrss" and prof["peak_rss_mb"] >= prof["peak_start_mb"]
    assert all(s["s"] >= 0.0 and s["peak_growth_mb"] >= 0.0 for s in prof["stages"])
    # The stages partition the bake: their times add up to its total.
    assert abs(sum(s["s"] for s in prof["stages"]) - result.timings["total_s"]) < 0.05
    cache = str(tmp_path / "cache")
    write_bake(result, cache)
    out = _info(cache, capsys)
    assert "stages (time, peak-RSS growth" in out
    for line, name in zip(out.split("stages (")[1].splitlines()[1:], names):
        assert line.split()[0] == name.rsplit("/", 1)[-1]
    # Where this machine would trace a session's shadow rays, and why (issue #13).
    assert "relighting here: shadow rays on the " in out
    assert load_bake(cache).profile == json.loads(json.dumps(prof))  # loaded back too


def test_info_prints_a_cache_from_before_the_profile(gl_ctx, tmp_path, capsys) -> None:
    cache = str(tmp_path / "cache")
    write_bake(bake(_scene(), BakeOptions(spp=2), ctx=gl_ctx), cache)
    path = os.path.join(cache, "manifest.json")
    with open(path) as f:
        manifest = json.load(f)
    del manifest["stats"]["profile"]
    with open(path, "w") as f:
        json.dump(manifest, f)
    out = _info(cache, capsys)
    assert "timings: " in out and "stages (" not in out
