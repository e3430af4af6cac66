"""The compiler service (``lightspeed serve``): bakes for the Blender add-on, out of
Blender's process.

HTTP/1.1 with JSON bodies (``http.server.ThreadingHTTPServer``), bound to a loopback
address only.  On start it prints one line on stdout,
``{"url": "http://127.0.0.1:PORT", "token": "...", "pid": N}``, and serves.  Every
request must come from a loopback peer (else 403) and carry the session token in the
``X-Lightspeed-Token`` header (else 401).

Endpoints::

    GET  /ping               {"service", "version", "pid", "jobs": {state: count}, ...}
    POST /jobs               submit {"kind": "bake", "scene", "cache", "options"} -> job
    GET  /jobs               {"jobs": [job, ...]} oldest first
    GET  /jobs/<id>          job
    POST /jobs/<id>/cancel   kill its bake process -> job (a finished job is unchanged)
    POST /shutdown           cancel every job and exit

A job (:meth:`Job.to_json`) is ``queued``, ``running``, ``done``, ``failed`` or
``cancelled``.  Each bake runs in its own process (``job``), so a crash there
(exception, MemoryError, segfault, kill) marks the job ``failed`` with the error text and
the service keeps serving.  One job per cache directory at a time: a new submission for
a cache cancels the older job (the add-on re-bakes whenever the camera moves; only the
newest matters) and starts once that job's process has exited.  At most ``max_jobs``
bakes run at once (default 1); the others wait, in submission order.  One spare bake
process is kept started (it has imported the baker and made its GL context), so a job
does not wait for Python and the GL driver to start.

Compiled materials are reused across bakes through ``shader_cache`` (directory:
``--shader-cache``, else ``$LIGHTSPEED_SHADER_CACHE``, else ``~/.cache/lightspeed/shaders``).
The client side (what the add-on imports) is ``client``.
"""

from __future__ import annotations

import argparse
import hmac
import ipaddress
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from .. import __version__
from ..bake.options import SCHEMA, OptionError, check_options
from .client import TOKEN_HEADER, TERMINAL_STATES, ServiceError

SCENE_EXTENSIONS = (".blend", ".usd", ".usda", ".usdc", ".lssnap")
MAX_BODY = 1 << 20
KEEP_FINISHED = 200  # finished jobs remembered for GET /jobs
STDERR_TAIL = 8000  # characters of a bake process's stderr kept for the error text

#: BakeOptions fields a job may set: every field of the one schema (bake/options.py).
OPTION_FIELDS = tuple(spec.name for spec in SCHEMA)


