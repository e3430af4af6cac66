"""Client side of bakes: snapshot file, cache directory, the compiler service, progress.

Bakes never run in Blender's process (DESIGN.md section 6).  A bake here is:

1. the scene exported to a :class:`~lightspeed.compiler.scene.SceneSnapshot` (by the
   caller, on the main thread) and saved as a ``.lssnap`` file under the cache root;
2. its cache directory found from the scene key (:func:`updates.scene_key`: the
   content hash without lights and editable values) and the options hash, under the
   cache root (``scene.lightspeed.cache_root``, default ``//lightspeed_cache`` beside
   the .blend, or the temp directory for an unsaved file) -- the same scene always
   finds the same cache again, after a reload, an undo or an add-on reload;
3. a job submitted to the compiler service, started on demand (:class:`ServiceManager`)
   and followed by polling (:class:`BakeJob`), never by blocking the UI.

The options come from ``settings.bake_options`` (the one mapping from the add-on's
properties); :class:`BakeJob` checks them against the bake-options schema first, so a
value out of range fails the job, by name, before a service is asked.
A service that dies is reported (``BakeJob.poll`` returns a failed state with a message)
and started again for the next bake; the service writes caches atomically, so the
previous cache stays whole.  This module does not import bpy.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from lightspeed.compiler.bake.cache import CacheError, options_hash, read_manifest
from lightspeed.compiler.bake.options import OptionError, check_options
from lightspeed.compiler.service.client import (TERMINAL_STATES, Client, ServiceError,
                                                ServiceProcess, start_service)

from .updates import scene_key

DEFAULT_ROOT = "//lightspeed_cache"


def cache_root(setting: str, blend_path: str) -> str:
    """The absolute cache root: ``//`` is the .blend's folder (temp dir when unsaved)."""
    setting = (setting or DEFAULT_ROOT).strip()
    if setting.startswith("//"):
        base = os.path.dirname(os.path.abspath(blend_path)) if blend_path else \
            os.path.join(tempfile.gettempdir())
        return os.path.normpath(os.path.join(base, setting[2:] or "lightspeed_cache"))
    return os.path.abspath(os.path.expanduser(setting))


def cache_dir_for(key: str, options: dict[str, Any], root: str) -> str:
    """The cache directory of a scene key and options under ``root``."""
    return os.path.join(root, f"{key[:20]}-{options_hash(options)[:10]}")


def cache_ready(cache_dir: str) -> bool:
    """Whether a complete cache of the current format is there (checksums: on load)."""
    try:
        return read_manifest(cache_dir).get("kind") == "lightspeed-bake"
    except CacheError:
        return False


def cache_summary(cache_dir: str) -> dict[str, Any]:
    """Statistics and timings of a cache for the panel ({} when there is none)."""
    try:
        m = read_manifest(cache_dir)
    except CacheError:
        return {}
    st = m.get("stats", {})
    return {"resolution": st.get("resolution") or m.get("resolution"),
            "shading_samples": st.get("shading_samples_kept"),
            "ifb_entries": st.get("ifb_entries"),
            "subpixel_samples": st.get("subpixel_samples"),
            "materials": len(st.get("materials", {}) or {}),
            "timings": m.get("timings", {}), "diagnostics": m.get("diagnostics", []),
            "bytes": _dir_bytes(cache_dir)}


def _dir_bytes(path: str) -> int:
    total = 0
    for dirpath, _dirs, files in os.walk(path):
        for f in files:
            try:
                total += os.path.getsize(os.path.join(dirpath, f))
            except OSError:
                pass
    return total


# --------------------------------------------------------------------------- service


def _child_env() -> dict[str, str]:
    """PYTHONPATH for the service: this process's path, so it finds the same packages
    (inside Blender the extension's wheels live on a path Blender adds itself)."""
    paths = [p for p in sys.path if p and os.path.isdir(p)]
    old = os.environ.get("PYTHONPATH", "")
    return {"PYTHONPATH": os.pathsep.join(paths + ([old] if old else []))}


class ServiceManager:
    """Starts the compiler service on demand, restarts it when it died, stops it."""

    def __init__(self, python: str | None = None) -> None:
        self.python = python
        self._proc: ServiceProcess | None = None
        self._lock = threading.Lock()
        self.restarts = 0
        self.last_error = ""

    @property
    def process(self) -> ServiceProcess | None:
        """The running service (None when none was started or it died)."""
        p = self._proc
        return p if p is not None and p.alive() else None

    def client(self) -> Client:
        """A client of a live service, starting one if needed (raises ServiceError)."""
        with self._lock:
            if self._proc is not None and not self._proc.alive():
                tail = self._proc.log_tail(400)
                self.last_error = (f"the compiler service (pid {self._proc.pid}) had stopped"
                                   + (f": {tail.splitlines()[-1]}" if tail else ""))
                self._proc.stop(timeout=1.0)
                self._proc = None
                self.restarts += 1
            if self._proc is None:
                self._proc = start_service(python=self.python, env=_child_env())
            return self._proc.client()

    def stop(self) -> None:
        """Stop the service (its jobs are cancelled; caches stay whole)."""
        with self._lock:
            if self._proc is not None:
                self._proc.stop()
                self._proc = None


