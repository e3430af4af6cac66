"""The relighting worker: its own EGL context and Session, on a thread of its own.

DESIGN.md section 6: the runtime never uses Blender's GPU context and never makes
another context current on Blender's main thread.  :class:`RelightWorker` creates its
moderngl EGL context *on its thread*, owns the :class:`~lightspeed.runtime.session.Session`
there, and hands finished refinement levels to the main thread as pixels
(:class:`Frame`, a numpy image, under a lock).  Edits arrive through a queue; after an
edit the worker renders level 0 at once, then refines 1..3 while no new edit arrives.

Failures never kill it silently: a failed load, edit or render becomes
:attr:`RelightWorker.status` (state and message, shown in the viewport and the panel)
and the last good frame stays published.  :meth:`RelightWorker.stop` joins the thread;
the Session and the context are released on the worker thread before it ends.

This module does not import bpy.
"""

from __future__ import annotations

import concurrent.futures
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from lightspeed.compiler.bake.shade import WORLD_SAMPLES

from .updates import (AddLight, Edit, RemoveLight, SetLight, SetMaterialInput, Target,
                      diff_targets, material_values)

LEVELS = 4  # 4x4 blocks, 2x2, one entry per pixel, full


@dataclass
class Frame:
    """One finished refinement level, handed to the main thread."""

    image: np.ndarray  # (H, W, 4) float32, scene linear, row 0 at the top
    level: int
    timings: dict[str, float]
    serial: int  # increases with every published frame
    cache_dir: str
    edit_to_frame_s: float = 0.0  # from the edit's arrival to this level on hand

    @property
    def final(self) -> bool:
        """Whether this is the full-quality level."""
        return self.level >= LEVELS - 1


@dataclass
class Status:
    """What the worker is doing, for the viewport overlay and the panel."""

    state: str = "starting"  # starting, loading, rendering, idle, needs_rebake, error, stopped
    message: str = ""
    cache_dir: str = ""
    edits_applied: int = 0
    edit_log: list[str] = field(default_factory=list)  # last edits, newest last


def session_kwargs(shadow_mode: str | None, shadow_device: str | None = None
                   ) -> dict[str, Any]:
    """Keyword arguments for the Session from the render settings (None or "": the
    Session's default)."""
    kw: dict[str, Any] = {"shadow_mode": shadow_mode} if shadow_mode else {}
    if shadow_device:
        kw["shadow_device"] = shadow_device
    return kw


def apply_edit(session: Any, edit: Edit) -> None:
    """Apply one edit to a Session (raises the Session's NeedsRebake / SessionError)."""
    if isinstance(edit, SetLight):
        session.set_light(edit.name, **edit.props)
    elif isinstance(edit, AddLight):
        session.add_light(edit.light)
    elif isinstance(edit, RemoveLight):
        session.remove_light(edit.name)
    elif isinstance(edit, SetMaterialInput):
        session.set_material_input(edit.path, edit.value)
    else:
        raise TypeError(f"not an edit: {edit!r}")


def describe(edit: Edit) -> str:
    """A short readable line for an edit (the panel's edit log)."""
    if isinstance(edit, SetLight):
        return f"set {edit.name}: {', '.join(sorted(edit.props))}"
    if isinstance(edit, AddLight):
        return f"add light {edit.light.name}"
    if isinstance(edit, RemoveLight):
        return f"remove light {edit.name}"
    return f"set {edit.path}"


def baked_target(session: Any, like: Target) -> Target:
    """The target a freshly loaded session shows (its cache's lights and input values)."""
    scene = session.scene
    return Target({lt.name: lt for lt in scene.lights},
                  material_values(scene.materials.values(), like.material_values.keys()))


def render_lights(session: Any, names: list[str], level: int = LEVELS - 1) -> np.ndarray:
    """The image of a subset of lights, without background (a light-group pass)."""
    return session.render_lights(names, level=level).image