class RequestError(Exception):
    """A bad request: HTTP ``status`` and a message naming the field."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


# --------------------------------------------------------------------------- validation


def validate_options(options: Any) -> dict[str, Any]:
    """Check a job's ``options`` (BakeOptions fields) against the bake-options schema.

    Returns them JSON-shaped (lists, floats); a bad one is a RequestError (400) with the
    schema's message, e.g. ``options.spp: -3 is outside 1..4096``.
    """
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise RequestError(400, f"options: expected an object, got {type(options).__name__}")
    try:
        checked = check_options(options, OPTION_FIELDS)
    except OptionError as exc:
        raise RequestError(400, f"options.{exc}") from None
    # Tuples become lists: the options travel on as JSON (job line, API, cache key).
    return {k: list(v) if isinstance(v, tuple) else v for k, v in checked.items()}


def validate_job(body: Any) -> dict[str, Any]:
    """Check a job submission; returns ``{"kind", "scene", "cache", "options"}``."""
    if not isinstance(body, dict):
        raise RequestError(400, "the request body must be a JSON object")
    unknown = sorted(set(body) - {"kind", "scene", "cache", "options"})
    if unknown:
        raise RequestError(400, f"{unknown[0]}: unknown field (expected kind, scene, cache, "
                                f"options)")
    kind = body.get("kind", "bake")
    if kind != "bake":
        raise RequestError(400, f"kind: unknown job kind {kind!r} (expected \"bake\")")
    paths = {}
    for name in ("scene", "cache"):
        v = body.get(name)
        if not isinstance(v, str) or not v:
            raise RequestError(400, f"{name}: expected a path, got {v!r}")
        if not os.path.isabs(v):
            raise RequestError(400, f"{name}: '{v}' is not an absolute path (the service has "
                                    f"its own working directory)")
        paths[name] = os.path.normpath(v)
    scene, cache = paths["scene"], paths["cache"]
    ext = os.path.splitext(scene)[1].lower()
    if ext not in SCENE_EXTENSIONS:
        raise RequestError(400, f"scene: '{scene}' has an unknown extension '{ext}' "
                                f"(expected {', '.join(SCENE_EXTENSIONS)})")
    if not os.path.isfile(scene):
        raise RequestError(400, f"scene: '{scene}' does not exist; save or export it first")
    if os.path.exists(cache) and not os.path.isdir(cache):
        raise RequestError(400, f"cache: '{cache}' exists and is not a directory")
    if os.path.realpath(cache) == os.path.realpath(scene):
        raise RequestError(400, "cache: must not be the scene file")
    return {"kind": "bake", "scene": scene, "cache": cache,
            "options": validate_options(body.get("options"))}


def check_loopback(host: str) -> str:
    """The address to bind for ``host``; ServiceError unless it is a loopback address."""
    addr = "127.0.0.1" if host == "localhost" else host
    try:
        ok = ipaddress.ip_address(addr).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise ServiceError(f"--host {host}: the compiler service binds loopback addresses "
                           f"only (127.0.0.1 or ::1); it must not be reachable from other "
                           f"machines")
    return addr


def peer_is_loopback(client_address: Any) -> bool:
    """Whether a connection's peer (``client_address`` of a request) is loopback."""
    try:
        host = client_address[0] if isinstance(client_address, tuple) else client_address
        ip = ipaddress.ip_address(str(host).split("%", 1)[0])
    except (ValueError, IndexError, TypeError):
        return False
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback


# --------------------------------------------------------------------------- jobs


@dataclass
class Job:
    """One bake job and what is known about it."""

    id: str
    request: dict[str, Any]
    kind: str = "bake"
    state: str = "queued"
    stage: str = "queued"
    progress: float = 0.0
    message: str = ""
    error: str | None = None
    result: dict[str, Any] | None = None
    created: float = field(default_factory=time.time)
    started: float | None = None
    finished: float | None = None
    proc: subprocess.Popen | None = None
    alive: bool = False  # its bake process is running
    cancel_reason: str = ""
    stderr: deque = field(default_factory=lambda: deque(maxlen=200))
    outcome: dict[str, Any] | None = None  # the child's result or error line

    @property
    def cache_key(self) -> str:
        """Identity of the job's cache directory."""
        return os.path.realpath(self.request["cache"])

    def to_json(self) -> dict[str, Any]:
        """The job's state as the API returns it."""
        return {"id": self.id, "kind": self.kind, "state": self.state, "stage": self.stage,
                "progress": self.progress, "message": self.message, "error": self.error,
                "result": self.result, "created": self.created, "started": self.started,
                "finished": self.finished, "scene": self.request["scene"],
                "cache": self.request["cache"], "options": self.request["options"],
                "pid": self.proc.pid if self.proc is not None and self.alive else None}


def _kill(proc: subprocess.Popen) -> None:
    """SIGKILL a bake process and its process group (what it started)."""
    if proc.returncode is not None:
        return  # already reaped: its pid may belong to someone else now
    try:
        if os.name == "posix":
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            proc.kill()
    except OSError:
        pass


def _signal_text(code: int) -> str:
    try:
        return f"signal {signal.Signals(-code).name}"
    except ValueError:
        return f"signal {-code}"


