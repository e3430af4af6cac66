"""One bake job of the compiler service, in its own process.

``python -m lightspeed.compiler.service.job [--shader-cache DIR]`` reads the job as one
JSON line on stdin (``{"scene", "cache", "options"}``, already validated by the
service), then

0. (before the job line arrives) imports the baker and makes its GL context,
1. loads the scene (``blendfile.load_scene``: .lssnap, USD, or .blend through Blender),
2. bakes it (``baker.bake``) with the shader cache,
3. writes the cache directory atomically (``cache_io.write_bake``: a killed job leaves
   the previous cache whole),

printing one JSON object per line on stdout: ``{"event": "progress", "stage", "progress"}``
while it works, then ``{"event": "result", ...}`` or ``{"event": "error", "error"}``
(exit status 1).  Anything else the libraries print goes to stderr, so stdout stays
the protocol.  After the job line, stdin stays open: end-of-file means the service is
gone, and the job stops at once (its partial cache is removed by the next write).
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import os
import sys
import threading
import time
import traceback
from typing import Any, TextIO

# Fractions of the whole job given to each step (the baker reports 0..1 of its own).
_LOAD, _BAKE, _WRITE = 0.05, 0.85, 0.10


def _protocol_stream() -> TextIO:
    """A private copy of stdout for the protocol; fd 1 then points at stderr."""
    sys.stdout.flush()
    fd = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return os.fdopen(fd, "w", buffering=1)


def _watch_parent(fd: int) -> None:
    """Exit as soon as the service closes our stdin (it died or gave up on us)."""
    try:
        while os.read(fd, 1 << 16):
            pass
    except OSError:
        pass
    os._exit(3)


def bake_options(options: dict[str, Any]):
    """BakeOptions from the job's (validated) options: every schema field reaches the
    bake; one left out keeps the schema's default."""
    from ..bake.options import BakeOptions

    return BakeOptions.from_json(options)


def preload() -> Any:
    """Import the baker and make its GL context before the job arrives (the service
    keeps one such process waiting, so a bake does not pay for them); the context, or
    None when it cannot be made (the bake then says why)."""
    from ..bake import baker, cache_io  # noqa: F401 - imported for their cost
    from .. import blendfile
    from . import shader_cache  # noqa: F401
    from ..frontends import blender_nodes  # noqa: F401
    from ..gl_context import RASTER_VERSION, create_context

    try:
        return create_context(require=RASTER_VERSION)
    except Exception:  # noqa: BLE001 - the bake reports it with its own message
        return None


def run_job(request: dict[str, Any], out: TextIO, shader_cache_dir: str | None,
            ctx: Any = None) -> int:
    """Do the job, reporting on ``out``; returns the exit status."""

    def emit(doc: dict[str, Any]) -> None:
        out.write(json.dumps(doc) + "\n")
        out.flush()

    def progress(stage: str, frac: float) -> None:
        emit({"event": "progress", "stage": stage, "progress": round(frac, 4)})

    from ..bake.baker import BakeError, bake
    from ..bake.cache import CacheError
    from ..bake.cache_io import write_bake
    from ..blendfile import load_scene
    from ..scene import SnapshotError
    from .shader_cache import ShaderCache

    expected = (BakeError, SnapshotError, CacheError, OSError, ValueError, MemoryError)
    try:
        t0 = time.perf_counter()
        progress("load", 0.0)
        scene = load_scene(request["scene"])
        t1 = time.perf_counter()
        cache = ShaderCache(shader_cache_dir)
        result = bake(scene, bake_options(request.get("options", {})), ctx=ctx,
                      progress=lambda what, f: progress(what, _LOAD + _BAKE * float(f)),
                      shader_cache=cache)
        result.timings["load_s"] = t1 - t0
        progress("write", _LOAD + _BAKE)
        t2 = time.perf_counter()
        write_bake(result, request["cache"])
        result.timings["write_s"] = time.perf_counter() - t2
        result.timings["job_s"] = time.perf_counter() - t0
        emit({"event": "result", "cache": request["cache"], "stats": result.stats(),
              "timings": result.timings, "diagnostics": list(result.diagnostics),
              "shader_cache": cache.stats()})
        return 0
    except expected as exc:
        if isinstance(exc, MemoryError):
            msg = "out of memory; lower the resolution or spp, or the memory budget"
        else:
            msg = str(exc) or type(exc).__name__
        emit({"event": "error", "error": msg})
        return 1
    except Exception as exc:  # noqa: BLE001 - reported to the service, with the traceback
        traceback.print_exc(file=sys.stderr)
        emit({"event": "error",
              "error": f"internal error: {type(exc).__name__}: {exc} (see the service log)"})
        return 1


def main(argv: list[str] | None = None) -> int:
    """Entry point: one job from stdin (see the module docstring)."""
    ap = argparse.ArgumentParser(prog="lightspeed.compiler.service.job")
    ap.add_argument("--shader-cache", default=None, help="shader cache directory")
    args = ap.parse_args(argv)
    faulthandler.enable()  # a segfault leaves a traceback on stderr for the service
    out = _protocol_stream()
    ctx = preload()
    line = sys.stdin.readline()
    if not line:
        return 0  # a spare process the service no longer needs
    try:
        request = json.loads(line)
        if not isinstance(request, dict) or "scene" not in request or "cache" not in request:
            raise ValueError("the job needs 'scene' and 'cache'")
    except ValueError as exc:
        out.write(json.dumps({"event": "error", "error": f"bad job line: {exc}"}) + "\n")
        return 1
    threading.Thread(target=_watch_parent, args=(sys.stdin.fileno(),), daemon=True).start()
    return run_job(request, out, args.shader_cache, ctx)


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)  # no interpreter teardown: GL and thread state cannot hang the exit