class RelightWorker:
    """A thread that owns an EGL context and a Session; see the module docstring."""

    def __init__(self, *, light_samples: int | None = None,
                 world_samples: int = WORLD_SAMPLES,
                 shadow_mode: str | None = None, shadow_device: str | None = None,
                 backend: str = "gl",
                 context_factory: Callable[[], Any] | None = None,
                 session_factory: Callable[..., Any] | None = None,
                 name: str = "lightspeed-relight") -> None:
        """Settings for the Session it will load.

        ``context_factory`` makes the GL context on the worker thread (default: the
        project's EGL context, released by the worker; a context from a factory is the
        caller's to release).  ``session_factory(cache_dir, backend=, ctx=,
        light_samples=, world_samples=, [shadow_mode=], [shadow_device=])`` makes the
        session (default: :class:`lightspeed.runtime.session.Session`).
        ``shadow_device``: "auto", "cpu" or "gpu" (None: the Session's default); the
        session's ``backend_note`` says which it resolved to and is kept in
        :attr:`notes`, which the status panel shows.
        """
        self.light_samples = light_samples
        self.world_samples = world_samples
        self.shadow_mode = shadow_mode
        self.shadow_device = shadow_device
        self.backend = backend
        self._context_factory = context_factory
        self._session_factory = session_factory
        self._queue: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._frame: Frame | None = None
        self._serial = 0
        self._status = Status()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._started = False
        self.notes: list[str] = []  # fallbacks taken (reported in the panel)

    # ---------------------------------------------------------------- main thread API

    def start(self) -> "RelightWorker":
        """Start the thread (idempotent)."""
        if not self._started:
            self._started = True
            self._thread.start()
        return self

    def load(self, cache_dir: str, target: Target) -> None:
        """Relight ``cache_dir`` from now on, showing ``target`` (diffed against the bake)."""
        self._queue.put(("load", cache_dir, target, time.perf_counter()))

    def submit(self, edits: list[Edit]) -> None:
        """Queue edits; level 0 follows as soon as the worker takes them."""
        if edits:
            self._queue.put(("edits", list(edits), time.perf_counter()))

    def call(self, fn: Callable[[Any], Any]) -> concurrent.futures.Future:
        """Run ``fn(session)`` on the worker thread; its result comes back in a Future."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self._queue.put(("call", fn, fut))
        return fut

    def latest(self) -> Frame | None:
        """The newest finished level (None before the first)."""
        with self._lock:
            return self._frame

    @property
    def status(self) -> Status:
        """A copy of the worker's status."""
        with self._lock:
            s = self._status
            return Status(s.state, s.message, s.cache_dir, s.edits_applied,
                          list(s.edit_log))

    @property
    def alive(self) -> bool:
        """Whether the thread runs."""
        return self._thread.is_alive()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the thread and wait for it (GL is released on the worker thread)."""
        if self._started and self._thread.is_alive():
            self._queue.put(("stop",))
            self._thread.join(timeout)
        with self._lock:
            if not self._thread.is_alive():
                self._status.state = "stopped"

    # ---------------------------------------------------------------- worker thread

    def _set(self, state: str, message: str = "", **extra: Any) -> None:
        with self._lock:
            self._status.state = state
            self._status.message = message
            for k, v in extra.items():
                setattr(self._status, k, v)

    def _publish(self, result: Any, cache_dir: str, since: float) -> None:
        with self._lock:
            self._serial += 1
            self._frame = Frame(np.ascontiguousarray(result.image, dtype=np.float32),
                                int(result.level), dict(result.timings), self._serial,
                                cache_dir, time.perf_counter() - since)

    def _make_context(self) -> Any:
        if self._context_factory is not None:
            return self._context_factory()
        from lightspeed.compiler.gl_context import create_context

        return create_context()

    def _gl_or_numpy(self) -> Any:
        """A GL context, or None after falling back to the numpy backend (no OpenGL 4.3
        here, e.g. macOS, which stops at 4.1): relighting goes on on the CPU, and the
        panel says why."""
        try:
            return self._make_context()
        except Exception as exc:  # GLError, or whatever the platform's GL raises
            self.backend = "numpy"
            if self.shadow_mode == "maps":  # maps are GL-only
                self.shadow_mode = "rays"
            if self.shadow_device == "gpu":
                self.shadow_device = "auto"
            note = (f"no OpenGL 4.3 context ({_one_line(exc)}): relighting on the CPU "
                    f"with numpy")
            if note not in self.notes:
                self.notes.append(note)
            return None

    def _run(self) -> None:
        ctx = None
        session = None
        cache_dir = ""
        level = LEVELS  # nothing to refine
        since = time.perf_counter()
        try:
            if self.backend == "gl":
                ctx = self._gl_or_numpy()  # made current on this thread only
            self._set("idle", "waiting for a cache")
            while True:
                block = session is None or level >= LEVELS
                try:
                    cmd = self._queue.get(block=block, timeout=None)
                except queue.Empty:
                    cmd = None
                # Take everything queued: several edits cost one level-0 render.
                cmds = [cmd] if cmd is not None else []
                while True:
                    try:
                        cmds.append(self._queue.get_nowait())
                    except queue.Empty:
                        break
                stop = False
                for c in cmds:
                    kind = c[0]
                    if kind == "stop":
                        stop = True
                    elif kind == "load":
                        session, cache_dir = self._load(session, ctx, c[1], c[2])
                        since = c[3]
                        level = 0 if session is not None else LEVELS
                    elif kind == "edits":
                        if session is not None:
                            self._apply(session, c[1])
                            since = c[2]
                            level = 0
                    elif kind == "call":
                        self._call(session, c[1], c[2])
                if stop:
                    break
                if session is not None and level < LEVELS:
                    try:
                        self._set_state_rendering()
                        result = session.render(level)
                        self._publish(result, cache_dir, since)
                        level += 1
                        if level >= LEVELS:
                            self._set_state_idle()
                    except Exception as exc:  # shown to the user; the worker goes on
                        self._set("error", f"relighting failed: {_one_line(exc)}")
                        traceback.print_exc()
                        level = LEVELS
        except Exception as exc:
            self._set("error", f"relighting stopped: {_one_line(exc)}")
            traceback.print_exc()
        finally:
            if session is not None:
                try:
                    session.release()
                except Exception:  # noqa: BLE001 - releasing must not mask the cause
                    traceback.print_exc()
            if ctx is not None and self._context_factory is None:
                ctx.release()
            # Fail pending calls rather than leave their callers waiting.
            while True:
                try:
                    c = self._queue.get_nowait()
                except queue.Empty:
                    break
                if c[0] == "call" and not c[2].done():
                    c[2].set_exception(RuntimeError("the relighting worker stopped"))
            with self._lock:
                if self._status.state != "error":
                    self._status.state = "stopped"

    def _set_state_rendering(self) -> None:
        with self._lock:
            if self._status.state not in ("needs_rebake", "error"):
                self._status.state = "rendering"

    def _set_state_idle(self) -> None:
        with self._lock:
            if self._status.state == "rendering":
                self._status.state = "idle"
                self._status.message = ""

    def _load(self, old: Any, ctx: Any, cache_dir: str, target: Target) -> tuple[Any, str]:
        factory = self._session_factory
        if factory is None:
            from lightspeed.runtime.session import Session

            factory = Session
        self._set("loading", f"loading {cache_dir}", cache_dir=cache_dir)
        if old is not None:
            old.release()
        try:
            session = factory(cache_dir, backend=self.backend, ctx=ctx,
                              light_samples=self.light_samples,
                              world_samples=self.world_samples,
                              **session_kwargs(self.shadow_mode, self.shadow_device))
            note = getattr(session, "backend_note", "")
            if note and note not in self.notes:
                self.notes.append(note)
        except Exception as exc:
            self._set("error", f"cannot load the cache {cache_dir}: {_one_line(exc)}",
                      cache_dir="")
            return None, ""
        self._set("rendering", "", cache_dir=cache_dir)
        self._apply(session, diff_targets(baked_target(session, target), target))
        return session, cache_dir

    def _apply(self, session: Any, edits: list[Edit]) -> None:
        from lightspeed.runtime.session import NeedsRebake, SessionError

        for e in edits:
            try:
                apply_edit(session, e)
            except NeedsRebake as exc:
                self._set("needs_rebake", str(exc))
            except SessionError as exc:
                self._set("error", f"edit refused: {exc}")
            else:
                with self._lock:
                    self._status.edits_applied += 1
                    self._status.edit_log.append(describe(e))
                    del self._status.edit_log[:-20]

    def _call(self, session: Any, fn: Callable[[Any], Any],
              fut: concurrent.futures.Future) -> None:
        if not fut.set_running_or_notify_cancel():
            return
        if session is None:
            fut.set_exception(RuntimeError(self.status.message or "no cache is loaded"))
            return
        try:
            fut.set_result(fn(session))
        except BaseException as exc:  # handed to the caller
            fut.set_exception(exc)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