class Service:
    """Jobs, their processes and the scheduler (thread-safe; the HTTP layer calls it)."""

    def __init__(self, shader_cache: str | None = None, max_jobs: int = 1,
                 python: str | None = None, prestart: bool = True) -> None:
        from .shader_cache import default_dir

        if max_jobs < 1:
            raise ServiceError(f"--max-jobs {max_jobs}: must be at least 1")
        self.token = secrets.token_urlsafe(32)
        self.shader_cache = os.path.abspath(shader_cache) if shader_cache else default_dir()
        self.max_jobs = max_jobs
        self.python = python or sys.executable
        self.started = time.time()
        self._jobs: dict[str, Job] = {}
        self._order: list[str] = []
        self._lock = threading.Condition()
        self._closing = False
        self.prestart = prestart
        self._spare: subprocess.Popen | None = None
        if prestart:
            self._spare = self._spawn()

    # ---- queries

    def ping(self) -> dict[str, Any]:
        """Version, pid and job counts."""
        with self._lock:
            counts: dict[str, int] = {}
            for j in self._jobs.values():
                counts[j.state] = counts.get(j.state, 0) + 1
        return {"service": "lightspeed", "version": __version__, "pid": os.getpid(),
                "jobs": counts, "max_jobs": self.max_jobs, "shader_cache": self.shader_cache,
                "uptime_s": time.time() - self.started}

    def job(self, job_id: str) -> dict[str, Any]:
        """One job's state (RequestError 404 if unknown)."""
        with self._lock:
            j = self._jobs.get(job_id)
            if j is None:
                raise RequestError(404, f"no job '{job_id}' (finished jobs are forgotten after "
                                        f"{KEEP_FINISHED} newer ones, and on a restart)")
            return j.to_json()

    def jobs(self) -> list[dict[str, Any]]:
        """Every remembered job, oldest first."""
        with self._lock:
            return [self._jobs[i].to_json() for i in self._order]

    # ---- changes

    def submit(self, body: Any) -> dict[str, Any]:
        """Validate and queue a job; older jobs for the same cache are cancelled."""
        request = validate_job(body)
        with self._lock:
            if self._closing:
                raise RequestError(503, "the service is shutting down; start a new one")
            job = Job(id=uuid.uuid4().hex[:12], request=request)
            victims = [j for j in self._jobs.values() if j.cache_key == job.cache_key
                       and j.state in ("queued", "running")]
            self._jobs[job.id] = job
            self._order.append(job.id)
            for v in victims:
                self._cancel_locked(v, f"superseded by job {job.id}")
            deadline = time.monotonic() + 5.0  # a killed bake exits in milliseconds
            while any(v.alive for v in victims) and time.monotonic() < deadline:
                self._lock.wait(0.05)
            self._forget_old_locked()
            self._schedule_locked()
            return job.to_json()

    def cancel(self, job_id: str, reason: str = "cancelled", wait: float = 5.0
               ) -> dict[str, Any]:
        """Cancel a job: dequeue it, or kill its process and wait for it to exit."""
        with self._lock:
            j = self._jobs.get(job_id)
            if j is None:
                raise RequestError(404, f"no job '{job_id}'")
            self._cancel_locked(j, reason)
            deadline = time.monotonic() + wait
            while j.alive and time.monotonic() < deadline:
                self._lock.wait(0.05)
            return j.to_json()

    def close(self) -> None:
        """Cancel everything and wait (briefly) for the bake processes to exit."""
        with self._lock:
            self._closing = True
            for j in list(self._jobs.values()):
                self._cancel_locked(j, "the service shut down")
            self._drop_spare_locked()
            deadline = time.monotonic() + 5.0
            while any(j.alive for j in self._jobs.values()) and time.monotonic() < deadline:
                self._lock.wait(0.05)

    # ---- internals (lock held)

    def _cancel_locked(self, j: Job, reason: str) -> None:
        if j.state in TERMINAL_STATES:
            return
        if j.state == "queued":
            self._finish_locked(j, "cancelled", message=reason)
            return
        j.cancel_reason = reason
        j.message = f"cancelling: {reason}"
        if j.proc is not None and j.alive:
            _kill(j.proc)  # the cache is written atomically: the old one stays whole

    def _finish_locked(self, j: Job, state: str, message: str = "",
                       error: str | None = None) -> None:
        j.state = state
        j.stage = state
        j.message = message
        j.error = error
        j.finished = time.time()
        if state == "done":
            j.progress = 1.0
        self._lock.notify_all()

    def _forget_old_locked(self) -> None:
        done = [i for i in self._order if self._jobs[i].state in TERMINAL_STATES]
        for i in done[:max(0, len(done) - KEEP_FINISHED)]:
            self._order.remove(i)
            del self._jobs[i]

    def _schedule_locked(self) -> None:
        if self._closing:
            return
        running = sum(1 for j in self._jobs.values() if j.alive)
        busy = {j.cache_key for j in self._jobs.values() if j.alive}
        for i in self._order:
            if running >= self.max_jobs:
                break
            j = self._jobs[i]
            if j.state != "queued" or j.cache_key in busy:
                continue
            self._start_locked(j)
            running += 1
            busy.add(j.cache_key)

    def _spawn(self) -> subprocess.Popen:
        """A bake process; it imports the baker, then waits for its job on stdin."""
        cmd = [self.python, "-m", "lightspeed.compiler.service.job",
               "--shader-cache", self.shader_cache]
        # Its own process group, so a kill also ends what it started (Blender for a .blend).
        return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, close_fds=True,
                                start_new_session=os.name == "posix")

    def _drop_spare_locked(self) -> None:
        if self._spare is not None:
            _kill(self._spare)
            self._spare.wait()
            for f in (self._spare.stdin, self._spare.stdout, self._spare.stderr):
                f.close()
            self._spare = None

    def _start_locked(self, j: Job) -> None:
        j.started = time.time()
        try:
            if self._spare is not None and self._spare.poll() is None:
                j.proc, self._spare = self._spare, None
            else:
                self._drop_spare_locked()
                j.proc = self._spawn()
            if self.prestart:
                self._spare = self._spawn()  # warms up while this job runs
        except OSError as exc:
            self._finish_locked(j, "failed", error=f"cannot start the bake process "
                                                   f"({exc}); check the service's Python")
            return
        j.alive = True
        j.state = "running"
        j.stage = "starting"
        try:
            j.proc.stdin.write((json.dumps(j.request) + "\n").encode())
            j.proc.stdin.flush()  # kept open: closing it tells the job to stop
        except OSError:
            pass  # it died at once: the reader reports why
        threading.Thread(target=self._drain_stderr, args=(j,), daemon=True).start()
        threading.Thread(target=self._follow, args=(j,), daemon=True).start()

    # ---- per-job threads

    def _drain_stderr(self, j: Job) -> None:
        for raw in j.proc.stderr:
            line = raw.decode(errors="replace").rstrip()
            j.stderr.append(line)
            print(f"[job {j.id}] {line}", file=sys.stderr, flush=True)

    def _follow(self, j: Job) -> None:
        """Read the job's progress lines until its process ends, then settle its state."""
        t0 = time.perf_counter()
        for raw in j.proc.stdout:
            try:
                ev = json.loads(raw)
            except ValueError:
                continue
            with self._lock:
                if ev.get("event") == "progress" and j.state == "running":
                    j.stage = str(ev.get("stage", ""))
                    j.progress = max(j.progress, min(1.0, float(ev.get("progress", 0.0))))
                elif ev.get("event") in ("result", "error"):
                    j.outcome = ev
        code = j.proc.wait()
        wall = time.perf_counter() - t0
        for f in (j.proc.stdin, j.proc.stdout):
            try:
                f.close()
            except OSError:
                pass
        time.sleep(0.02)  # let the stderr drain catch the last lines of a crash
        with self._lock:
            j.alive = False
            out = j.outcome or {}
            if code == 0 and out.get("event") == "result":  # finished before any cancel
                out = dict(out)
                out.pop("event")
                out.setdefault("timings", {})["process_s"] = wall
                j.result = out
                self._finish_locked(j, "done", message=f"baked in {wall:.2f} s")
            elif j.cancel_reason:
                self._finish_locked(j, "cancelled", message=j.cancel_reason)
            elif out.get("event") == "error":
                self._finish_locked(j, "failed", error=str(out.get("error")),
                                    message="the bake failed")
            else:
                how = _signal_text(code) if code < 0 else f"exit status {code}"
                tail = "\n".join(list(j.stderr)[-20:])[-STDERR_TAIL:]
                self._finish_locked(j, "failed", message="the bake process crashed",
                                    error=f"the bake process died ({how}) during "
                                          f"'{j.stage}'" + (f": {tail}" if tail else ""))
            self._schedule_locked()


