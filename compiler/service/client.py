"""Client of the compiler service (``lightspeed serve``): what the Blender add-on uses.

Standard library only (no bpy, no numpy), so it imports cheaply inside Blender.  The
add-on starts a service with :func:`start_service` (it owns the returned
:class:`ServiceProcess`), submits bakes with :meth:`Client.submit_bake` and follows
them with :meth:`Client.job` or :meth:`Client.wait`.  Every failure, including a dead
service, raises :class:`ServiceError` with a message that says what to do.

Protocol: HTTP/1.1 with JSON bodies on ``127.0.0.1``; every request carries the
session token in the ``X-Lightspeed-Token`` header.  See ``service.py`` for the
endpoints and the job states.
"""

from __future__ import annotations

import http.client
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Callable
from urllib.parse import quote, urlsplit

TOKEN_HEADER = "X-Lightspeed-Token"
TERMINAL_STATES = ("done", "failed", "cancelled")
_RESTART_HINT = "it will be restarted on the next bake"


class ServiceError(RuntimeError):
    """Any failure talking to (or starting) the compiler service; the message says what
    to do.  ``status`` is the HTTP status when the service answered, else None."""

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


class Client:
    """Talks to one running service (``url`` as printed by the service, its token)."""

    def __init__(self, url: str, token: str, timeout: float = 10.0) -> None:
        parts = urlsplit(url)
        if parts.scheme != "http" or not parts.hostname or not parts.port:
            raise ServiceError(f"service url '{url}' is not http://HOST:PORT; use the url "
                               f"the service printed when it started")
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = float(timeout)
        self._host, self._port = parts.hostname, parts.port

    # ---- transport

    def _request(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        data = json.dumps(body).encode() if body is not None else None
        headers = {TOKEN_HEADER: self.token, "Accept": "application/json"}
        if data is not None:
            headers["Content-Type"] = "application/json"
        conn = http.client.HTTPConnection(self._host, self._port, timeout=self.timeout)
        try:
            conn.request(method, path, body=data, headers=headers)
            resp = conn.getresponse()
            raw = resp.read()
        except (OSError, http.client.HTTPException) as exc:
            raise ServiceError(f"the Lightspeed compiler service is not running ({self.url}: "
                               f"{type(exc).__name__}: {exc}); {_RESTART_HINT}") from exc
        finally:
            conn.close()
        try:
            doc = json.loads(raw.decode() or "null")
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ServiceError(f"the compiler service at {self.url} sent a reply that is "
                               f"not JSON (HTTP {resp.status}); is another program using "
                               f"this port? Restart the service", resp.status) from exc
        if resp.status >= 400:
            msg = doc.get("error") if isinstance(doc, dict) else None
            raise ServiceError(f"compiler service: {msg or f'HTTP {resp.status}'}",
                               resp.status)
        return doc

    # ---- endpoints

    def ping(self) -> dict[str, Any]:
        """Version, pid and job counts of the service."""
        return self._request("GET", "/ping")

    def submit_bake(self, scene: str, cache: str, options: dict[str, Any] | None = None) -> str:
        """Queue a bake of ``scene`` into the cache directory ``cache``; returns the job id.

        Paths are made absolute here (the service has its own working directory).  An
        older job for the same cache is cancelled: only the newest bake of a cache runs.
        ``options`` holds BakeOptions fields (see ``service.OPTION_FIELDS``).
        """
        body = {"kind": "bake", "scene": os.path.abspath(os.fspath(scene)),
                "cache": os.path.abspath(os.fspath(cache)), "options": options or {}}
        return str(self._request("POST", "/jobs", body)["id"])

    def job(self, job_id: str) -> dict[str, Any]:
        """The job's state (see ``service.Job.to_json``)."""
        return self._request("GET", f"/jobs/{quote(job_id, safe='')}")

    def jobs(self) -> list[dict[str, Any]]:
        """Every job the service remembers, oldest first."""
        return list(self._request("GET", "/jobs")["jobs"])

    def cancel(self, job_id: str) -> dict[str, Any]:
        """Cancel a job (its bake process is killed; the previous cache stays whole);
        returns its state.  A finished job is returned unchanged."""
        return self._request("POST", f"/jobs/{quote(job_id, safe='')}/cancel", {})

    def wait(self, job_id: str, timeout: float | None = None, poll: float = 0.1,
             on_progress: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
        """Poll until the job is done, failed or cancelled and return its state (the
        caller checks ``state``); ``on_progress(state)`` is called whenever stage or
        progress change.  ServiceError after ``timeout`` seconds (the job keeps going)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        last: tuple[Any, ...] | None = None
        while True:
            st = self.job(job_id)
            now = (st.get("state"), st.get("stage"), st.get("progress"))
            if on_progress is not None and now != last:
                on_progress(st)
            last = now
            if st.get("state") in TERMINAL_STATES:
                return st
            if deadline is not None and time.monotonic() >= deadline:
                raise ServiceError(f"job {job_id} is still {st.get('state')} "
                                   f"({st.get('stage')}) after {timeout:g} s; wait longer or "
                                   f"cancel it")
            time.sleep(poll)

    def shutdown(self) -> None:
        """Ask the service to cancel its jobs and exit."""
        self._request("POST", "/shutdown", {})


class ServiceProcess:
    """A service started by :func:`start_service`; the caller owns it and stops it."""

    def __init__(self, proc: subprocess.Popen, url: str, token: str, pid: int,
                 log_path: str) -> None:
        self.proc = proc
        self.url = url
        self.token = token
        self.pid = pid
        self.log_path = log_path  # the service's stderr

    def client(self, timeout: float = 10.0) -> Client:
        """A client for this service."""
        return Client(self.url, self.token, timeout)

    def alive(self) -> bool:
        """Whether the service process is still running."""
        return self.proc.poll() is None

    def log_tail(self, limit: int = 4000) -> str:
        """The end of the service's stderr log."""
        return _tail(self.log_path, limit)

    def stop(self, timeout: float = 5.0) -> None:
        """Shut down: a shutdown request, then terminate, then kill; the log is removed
        when the service exits cleanly."""
        if self.alive():
            try:
                self.client(timeout=min(timeout, 5.0)).shutdown()
            except ServiceError:
                pass
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.terminate()
                try:
                    self.proc.wait(2.0)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(5.0)
        for f in (self.proc.stdin, self.proc.stdout):
            if f is not None:
                f.close()
        if self.proc.returncode == 0:
            try:
                os.unlink(self.log_path)
            except OSError:
                pass


def _tail(path: str, limit: int) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - limit))
            return f.read().decode(errors="replace").strip()
    except OSError:
        return ""


