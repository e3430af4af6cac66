"""Cache directory: atomic writes, stale and damaged caches refused, old cache kept."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from lightspeed.compiler.bake.cache import CacheContents, CacheError, read_cache, write_cache


def _contents(v: float = 1.0) -> CacheContents:
    return CacheContents(
        manifest={"scene_hash": "abc" * 10, "options_hash": "def" * 10, "resolution": [4, 3]},
        arrays={"dfb_N": np.full((10, 3), v, np.float32)},
        images={"alpha": np.full((3, 4, 1), v, np.float32)},
        shaders={"dynamic": "void main(){}"}, graph={"nodes": []})


def test_round_trip_and_hash_checks(tmp_path) -> None:
    p = str(tmp_path / "cache")
    write_cache(p, _contents())
    c = read_cache(p, scene_hash="abc" * 10, options_hash="def" * 10)
    assert c.arrays["dfb_N"].shape == (10, 3) and c.images["alpha"].shape == (3, 4, 1)
    assert c.shaders["dynamic"] == "void main(){}"
    with pytest.raises(CacheError, match="stale cache"):
        read_cache(p, scene_hash="xyz" * 10)


def test_damaged_or_missing_files_are_refused(tmp_path) -> None:
    p = str(tmp_path / "cache")
    write_cache(p, _contents())
    with open(os.path.join(p, "arrays", "dfb_N.npy"), "r+b") as f:
        f.seek(-4, 2)
        f.write(b"\0\0\0\1")
    with pytest.raises(CacheError, match="damaged"):
        read_cache(p)
    os.remove(os.path.join(p, "shaders", "dynamic.glsl"))
    with pytest.raises(CacheError, match="missing"):
        read_cache(p)
    with pytest.raises(CacheError, match="no cache here"):
        read_cache(str(tmp_path / "nothing"))


def test_a_write_killed_midway_leaves_the_old_cache_loadable(tmp_path) -> None:
    p = str(tmp_path / "cache")
    write_cache(p, _contents(1.0))
    # A child process starts a big write and is killed while writing the arrays.
    code = textwrap.dedent(f"""
        import os, numpy as np
        from lightspeed.compiler.bake import cache as c
        real = np.save
        def slow_save(*a, **k):
            real(*a, **k)
            os.kill(os.getpid(), 9)
        c.np.save = slow_save
        contents = c.CacheContents(manifest={{"scene_hash": "new"}},
                                   arrays={{"dfb_N": np.zeros((1000, 3), np.float32)}})
        c.write_cache({p!r}, contents)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert proc.returncode != 0
    c = read_cache(p, scene_hash="abc" * 10)
    assert float(c.arrays["dfb_N"][0, 0]) == 1.0
    leftovers = [n for n in os.listdir(tmp_path) if n.startswith(".cache.partial-")]
    assert leftovers  # the partial directory is never taken for the cache
    assert not os.path.exists(os.path.join(tmp_path, leftovers[0], "manifest.json"))

    # The next write clears the dead writer's partial directory.
    write_cache(p, _contents(2.0))
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".cache.partial-")]
    assert float(read_cache(p).arrays["dfb_N"][0, 0]) == 2.0