# --------------------------------------------------------------------------- HTTP


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    service: Service


class Handler(BaseHTTPRequestHandler):
    """Routes requests to the :class:`Service`; JSON in and out."""

    protocol_version = "HTTP/1.1"
    server_version = f"lightspeed-service/{__version__}"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib name
        """Quiet: the add-on polls often."""

    def check_request(self) -> None:
        """403 unless the peer is loopback, 401 unless the token matches."""
        if not peer_is_loopback(self.client_address):
            raise RequestError(403, "the compiler service accepts loopback connections only")
        given = self.headers.get(TOKEN_HEADER, "")
        if not hmac.compare_digest(given.encode(), self.server.service.token.encode()):
            raise RequestError(401, f"missing or wrong {TOKEN_HEADER} header; use the token "
                                    f"the service printed when it started")

    def _send(self, status: int, doc: Any) -> None:
        body = json.dumps(doc).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _body(self) -> Any:
        try:
            n = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            raise RequestError(400, "bad Content-Length") from None
        if n < 0 or n > MAX_BODY:
            raise RequestError(413, f"request body over {MAX_BODY} bytes")
        raw = self.rfile.read(n) if n else b""
        if not raw:
            return None
        try:
            return json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RequestError(400, f"the request body is not JSON ({exc})") from None

    def _handle(self, method: str) -> None:
        try:
            self.check_request()
            body = self._body() if method == "POST" else None
            self._send(*self._route(method, self.path.split("?", 1)[0].rstrip("/") or "/",
                                    body))
        except RequestError as exc:
            self.close_connection = exc.status in (401, 403, 413)
            self._send(exc.status, {"error": str(exc), "status": exc.status})
        except Exception as exc:  # noqa: BLE001 - a handler bug must not kill the service
            print(f"service: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            self._send(500, {"error": f"internal error: {type(exc).__name__}: {exc}",
                             "status": 500})

    def _route(self, method: str, path: str, body: Any) -> tuple[int, Any]:
        svc = self.server.service
        parts = [p for p in path.split("/") if p]
        if method == "GET" and parts == ["ping"]:
            return 200, svc.ping()
        if parts == ["jobs"]:
            if method == "GET":
                return 200, {"jobs": svc.jobs()}
            if method == "POST":
                return 201, svc.submit(body)
        if len(parts) == 2 and parts[0] == "jobs" and method == "GET":
            return 200, svc.job(parts[1])
        if len(parts) == 3 and parts[0] == "jobs" and parts[2] == "cancel" and method == "POST":
            return 200, svc.cancel(parts[1])
        if parts == ["shutdown"] and method == "POST":
            threading.Thread(target=_shutdown, args=(self.server,), daemon=True).start()
            return 200, {"ok": True, "message": "shutting down"}
        known = ("/ping", "/jobs", "/jobs/<id>", "/jobs/<id>/cancel", "/shutdown")
        raise RequestError(404 if method in ("GET", "POST") else 405,
                           f"{method} {path}: no such endpoint (known: {', '.join(known)})")

    def do_GET(self) -> None:  # noqa: N802 - stdlib name
        """GET requests."""
        self._handle("GET")

    def do_POST(self) -> None:  # noqa: N802 - stdlib name
        """POST requests."""
        self._handle("POST")

    def do_PUT(self) -> None:  # noqa: N802 - stdlib name
        """Not used: 405."""
        self._handle("PUT")

    do_DELETE = do_PUT


