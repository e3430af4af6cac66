"""The live relighting worker thread, without Blender and without a GPU.

:class:`~lightspeed.addon.engine.relight.RelightWorker` is driven here with a stand-in
session (``session_factory``) that records what it is asked and can be told to block,
refuse an edit or fail a render, so the worker's own logic is what is tested: the
queue, coalescing several edits into one level-0 render, refinement, error states, the
last good frame staying published, calls, and releasing on the worker thread.  One test
loads a missing cache through the real :class:`~lightspeed.runtime.session.Session`
(numpy backend: no GL).
"""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace as NS
from typing import Any, Callable

import numpy as np
import pytest

from lightspeed.addon.engine.relight import (LEVELS, Frame, RelightWorker, Status,
                                             apply_edit, baked_target, describe,
                                             render_lights, session_kwargs)
from lightspeed.addon.engine.updates import (AddLight, RemoveLight, SetLight,
                                             SetMaterialInput, Target)
from lightspeed.compiler.scene import (Light, Material, Node, NodeTree, SceneSnapshot,
                                       Socket)
from lightspeed.runtime.session import NeedsRebake, SessionError
from tests.support.blocking import BLENDER_MODULES, run_blocked

TIMEOUT = 20.0


def wait_for(pred: Callable[[], bool], what: str, timeout: float = TIMEOUT) -> None:
    """Poll ``pred`` until it holds (fails the test naming ``what`` otherwise)."""
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.005)


# --------------------------------------------------------------------------- stand-ins


def _baked_scene() -> SceneSnapshot:
    node = Node("BSDF", "ShaderNodeBsdfPrincipled",
                inputs=[Socket("Roughness", "Roughness", "VALUE", 0.5)])
    return SceneSnapshot(materials={"M": Material("M", NodeTree("M", nodes=[node]))},
                         lights=[Light("Key", energy=10.0)])


class FakeSession:
    """What the worker uses of a Session, recording every call and its thread."""

    def __init__(self, cache_dir: str, **kwargs: Any) -> None:
        self.cache_dir = cache_dir
        self.kwargs = kwargs
        self.scene = _baked_scene()
        self.backend_note = ""
        self.edits: list[tuple[str, Any]] = []
        self.renders: list[int] = []
        self.render_threads: set[str] = set()
        self.released_on = ""
        self.gate: threading.Event | None = None  # render waits on it when set
        self.rendering = threading.Event()  # set while a render waits at the gate
        self.refuse: dict[str, BaseException] = {}  # light name -> raised by set_light
        self.fail_render: BaseException | None = None
        self.release_gate: threading.Event | None = None
        self.releasing = threading.Event()

    def render(self, level: int) -> NS:
        self.render_threads.add(threading.current_thread().name)
        gate = self.gate
        if gate is not None:
            self.rendering.set()
            gate.wait(TIMEOUT)
            self.rendering.clear()
        if self.fail_render is not None:
            exc, self.fail_render = self.fail_render, None
            raise exc
        self.renders.append(level)
        image = np.full((2, 3, 4), float(level), dtype=np.float64)
        return NS(image=image, level=level, timings={"total_s": 0.001 * (level + 1)})

    def set_light(self, name: str, **props: Any) -> None:
        if name in self.refuse:
            raise self.refuse[name]
        self.edits.append(("set_light", (name, props)))

    def add_light(self, light: Light) -> None:
        self.edits.append(("add_light", light.name))

    def remove_light(self, name: str) -> None:
        self.edits.append(("remove_light", name))

    def set_material_input(self, path: str, value: Any) -> None:
        self.edits.append(("set_material_input", (path, value)))

    def render_lights(self, names: list[str], level: int) -> NS:
        return NS(image=np.full((2, 3, 4), float(len(names))), level=level)

    def release(self) -> None:
        self.released_on = threading.current_thread().name
        if self.release_gate is not None:
            self.releasing.set()
            self.release_gate.wait(TIMEOUT)


