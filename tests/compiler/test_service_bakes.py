"""Bakes through the compiler service (each bake process makes its own EGL context):
progress to a loadable cache, the shader cache's hit, crashes, cancel, supersede, and a
killed service, each leaving the previous cache whole."""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest

from lightspeed.compiler import ir_json
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import load_bake
from lightspeed.compiler.service.client import ServiceError, start_service
from lightspeed.compiler.service.shader_cache import ShaderCache

from tests.support import synthetic  # noqa: E402

SMALL = {"spp": 2, "resolution": [32, 18]}
#: A bake that takes far longer than the tests wait before killing it (~30 s here).
LONG = {"spp": 16, "resolution": [320, 240], "seed": 1}


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("scene") / "synthetic.lssnap"
    synthetic.scene().save(path)
    return str(path)


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    sp = start_service(shader_cache=str(tmp_path_factory.mktemp("shaders")), timeout=60)
    yield sp
    sp.stop()


def _manifest(cache: str) -> dict:
    with open(os.path.join(cache, "manifest.json")) as f:
        return json.load(f)


def _wait_running(client, jid: str, timeout: float = 60.0) -> dict:
    """Wait until the job is past loading (compiling or later)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = client.job(jid)
        if st["state"] != "running" or st["stage"] not in ("starting", "load"):
            return st
        time.sleep(0.02)
    pytest.fail(f"job {jid} did not get going: {client.job(jid)}")


def _pid_gone(pid: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        try:  # a zombie child of ours counts as gone once reaped
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return True
        except ChildProcessError:
            pass
        time.sleep(0.05)
    return False


def _bake_ok(client, scene: str, cache: str, options: dict) -> dict:
    st = client.wait(client.submit_bake(scene, cache, options), timeout=120)
    assert st["state"] == "done", st
    return st


def test_bake_reports_progress_and_writes_a_loadable_cache(service, scene_file,
                                                           tmp_path) -> None:
    c = service.client()
    cache = str(tmp_path / "cache")
    seen: list[dict] = []
    t0 = time.perf_counter()
    jid = c.submit_bake(scene_file, cache, SMALL)
    st = c.wait(jid, timeout=120, poll=0.02, on_progress=seen.append)
    wall = time.perf_counter() - t0
    assert st["state"] == "done" and st["error"] is None and st["progress"] == 1.0, st
    stages = [s["stage"] for s in seen]
    assert stages[-1] == "done" and "write" in stages or "compile" in stages, stages
    progress = [s["progress"] for s in seen]
    assert progress == sorted(progress) and all(0.0 <= p <= 1.0 for p in progress)
    res = st["result"]
    assert res["cache"] == cache and res["stats"]["resolution"] == [32, 18]
    assert {"compile_s", "visibility_s", "write_s", "process_s"} <= set(res["timings"])
    assert isinstance(res["diagnostics"], list)
    n = len(res["stats"]["materials"])
    assert (res["shader_cache"]["misses"], res["shader_cache"]["hits"]) == (n, 0)  # cold
    loaded = load_bake(cache)
    assert (loaded.width, loaded.height) == (32, 18)
    assert st["created"] <= st["started"] <= st["finished"]
    print(f"bake through the service: {wall:.2f} s wall, {res['timings']}")


def test_second_bake_of_a_scene_reuses_compiled_shaders(service, scene_file, tmp_path) -> None:
    c = service.client()
    first = _bake_ok(c, scene_file, str(tmp_path / "a"), {**SMALL, "seed": 5})
    second = _bake_ok(c, scene_file, str(tmp_path / "b"), {**SMALL, "seed": 5})
    # (The module's first test baked this scene with a cold cache already.)
    n = len(second["result"]["stats"]["materials"])
    assert second["result"]["shader_cache"]["hits"] == n
    assert second["result"]["shader_cache"]["misses"] == 0
    a, b = load_bake(str(tmp_path / "a")), load_bake(str(tmp_path / "b"))
    for ma, mb in zip(a.materials, b.materials):
        assert ir_json.dumps(ma.dynamic) == ir_json.dumps(mb.dynamic)
        np.testing.assert_array_equal(ma.channels, mb.channels)
    np.testing.assert_array_equal(a.ifb.weight, b.ifb.weight)
    print(f"compile_s: first {first['result']['timings']['compile_s']:.3f} s "
          f"(hits {first['result']['shader_cache']['hits']}), second "
          f"{second['result']['timings']['compile_s']:.3f} s")


def test_bake_with_the_shader_cache_equals_the_bake_without(gl_ctx, tmp_path) -> None:
    scene = synthetic.scene(alpha=0.5)
    opts = BakeOptions(spp=2, resolution=(32, 18), dynamic=("Box.Principled BSDF.Roughness",))
    plain = bake(scene, opts, ctx=gl_ctx)
    miss = bake(scene, opts, ctx=gl_ctx, shader_cache=ShaderCache(tmp_path))
    cache = ShaderCache(tmp_path)
    hit = bake(scene, opts, ctx=gl_ctx, shader_cache=cache)
    assert cache.hits == len(hit.materials) and cache.misses == 0
    for other in (miss, hit):
        assert other.diagnostics == plain.diagnostics
        # Everything baked is equal; the stage profile is measured (seconds, memory).
        assert {k: v for k, v in other.stats().items() if k != "profile"} == \
            {k: v for k, v in plain.stats().items() if k != "profile"}
        assert [st["name"] for st in other.stats()["profile"]["stages"]] == \
            [st["name"] for st in plain.stats()["profile"]["stages"]]
        np.testing.assert_array_equal(other.ifb.weight, plain.ifb.weight)
        np.testing.assert_array_equal(other.sample_bary, plain.sample_bary)
        for mp, mo in zip(plain.materials, other.materials):
            for k in ("lowered", "static", "dynamic"):
                assert ir_json.dumps(getattr(mp, k)) == ir_json.dumps(getattr(mo, k))
            assert mp.layout == mo.layout and mp.dynamic_params == mo.dynamic_params
            np.testing.assert_array_equal(mp.channels, mo.channels)
    print(f"compile_s without the cache {plain.timings['compile_s']:.3f} s, first "
          f"{miss.timings['compile_s']:.3f} s, hit {hit.timings['compile_s']:.3f} s")


def test_a_killed_bake_process_fails_its_job_and_the_service_keeps_serving(
        service, scene_file, tmp_path) -> None:
    c = service.client()
    jid = c.submit_bake(scene_file, str(tmp_path / "cache"), LONG)
    st = _wait_running(c, jid)
    assert st["state"] == "running" and st["pid"], st
    os.kill(st["pid"], signal.SIGKILL)  # as a segfault or the OOM killer would
    st = c.wait(jid, timeout=30)
    assert st["state"] == "failed" and "SIGKILL" in st["error"], st
    assert not (tmp_path / "cache").exists()
    _bake_ok(c, scene_file, str(tmp_path / "next"), SMALL)


def test_cancel_mid_bake_keeps_the_previous_cache(service, scene_file, tmp_path) -> None:
    c = service.client()
    cache = str(tmp_path / "cache")
    _bake_ok(c, scene_file, cache, SMALL)
    before = _manifest(cache)
    jid = c.submit_bake(scene_file, cache, LONG)
    pid = _wait_running(c, jid)["pid"]
    st = c.cancel(jid)
    assert st["state"] == "cancelled" and st["message"] == "cancelled", st
    assert _pid_gone(pid)
    assert _manifest(cache) == before
    loaded = load_bake(cache)
    assert (loaded.width, loaded.height) == (32, 18)
    assert not [n for n in os.listdir(tmp_path) if n != "cache" and ".partial-" not in n]
    assert c.cancel(jid)["state"] == "cancelled"  # cancelling again changes nothing


def test_a_new_bake_of_a_cache_supersedes_the_older_one(service, scene_file, tmp_path) -> None:
    c = service.client()
    cache, other = str(tmp_path / "cache"), str(tmp_path / "other")
    old = c.submit_bake(scene_file, cache, LONG)
    _wait_running(c, old)
    queued = c.submit_bake(scene_file, other, SMALL)  # another cache: waits for a worker
    assert c.job(queued)["state"] == "queued"
    new = c.submit_bake(scene_file, cache, {**SMALL, "seed": 7})
    st_old = c.job(old)
    assert st_old["state"] == "cancelled" and new in st_old["message"], st_old
    st_new = c.wait(new, timeout=120)
    st_q = c.wait(queued, timeout=120)
    assert st_new["state"] == "done" and st_q["state"] == "done"
    assert st_new["started"] >= st_old["finished"]  # one job per cache at a time
    assert _manifest(cache)["options"]["seed"] == 7


def test_killing_the_service_mid_bake_keeps_the_cache_and_the_client_says_so(
        scene_file, tmp_path) -> None:
    sp = start_service(shader_cache=str(tmp_path / "shaders"), timeout=60)
    try:
        c = sp.client()
        cache = str(tmp_path / "cache")
        _bake_ok(c, scene_file, cache, SMALL)
        before = _manifest(cache)
        jid = c.submit_bake(scene_file, cache, LONG)
        pid = _wait_running(c, jid)["pid"]
        os.kill(sp.pid, signal.SIGKILL)
        sp.proc.wait(10)
        with pytest.raises(ServiceError, match="not running.*restarted on the next bake"):
            c.ping()
        with pytest.raises(ServiceError, match="not running"):
            c.job(jid)
        assert _pid_gone(pid), "the bake process outlived its service"
        assert _manifest(cache) == before
        load_bake(cache)
    finally:
        sp.stop()
        if os.path.exists(sp.log_path):  # kept after a crash; this one was on purpose
            os.unlink(sp.log_path)