def _shutdown(server: _Server) -> None:
    server.service.close()
    server.shutdown()


def make_server(host: str = "127.0.0.1", port: int = 0, shader_cache: str | None = None,
                max_jobs: int = 1) -> _Server:
    """A bound (not yet serving) server; ServiceError for a non-loopback host."""
    addr = check_loopback(host)
    cls = type("_Server6", (_Server,), {"address_family": socket.AF_INET6}) \
        if ":" in addr else _Server
    try:
        server = cls((addr, int(port)), Handler)
    except OSError as exc:
        raise ServiceError(f"cannot listen on {addr}:{port} ({exc}); pick another --port "
                           f"or 0 for a free one") from exc
    server.service = Service(shader_cache=shader_cache, max_jobs=max_jobs)
    return server


def server_info(server: _Server) -> dict[str, Any]:
    """The start line: url, token, pid."""
    host, port = server.server_address[:2]
    h = f"[{host}]" if ":" in host else host
    return {"url": f"http://{h}:{port}", "token": server.service.token, "pid": os.getpid()}


def _watch_stdin(server: _Server) -> None:
    """Shut down when stdin closes: the process that started us is gone."""
    try:
        fd = sys.stdin.fileno()
        while os.read(fd, 1 << 16):  # raw reads: no buffer lock held at interpreter exit
            pass
    except (OSError, ValueError):
        pass
    _shutdown(server)