def start_service(python: str | None = None, shader_cache: str | None = None,
                  timeout: float = 30.0, env: dict[str, str] | None = None,
                  max_jobs: int | None = None) -> ServiceProcess:
    """Start ``python -m lightspeed.compiler.service.server --port 0`` and wait for its line.

    ``python`` defaults to this interpreter (inside Blender pass the interpreter that has
    the lightspeed package); ``env`` entries are added to this process's environment.
    The service exits by itself when this process dies (it watches its stdin, which
    the returned object holds open).  Its stderr goes to a log file (``log_path``).
    """
    cmd = [python or sys.executable, "-m", "lightspeed.compiler.service.server", "--port", "0",
           "--watch-stdin"]
    if shader_cache:
        cmd += ["--shader-cache", os.path.abspath(shader_cache)]
    if max_jobs is not None:
        cmd += ["--max-jobs", str(int(max_jobs))]
    full_env = dict(os.environ)
    full_env.update(env or {})
    fd, log_path = tempfile.mkstemp(prefix="lightspeed-service-", suffix=".log")
    try:
        with os.fdopen(fd, "wb") as log:
            proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    stderr=log, env=full_env, close_fds=True)
    except OSError as exc:
        os.unlink(log_path)
        raise ServiceError(f"cannot start the compiler service with '{cmd[0]}' ({exc}); "
                           f"check the Python interpreter path in the add-on preferences"
                           ) from exc
    line: list[bytes] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    if not line or not line[0]:
        if reader.is_alive():
            proc.kill()
        proc.wait(10.0)
        why = (f"it exited with status {proc.returncode}" if not reader.is_alive()
               else f"it printed nothing within {timeout:g} s")
        tail = _tail(log_path, 2000)
        os.unlink(log_path)  # what it said is in the message
        raise ServiceError(f"the compiler service did not start ({why}): {tail or '(no output)'}"
                           f"; check that '{cmd[0]}' has the lightspeed package installed")
    try:
        info = json.loads(line[0])
        url, token, pid = str(info["url"]), str(info["token"]), int(info["pid"])
    except (ValueError, KeyError, TypeError) as exc:
        proc.kill()
        proc.wait(10.0)
        os.unlink(log_path)
        raise ServiceError(f"the compiler service printed {line[0][:200]!r} instead of its "
                           f"address; is '{cmd[0]}' the right interpreter?") from exc
    return ServiceProcess(proc, url, token, pid, log_path)
