"""Where the GL runtime traces shadow rays: the shadow device (``runtime.gl_device``).

The GL backend shades and gathers in GL either way; its shadow rays go to the GLSL
tracer ("gpu") or to the CPU tracer behind ``compiler.bake.shade.light_visibility``
("cpu": Embree, else the numpy BVH), whose visibility is uploaded.
"""

from __future__ import annotations

import importlib.util
from types import SimpleNamespace

import numpy as np
import pytest

from lightspeed.compiler.bake import shade as bshade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import write_bake
from lightspeed.compiler.bake.ifb import LEVELS
from lightspeed.compiler.scene import Light
from lightspeed.runtime import gl_device, shadow_rays
from lightspeed.runtime.gl_device import (cpu_tracer_is_fast, cpu_tracer_name,
                                          is_software_renderer, resolve_shadow_device)
from lightspeed.runtime.session import Session, SessionError
from lightspeed.runtime.tiled import TiledGLBackend

from tests.support.synthetic import scene as _scene

EMBREE = "Embree 4 (2 threads)"
SOFTWARE = ["llvmpipe (LLVM 15.0.6, 256 bits)", "softpipe", "Software Rasterizer",
            "Mesa X11 swrast", "SwiftShader Device (Subzero) (0x0000C0DE)",
            "zink Vulkan 1.3(llvmpipe (LLVM 15.0.6, 256 bits) (MESA_LLVMPIPE))",
            "zink (Lavapipe)", "Apple Software Renderer", "Microsoft Basic Render Driver",
            "GDI Generic"]
HARDWARE = ["NVIDIA H100 80GB HBM3/PCIe/SSE2",
            "AMD Radeon RX 7900 XTX (radeonsi, navi31, LLVM 15.0.7, DRM 3.54, 6.5.0)",
            "Mesa Intel(R) UHD Graphics 620 (KBL GT2)", "Apple M2 Pro", "ANGLE (NVIDIA)"]


@pytest.mark.parametrize("renderer", SOFTWARE)
def test_software_renderers_are_recognised(renderer: str) -> None:
    assert is_software_renderer({"GL_RENDERER": renderer, "GL_VENDOR": "x"})
    assert is_software_renderer(SimpleNamespace(info={"GL_RENDERER": renderer}))


@pytest.mark.parametrize("renderer", HARDWARE)
def test_hardware_renderers_are_not_software(renderer: str) -> None:
    # The AMD string names LLVM (its shader compiler), not llvmpipe.
    assert not is_software_renderer({"GL_RENDERER": renderer})
    assert not is_software_renderer(SimpleNamespace(info={"GL_RENDERER": renderer}))


def test_an_unnamed_renderer_counts_as_hardware() -> None:
    assert not is_software_renderer({})
    assert not is_software_renderer(SimpleNamespace(info=None))
    assert not is_software_renderer(SimpleNamespace())


def test_resolution_and_its_notes() -> None:
    soft, hard = {"GL_RENDERER": SOFTWARE[0]}, {"GL_RENDERER": HARDWARE[0]}
    got = resolve_shadow_device("auto", soft, EMBREE)
    assert got.device == "cpu"
    assert "CPU" in got.note and EMBREE in got.note and "llvmpipe" in got.note
    # Without Embree the GLSL tracer is faster than numpy even on llvmpipe.
    got = resolve_shadow_device("auto", soft, "numpy BVH")
    assert got.device == "gpu" and "numpy BVH" in got.note
    got = resolve_shadow_device("auto", hard, EMBREE)
    assert got.device == "gpu" and "NVIDIA H100" in got.note
    for ctx in (soft, hard):
        for tracer in (EMBREE, "numpy BVH"):
            assert resolve_shadow_device("cpu", ctx, tracer).device == "cpu"
            assert resolve_shadow_device("gpu", ctx, tracer).device == "gpu"
    assert "asked for" in resolve_shadow_device("cpu", hard, EMBREE).note
    with pytest.raises(ValueError, match="shadow_device must be one of"):
        resolve_shadow_device("embree", soft, EMBREE)
    assert cpu_tracer_is_fast(EMBREE) and not cpu_tracer_is_fast("numpy BVH")


# ---------------------------------------------------------------------------- sessions

@pytest.fixture(scope="module")
def cache(tmp_path_factory, gl_ctx) -> str:
    """The synthetic scene with an area light too (several light samples per point)."""
    sc = _scene()
    sc.lights.append(Light("Panel", type="AREA", energy=80.0, size=1.5, matrix_world=np.array(
        [[1, 0, 0, -1], [0, 1, 0, 0.5], [0, 0, 1, 2.2], [0, 0, 0, 1.0]])))
    path = str(tmp_path_factory.mktemp("shadow_device") / "cache")
    write_bake(bake(sc, BakeOptions(spp=4), ctx=gl_ctx), path)
    return path