def serve(host: str = "127.0.0.1", port: int = 0, shader_cache: str | None = None,
          max_jobs: int = 1, watch_stdin: bool = False) -> int:
    """Bind, print the start line, serve until shut down; returns the exit status."""
    server = make_server(host, port, shader_cache, max_jobs)
    print(json.dumps(server_info(server)), flush=True)
    # Nothing else may reach stdout: the starter reads one line and then stops reading.
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: threading.Thread(
                target=_shutdown, args=(server,), daemon=True).start())
    if watch_stdin:
        threading.Thread(target=_watch_stdin, args=(server,), daemon=True).start()
    try:
        server.serve_forever(poll_interval=0.2)
    finally:
        server.service.close()
        server.server_close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Arguments of ``python -m lightspeed.compiler.service.server`` (those of ``lightspeed serve``)."""
    p = argparse.ArgumentParser(prog="lightspeed serve", description=__doc__.split("\n")[0])
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The service's flags, shared by ``lightspeed serve`` and ``-m`` use."""
    p.add_argument("--port", type=int, default=0, help="TCP port (0: a free one)")
    p.add_argument("--host", default="127.0.0.1",
                   help="loopback address to bind (127.0.0.1 or ::1; nothing else)")
    p.add_argument("--shader-cache", default=None,
                   help="compiled-shader cache directory (default $LIGHTSPEED_SHADER_CACHE "
                        "or ~/.cache/lightspeed/shaders)")
    p.add_argument("--max-jobs", type=int, default=1, help="bakes that may run at once")
    p.add_argument("--watch-stdin", action="store_true",
                   help="exit when stdin closes (set by the add-on's launcher)")


def main(argv: list[str] | None = None) -> int:
    """``python -m lightspeed.compiler.service.server``."""
    args = build_parser().parse_args(argv)
    try:
        return serve(args.host, args.port, args.shader_cache, args.max_jobs, args.watch_stdin)
    except ServiceError as exc:
        print(f"lightspeed serve: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