class Factory:
    """``session_factory`` for the worker: makes FakeSessions, configured beforehand."""

    def __init__(self, setup: Callable[[FakeSession], None] | None = None) -> None:
        self.sessions: list[FakeSession] = []
        self.setup = setup
        self.fail: BaseException | None = None

    def __call__(self, cache_dir: str, **kwargs: Any) -> FakeSession:
        if self.fail is not None:
            raise self.fail
        s = FakeSession(cache_dir, **kwargs)
        if self.setup is not None:
            self.setup(s)
        self.sessions.append(s)
        return s


def _worker(factory: Factory, **kw: Any) -> RelightWorker:
    return RelightWorker(backend="numpy", session_factory=factory, name="relight-test",
                         **kw).start()


def _settled(w: RelightWorker, cache_dir: str = "cache") -> Callable[[], bool]:
    def done() -> bool:
        f = w.latest()
        return (f is not None and f.final and f.cache_dir == cache_dir
                and w.status.state in ("idle", "needs_rebake", "error"))
    return done


def _target(energy: float = 10.0, rough: float = 0.5) -> Target:
    return Target({"Key": Light("Key", energy=energy)}, {"M.BSDF.Roughness": rough})


# --------------------------------------------------------------------------- bpy-free


def test_relight_imports_with_bpy_blocked() -> None:
    """The worker module imports, and a worker starts and stops, without Blender."""
    proc = run_blocked(f"""
        import lightspeed.addon.engine.relight as r
        w = r.RelightWorker(backend='numpy').start()
        w.stop()
        assert w.status.state == 'stopped'
        loaded = [m for m in sys.modules if m.split('.')[0] in {BLENDER_MODULES!r}]
        assert not loaded, loaded
        print('ok')
    """, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[-1] == "ok"


# --------------------------------------------------------------------------- helpers


def test_apply_edit_dispatches_each_kind_and_refuses_others() -> None:
    s = FakeSession("c")
    apply_edit(s, SetLight("Key", {"energy": 2.0}))
    apply_edit(s, AddLight(Light("New")))
    apply_edit(s, RemoveLight("Old"))
    apply_edit(s, SetMaterialInput("M.BSDF.Roughness", 0.1))
    assert s.edits == [("set_light", ("Key", {"energy": 2.0})), ("add_light", "New"),
                       ("remove_light", "Old"), ("set_material_input",
                                                 ("M.BSDF.Roughness", 0.1))]
    with pytest.raises(TypeError, match="not an edit"):
        apply_edit(s, "energy=2")  # type: ignore[arg-type]


def test_describe_session_kwargs_baked_target_and_light_groups() -> None:
    assert describe(SetLight("Key", {"energy": 1.0, "color": (1, 0, 0)})) == \
        "set Key: color, energy"
    assert describe(AddLight(Light("Rim"))) == "add light Rim"
    assert describe(RemoveLight("Rim")) == "remove light Rim"
    assert describe(SetMaterialInput("M.BSDF.Roughness", 0.2)) == "set M.BSDF.Roughness"
    assert session_kwargs(None) == {} and session_kwargs("") == {}
    assert session_kwargs("maps") == {"shadow_mode": "maps"}
    assert session_kwargs(None, "cpu") == {"shadow_device": "cpu"}
    assert session_kwargs("rays", "gpu") == {"shadow_mode": "rays", "shadow_device": "gpu"}
    baked = baked_target(FakeSession("c"), _target(energy=99.0, rough=0.9))
    assert baked.lights["Key"].energy == 10.0  # what the cache shows, not the target
    assert baked.material_values == {"M.BSDF.Roughness": 0.5}
    assert render_lights(FakeSession("c"), ["A", "B"]).shape == (2, 3, 4)
    assert Frame(np.zeros((1, 1, 4)), LEVELS - 1, {}, 1, "c").final
    assert not Frame(np.zeros((1, 1, 4)), 0, {}, 1, "c").final


# --------------------------------------------------------------------------- worker


def test_load_refines_every_level_and_applies_the_target() -> None:
    """A load renders levels 0..3 on the worker thread; the target's edits are applied."""
    factory = Factory()
    w = _worker(factory, light_samples=8, world_samples=4, shadow_mode="maps")
    try:
        assert w.latest() is None
        w.load("cache", _target(energy=20.0, rough=0.25))
        wait_for(_settled(w), "the load to refine")
        (s,) = factory.sessions
        assert s.kwargs == {"backend": "numpy", "ctx": None, "light_samples": 8,
                            "world_samples": 4, "shadow_mode": "maps"}
        assert s.renders == [0, 1, 2, 3] and s.render_threads == {"relight-test"}
        assert s.edits == [("set_light", ("Key", {"energy": 20.0})),
                           ("set_material_input", ("M.BSDF.Roughness", 0.25))]
        f = w.latest()
        assert f.level == LEVELS - 1 and f.image.dtype == np.float32 and f.serial == 4
        assert float(f.image.max()) == 3.0 and f.timings == {"total_s": 0.004}
        assert f.edit_to_frame_s >= 0.0
        st = w.status
        assert isinstance(st, Status) and st.state == "idle" and st.cache_dir == "cache"
        assert st.edits_applied == 2 and st.edit_log == ["set Key: energy",
                                                         "set M.BSDF.Roughness"]
    finally:
        w.stop()
    assert not w.alive and w.status.state == "stopped"
    assert factory.sessions[0].released_on == "relight-test"


def test_the_shadow_device_reaches_the_session_and_its_note_the_panel() -> None:
    """The scene's shadow device is a Session argument; the Session's note on where
    shadow rays go joins the worker's notes (the status panel's lines)."""
    note = "shadow rays on the CPU (Embree 4 (2 threads)): the GL device is llvmpipe"

    def setup(s: FakeSession) -> None:
        s.backend_note = note

    factory = Factory(setup)
    w = _worker(factory, shadow_device="cpu")
    try:
        w.load("cache", _target())
        wait_for(_settled(w), "the load to refine")
        assert factory.sessions[0].kwargs["shadow_device"] == "cpu"
        assert w.notes == [note]
        w.load("cache", _target(energy=3.0))  # a reload keeps one copy of the note
        wait_for(lambda: len(factory.sessions) == 2 and _settled(w)(), "the reload")
        assert w.notes == [note]
    finally:
        w.stop()


def test_edits_queued_during_a_render_cost_one_level_zero_render() -> None:
    """Edits arriving while a level renders are taken together, then level 0 again."""
    gate = threading.Event()

    def setup(s: FakeSession) -> None:
        s.gate = gate

    factory = Factory(setup)
    w = _worker(factory)
    try:
        w.load("cache", _target())
        wait_for(lambda: bool(factory.sessions) and factory.sessions[0].rendering.is_set(),
                 "the first render")
        s = factory.sessions[0]
        for energy in (11.0, 12.0, 13.0):
            w.submit([SetLight("Key", {"energy": energy})])
        w.submit([])  # nothing: no command at all
        s.gate = None
        gate.set()
        wait_for(lambda: s.renders[-1:] == [3] and w.status.state == "idle",
                 "the edits to refine")
        # Load's level 0; the edits interrupt its refinement: one level 0 and on.
        assert s.renders == [0, 0, 1, 2, 3]
        assert [e[1][1]["energy"] for e in s.edits] == [11.0, 12.0, 13.0]
        assert w.status.edits_applied == 3
    finally:
        gate.set()
        w.stop()


def test_an_edit_after_the_last_level_renders_level_zero_again() -> None:
    factory = Factory()
    w = _worker(factory)
    try:
        w.load("cache", _target())
        wait_for(_settled(w), "the load")
        serial = w.latest().serial
        w.submit([RemoveLight("Key"), AddLight(Light("Key", type="SPOT"))])
        s = factory.sessions[0]
        wait_for(lambda: len(s.renders) == 8 and w.status.state == "idle", "the edit")
        assert s.renders == [0, 1, 2, 3, 0, 1, 2, 3]
        assert w.latest().serial == serial + 4
        assert w.status.edit_log[-2:] == ["remove light Key", "add light Key"]
    finally:
        w.stop()


def test_edits_before_any_cache_are_dropped() -> None:
    factory = Factory()
    w = _worker(factory)
    try:
        w.submit([SetLight("Key", {"energy": 1.0})])
        wait_for(lambda: w.status.state == "idle", "the worker to wait for a cache")
        w.load("cache", _target())
        wait_for(_settled(w), "the load")
        assert factory.sessions[0].edits == [] and w.status.edits_applied == 0
    finally:
        w.stop()


def test_an_edit_that_needs_a_rebake_is_a_state_and_others_still_apply() -> None:
    def setup(s: FakeSession) -> None:
        s.refuse["Key"] = NeedsRebake("light 'Key' changed its shadow linking")

    factory = Factory(setup)
    w = _worker(factory)
    try:
        w.load("cache", _target())
        wait_for(_settled(w), "the load")
        w.submit([SetLight("Key", {"energy": 3.0}), SetMaterialInput("M.BSDF.Roughness", 0.1)])
        s = factory.sessions[0]
        wait_for(lambda: len(s.renders) == 8, "the edit's levels")
        wait_for(_settled(w), "the edit to refine")
        st = w.status
        assert st.state == "needs_rebake" and "shadow linking" in st.message
        assert s.edits == [("set_material_input", ("M.BSDF.Roughness", 0.1))]
        assert st.edits_applied == 1
        assert w.latest().final  # the image keeps refining, the state stays
    finally:
        w.stop()


def test_a_refused_edit_is_an_error_state() -> None:
    def setup(s: FakeSession) -> None:
        s.refuse["Key"] = SessionError("no light named 'Key'")

    factory = Factory(setup)
    w = _worker(factory)
    try:
        w.load("cache", _target(energy=50.0))  # the load's own diff is refused
        wait_for(_settled(w), "the load")
        st = w.status
        assert st.state == "error" and st.message == "edit refused: no light named 'Key'"
        assert st.edits_applied == 0 and w.alive
    finally:
        w.stop()


def test_a_failed_render_keeps_the_last_good_frame_and_the_worker() -> None:
    factory = Factory()
    w = _worker(factory)
    try:
        w.load("cache", _target())
        wait_for(_settled(w), "the load")
        good = w.latest()
        s = factory.sessions[0]
        s.fail_render = RuntimeError("GL out of\nmemory")
        w.submit([SetLight("Key", {"energy": 2.0})])
        wait_for(lambda: w.status.state == "error", "the failure")
        assert w.status.message == "relighting failed: GL out of memory"
        assert w.latest() is good and w.alive
        # The next edit renders again (the worker went on).
        w.submit([SetLight("Key", {"energy": 4.0})])
        wait_for(lambda: w.latest().serial == good.serial + 4, "the next edit's levels")
        assert s.renders == [0, 1, 2, 3, 0, 1, 2, 3]
    finally:
        w.stop()


def test_a_cache_that_cannot_load_is_a_state() -> None:
    factory = Factory()
    factory.fail = OSError("no manifest\nhere")
    w = _worker(factory)
    try:
        w.load("/caches/abc", _target())
        wait_for(lambda: w.status.state == "error", "the load failure")
        st = w.status
        assert st.message == "cannot load the cache /caches/abc: no manifest here"
        assert st.cache_dir == "" and w.latest() is None and w.alive
        with pytest.raises(RuntimeError, match="cannot load"):
            w.call(lambda s: 1).result(TIMEOUT)
    finally:
        w.stop()


def test_a_missing_cache_through_the_real_session_is_a_state(tmp_path) -> None:
    """The default session factory: the runtime's Session's message reaches the status."""
    w = RelightWorker(backend="numpy").start()
    try:
        w.load(str(tmp_path / "nothing"), Target())
        wait_for(lambda: w.status.state == "error", "the load failure")
        st = w.status
        assert "nothing" in st.message and "manifest" in st.message
        assert w.alive and w.latest() is None
        with pytest.raises(RuntimeError):
            w.call(lambda s: 1).result(TIMEOUT)
    finally:
        w.stop()
    assert not w.alive


def test_a_second_load_releases_the_first_session() -> None:
    factory = Factory()
    w = _worker(factory)
    try:
        w.load("a", _target())
        wait_for(_settled(w, "a"), "the first load")
        w.load("b", _target(energy=7.0))
        wait_for(_settled(w, "b"), "the second load")
        first, second = factory.sessions
        assert first.released_on == "relight-test" and second.released_on == ""
        assert second.edits == [("set_light", ("Key", {"energy": 7.0}))]
        assert w.status.cache_dir == "b" and w.latest().cache_dir == "b"
    finally:
        w.stop()
    assert factory.sessions[1].released_on == "relight-test"


def test_call_runs_on_the_worker_and_hands_back_results_and_errors() -> None:
    factory = Factory()
    w = _worker(factory)
    try:
        w.load("cache", _target())
        wait_for(_settled(w), "the load")
        got = w.call(lambda s: (threading.current_thread().name, s.cache_dir))
        assert got.result(TIMEOUT) == ("relight-test", "cache")

        def boom(_s: Any) -> None:
            raise KeyError("no such pass")

        with pytest.raises(KeyError, match="no such pass"):
            w.call(boom).result(TIMEOUT)
        assert w.alive and w.status.state == "idle"  # a caller's error is the caller's
    finally:
        w.stop()


def test_a_call_pending_when_the_worker_stops_fails() -> None:
    """Calls still queued while the worker shuts down get an error, not a hang."""
    gate = threading.Event()

    def setup(s: FakeSession) -> None:
        s.release_gate = gate

    factory = Factory(setup)
    w = _worker(factory)
    stopper = threading.Thread(target=w.stop)
    try:
        w.load("cache", _target())
        wait_for(_settled(w), "the load")
        stopper.start()
        assert factory.sessions[0].releasing.wait(TIMEOUT)
        late = w.call(lambda s: 1)
        gate.set()
        with pytest.raises(RuntimeError, match="worker stopped"):
            late.result(TIMEOUT)
    finally:
        gate.set()
        stopper.join(TIMEOUT)
    assert not w.alive and w.status.state == "stopped"


def test_the_context_is_made_on_the_worker_thread() -> None:
    made_on: list[str] = []
    ctx = object()

    def make() -> object:
        made_on.append(threading.current_thread().name)
        return ctx

    factory = Factory()
    w = RelightWorker(backend="gl", context_factory=make, session_factory=factory,
                      name="relight-gl").start()
    try:
        w.load("cache", _target())
        wait_for(_settled(w), "the load")
        assert made_on == ["relight-gl"] and factory.sessions[0].kwargs["ctx"] is ctx
    finally:
        w.stop()
    # A context from the caller's factory is the caller's: the worker does not release
    # it (a plain object() has no release() and the stop would have failed).
    assert w.status.state == "stopped"


def test_without_a_gl_context_relighting_falls_back_to_numpy() -> None:
    """No OpenGL 4.3 here (macOS stops at 4.1, a headless box may have no EGL): the
    worker relights with the numpy backend, ray-traced shadows on the CPU, and says so."""
    def make() -> object:
        raise RuntimeError("EGL: no display")

    factory = Factory()
    w = RelightWorker(backend="gl", context_factory=make, session_factory=factory,
                      shadow_mode="maps", shadow_device="gpu").start()
    try:
        w.load("cache", _target())
        wait_for(_settled(w), "the load")
        kw = factory.sessions[0].kwargs
        assert kw["backend"] == "numpy" and kw["ctx"] is None
        assert kw.get("shadow_mode", "rays") == "rays" and kw.get("shadow_device") != "gpu"
        assert w.status.state != "error"
        assert any("no OpenGL 4.3 context (EGL: no display)" in n and "numpy" in n
                   for n in w.notes)
    finally:
        w.stop()
    assert not w.alive


def test_the_edit_log_keeps_the_last_twenty() -> None:
    factory = Factory()
    w = _worker(factory)
    try:
        w.load("cache", _target())
        wait_for(_settled(w), "the load")
        w.submit([SetMaterialInput(f"M.BSDF.In{i}", float(i)) for i in range(25)])
        wait_for(lambda: w.status.edits_applied == 25, "the edits")
        log = w.status.edit_log
        assert len(log) == 20 and log[0] == "set M.BSDF.In5" and log[-1] == "set M.BSDF.In24"
        log.clear()  # a copy: the worker's log is not changed
        assert len(w.status.edit_log) == 20
    finally:
        w.stop()


def test_start_is_idempotent_and_stop_before_start_is_harmless() -> None:
    w = RelightWorker(backend="numpy", session_factory=Factory())
    w.stop()  # never started
    assert not w.alive
    w = RelightWorker(backend="numpy", session_factory=Factory())
    assert w.start() is w and w.start() is w and w.alive
    w.stop()
    assert not w.alive and w.status.state == "stopped"