class _Calls:
    """Counts the lights traced by the CPU tracer (the numpy backend's ``trace_light``,
    or the GL backend's ``_cpu_visibility`` on GLSL-made rays) and by the GPU tracer
    (the real ones run)."""

    def __init__(self, monkeypatch) -> None:
        from lightspeed.runtime import gl_backend

        self.cpu = 0
        self.gpu = 0
        numpy_fn = bshade.trace_light
        cpu_fn = gl_backend.GLBackendBase._cpu_visibility
        gpu_fn = shadow_rays.GpuShadowTracer.light_visibility

        def on_numpy(*a, **k):
            self.cpu += 1
            return numpy_fn(*a, **k)

        def cpu(backend, *a, **k):
            self.cpu += 1
            return cpu_fn(backend, *a, **k)

        def gpu(tracer, *a, **k):
            self.gpu += 1
            return gpu_fn(tracer, *a, **k)

        monkeypatch.setattr(bshade, "trace_light", on_numpy)
        monkeypatch.setattr(gl_backend.GLBackendBase, "_cpu_visibility", cpu)
        monkeypatch.setattr(shadow_rays.GpuShadowTracer, "light_visibility", gpu)

    def reset(self) -> None:
        self.cpu = self.gpu = 0


def _agree(a: np.ndarray, b: np.ndarray, what: str) -> None:
    """Images from two shadow tracers agree.

    While the CPU tracer is the numpy BVH the two tracers are bit-equal (the GLSL
    tracer repeats numpy's float32 arithmetic term by term), so are the images.  Embree
    computes its own (watertight) triangle test: a ray within a few ulps of an edge or
    at a grazing angle may go either way, flipping one light sample of one shading
    point.  So: ``max_abs <= 1e-4`` of the image max (the preview's bar), or else at
    most 0.1 % of the pixels (here at most 1 of 48x32) differ by more than that.
    """
    if not cpu_tracer_is_fast(cpu_tracer_name()):
        assert np.array_equal(a, b), f"{what}: numpy BVH and GLSL tracer differ"
        return
    tol = 1e-4 * max(float(np.abs(b[..., :3]).max()), 1e-12)
    diff = np.abs(a - b).max(axis=2)
    bad = int((diff > tol).sum())
    assert diff.max() <= tol or bad <= 1e-3 * diff.size, \
        f"{what}: {bad} of {diff.size} pixels differ by more than {tol:.3g}"


def _edits():
    yield "initial", lambda s: None
    yield "move_key", lambda s: s.set_light("Key", location=(0.4, -1.3, 2.6))
    yield "move_panel", lambda s: s.set_light("Panel", location=(-0.6, 0.2, 2.0), size=1.0)
    yield "colour", lambda s: s.set_light("Key", energy=150.0, color=(1.0, 0.8, 0.6))


def test_cpu_and_gpu_shadow_devices_give_the_same_image_at_every_level(cache, gl_ctx,
                                                                       monkeypatch) -> None:
    calls = _Calls(monkeypatch)
    cpu = Session(cache, backend="gl", ctx=gl_ctx, light_samples=4, shadow_device="cpu")
    gpu = Session(cache, backend="gl", ctx=gl_ctx, light_samples=4, shadow_device="gpu")
    try:
        assert (cpu.shadow_device, gpu.shadow_device) == ("cpu", "gpu")
        assert "shadow rays on the CPU" in cpu.backend_note
        assert "shadow rays on the GPU" in gpu.backend_note
        for name, edit in _edits():
            edit(cpu)
            edit(gpu)
            for level in range(LEVELS):  # coarse first, as refine() does
                calls.reset()
                a = cpu.render(level).image
                traced_cpu = (calls.cpu, calls.gpu)
                calls.reset()
                b = gpu.render(level).image
                traced_gpu = (calls.cpu, calls.gpu)
                # Each session traced (if at all) on its own device only.
                assert traced_cpu[1] == 0 and traced_gpu[0] == 0, (name, level)
                assert traced_cpu[0] == traced_gpu[1], (name, level)
                assert np.isfinite(a).all() and a[..., :3].max() > 0
                _agree(a, b, f"{name} level {level}")
    finally:
        cpu.release()
        gpu.release()