# --------------------------------------------------------------------------- jobs


@dataclass
class JobState:
    """A bake job as the add-on shows it."""

    state: str  # queued, running, done, failed, cancelled
    progress: float = 0.0
    stage: str = ""
    message: str = ""
    result: dict[str, Any] = field(default_factory=dict)

    @property
    def finished(self) -> bool:
        """Whether the job is over (done, failed or cancelled)."""
        return self.state in TERMINAL_STATES


class BakeJob:
    """One bake submitted to the service; polled, never waited on from the UI."""

    def __init__(self, manager: ServiceManager, snapshot: Any, options: dict[str, Any],
                 cache_dir: str, key: str) -> None:
        self.manager = manager
        self.options = options
        self.cache_dir = cache_dir
        self.key = key
        self.job_id = ""
        self.started = time.monotonic()
        self._client: Client | None = None
        self._state = JobState("queued", stage="exporting")
        root = os.path.dirname(cache_dir)
        snaps = os.path.join(root, ".snapshots")
        self.snapshot_path = os.path.join(snaps, os.path.basename(cache_dir) + ".lssnap")
        try:
            # The schema's check, before anything is written or started: a bad value
            # (a script can store one past Blender's clamping) fails this bake by name.
            check_options(options)
        except OptionError as exc:
            self._finish(JobState("failed", message=f"bake not started: {exc}"))
            return
        os.makedirs(snaps, exist_ok=True)
        snapshot.save(self.snapshot_path)
        try:
            self._client = manager.client()
            self.job_id = self._client.submit_bake(self.snapshot_path, cache_dir, options)
            self._state = JobState("queued", stage="submitted")
        except ServiceError as exc:
            self._finish(JobState("failed", message=f"bake not started: {exc}"))

    @property
    def state(self) -> JobState:
        """The last polled state."""
        return self._state

    def poll(self) -> JobState:
        """Ask the service once; a dead service becomes a failed state with a message."""
        if self._state.finished or self._client is None:
            return self._state
        try:
            st = self._client.job(self.job_id)
        except ServiceError as exc:
            self._finish(JobState("failed", message=f"the compiler service stopped during the "
                                  f"bake ({exc}); press Bake to start it again"))
            return self._state
        self._state = JobState(str(st.get("state", "")), float(st.get("progress") or 0.0),
                               str(st.get("stage") or ""),
                               str(st.get("error") or st.get("message") or ""),
                               dict(st.get("result") or {}))
        if self._state.finished:
            if self._state.state == "done" and not cache_ready(self.cache_dir):
                self._state = JobState("failed", message=f"the service reported success but "
                                       f"{self.cache_dir} holds no cache; bake again")
            self._finish(self._state)
        return self._state

    def wait(self, timeout: float | None = None, poll: float = 0.1,
             on_progress: Callable[[JobState], None] | None = None,
             test_break: Callable[[], bool] | None = None) -> JobState:
        """Block until the job ends (final renders and scripts only; never the UI).

        ``test_break()`` returning True cancels the job.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        last = None
        while True:
            st = self.poll()
            now = (st.state, st.stage, st.progress)
            if on_progress is not None and now != last:
                on_progress(st)
            last = now
            if st.finished:
                return st
            if test_break is not None and test_break():
                self.cancel()
                return self._state
            if deadline is not None and time.monotonic() > deadline:
                self.cancel()
                self._state = JobState("failed", message=f"the bake took longer than "
                                       f"{timeout:g} s and was cancelled")
                return self._state
            time.sleep(poll)

    def cancel(self) -> None:
        """Cancel the job (the previous cache stays whole)."""
        if self._state.finished or self._client is None or not self.job_id:
            return
        try:
            self._client.cancel(self.job_id)
        except ServiceError:
            pass
        self._finish(JobState("cancelled", message="bake cancelled"))

    def _finish(self, st: JobState) -> None:
        self._state = st
        try:
            os.unlink(self.snapshot_path)
        except OSError:
            pass


def submit(manager: ServiceManager, snapshot: Any, options: dict[str, Any], root: str
           ) -> BakeJob:
    """Submit a bake of ``snapshot`` into its cache directory under ``root``."""
    key = scene_key(snapshot, options.get("dynamic", ()))
    cache_dir = cache_dir_for(key, options, root)
    os.makedirs(root, exist_ok=True)
    return BakeJob(manager, snapshot, options, cache_dir, key)


#: The add-on's one service (started on the first bake, stopped on unregister).
SERVICE = ServiceManager()