def test_a_moved_light_is_retraced_on_the_chosen_device_coarse_rows_only(cache, gl_ctx,
                                                                        monkeypatch) -> None:
    calls = _Calls(monkeypatch)
    for device in ("cpu", "gpu"):
        s = Session(cache, backend="gl", ctx=gl_ctx, light_samples=4, shadow_device=device)
        try:
            for level in range(LEVELS):
                s.render(level)
            calls.reset()
            passes = s.stats["shadow_passes"]
            s.set_light("Panel", location=(0.3, 0.4, 2.4))
            s.render(0)
            assert s.stats["shadow_passes"] == passes + 1  # the panel's 4x4 prefix only
            assert (calls.cpu, calls.gpu) == ((1, 0) if device == "cpu" else (0, 1))
            coarse = s._visibility("Panel", 0)
            uploaded = [e for e in s._gl._vis_gpu.values() if e[0]() is coarse]
            prefix = [mb.prefix[0] for mb in s.bake.materials]
            # Its rows only: each material's prefix, one row of light samples each.
            row_bytes = 4 * (coarse.shape[1] if coarse.ndim == 2 else 1)
            assert uploaded and all(e[1].size == row_bytes * sum(prefix) for e in uploaded)
            assert all(e[2] == [0, *np.cumsum(prefix)[:-1]] for e in uploaded)
            assert sum(prefix) < s.n
            s.render(3)
            assert s.stats["shadow_passes"] == passes + 2  # then every ray, once
            assert (calls.cpu, calls.gpu) == ((2, 0) if device == "cpu" else (0, 2))
        finally:
            s.release()


def test_auto_takes_the_cpu_on_a_software_gl_device_with_embree(cache, gl_ctx,
                                                                monkeypatch) -> None:
    renderer = gl_device.gl_renderer(gl_ctx)
    if "llvmpipe" in renderer:  # the CI device
        assert is_software_renderer(gl_ctx)
    want = "cpu" if is_software_renderer(gl_ctx) else "gpu"
    # As it is here: Embree when the compiler's CPU tracer is Embree.
    s = Session(cache, backend="gl", ctx=gl_ctx, light_samples=4)
    try:
        embree = (importlib.util.find_spec("embreex") is not None
                  and hasattr(bshade, "cpu_tracer_name"))
        assert s.shadow_device == (want if embree else "gpu"), s.backend_note
        assert s.shadow_device == s._gl.shadow_device
        assert f"shadow rays on the {s.shadow_device.upper()}" in s.backend_note
    finally:
        s.release()
    monkeypatch.setattr(bshade, "cpu_tracer_name", lambda: EMBREE, raising=False)
    s = Session(cache, backend="gl", ctx=gl_ctx, light_samples=4)
    try:
        assert s.shadow_device == want, s.backend_note
        if want == "cpu":
            assert EMBREE in s.backend_note and renderer in s.backend_note
    finally:
        s.release()


def test_the_numpy_backend_traces_on_the_cpu(cache) -> None:
    s = Session(cache, backend="numpy", light_samples=4)
    assert s.shadow_device == "cpu"
    assert s.backend_note.startswith(f"shadow rays on the CPU ({cpu_tracer_name()})")
    s = Session(cache, backend="numpy", light_samples=4, shadow_device="cpu")
    assert s.shadow_device == "cpu"
    with pytest.raises(SessionError, match="needs the GL backend"):
        Session(cache, backend="numpy", shadow_device="gpu")
    with pytest.raises(SessionError, match="shadow_device must be one of"):
        Session(cache, backend="numpy", shadow_device="embree")


def test_the_tiled_backend_traces_on_either_device(cache, gl_ctx, monkeypatch) -> None:
    from lightspeed.compiler.bake.cache_io import load_bake

    calls = _Calls(monkeypatch)
    result = load_bake(cache)
    s = Session(cache, backend="numpy", light_samples=4)
    st = s._lights["Panel"]
    ctx = bshade.shadow_context(s.scene, s.bake, world=True)
    out = {}
    for device in ("cpu", "gpu"):
        tb = TiledGLBackend(result, gl_ctx, budget_bytes=1 << 16, shadow_device=device)
        try:
            assert tb.shadow_device == device
            calls.reset()
            out[device] = tb.visibility(st, s._points, ctx, None)
            assert (calls.cpu > 0, calls.gpu > 0) == (device == "cpu", device == "gpu")
        finally:
            tb.release()
    assert out["cpu"].shape == out["gpu"].shape == (s.n, st.instance.samples)
    same = np.mean(out["cpu"] == out["gpu"])
    assert same == 1.0 if not cpu_tracer_is_fast(cpu_tracer_name()) else same >= 0.999
