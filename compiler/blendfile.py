"""Reading scene files: .blend (through Blender in a subprocess), USD and snapshots.

This module never imports bpy.  A .blend is exported by
``python -m lightspeed.addon.engine.batch`` in a child process, so Blender crashing on a
corrupt file (or leaking memory, or printing noise) cannot take the caller down; the
child writes a snapshot to a temporary file that is read back here.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
from typing import Sequence

from .scene import SceneSnapshot, SnapshotError

__all__ = ["SceneLoadError", "BlendLoadError", "load_blend", "load_scene",
           "SCENE_EXTENSIONS", "DEFAULT_TIMEOUT_S"]

#: What :func:`load_scene` reads, by lower-case extension.
SCENE_EXTENSIONS = (".blend", ".usd", ".usda", ".usdc", ".lssnap")
DEFAULT_TIMEOUT_S = 600.0
_BATCH_MODULE = "lightspeed.addon.engine.batch"
_ERROR_PREFIX = "lightspeed-batch: error: "  # what the batch exporter prints on failure


class SceneLoadError(SnapshotError):
    """A scene file cannot be read; the message names the file and the reason."""


class BlendLoadError(SceneLoadError):
    """Exporting a .blend failed; carries the child's message (and exit status)."""

    def __init__(self, message: str, returncode: int | None = None) -> None:
        super().__init__(message)
        self.returncode = returncode


def _child_message(path: str, returncode: int, stderr: str, stdout: str) -> str:
    """The child's own one-line error, or what is known about how it died."""
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip()]
    for ln in reversed(lines):
        if ln.startswith(_ERROR_PREFIX):
            return ln[len(_ERROR_PREFIX):]
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        how = f"Blender crashed ({name}) while exporting"
    else:
        how = f"the Blender exporter failed (exit status {returncode})"
    tail = lines[-3:] or [ln.strip() for ln in stdout.splitlines() if ln.strip()][-3:]
    return f"{path}: {how}" + (f": {' | '.join(tail)}" if tail else "")


def load_blend(path: str | os.PathLike[str], frame: int | None = None,
               timeout: float = DEFAULT_TIMEOUT_S, *,
               python: str | Sequence[str] | None = None,
               viewport: bool = False) -> SceneSnapshot:
    """Export a .blend file in a Blender subprocess and return its snapshot.

    ``frame`` picks the frame (default: the file's current frame); ``timeout`` bounds
    the child's run time in seconds.  ``python`` is the interpreter command that has
    bpy (default: this one).  ``viewport`` exports the viewport depsgraph instead of a
    render depsgraph.  Raises :class:`BlendLoadError` naming the file on any failure.
    """
    path = os.path.abspath(os.fspath(path))
    if not os.path.exists(path):
        raise BlendLoadError(f"{path}: no such file")
    if not os.path.isfile(path):
        raise BlendLoadError(f"{path}: not a file")
    if python is None:
        cmd = [sys.executable]
    elif isinstance(python, str):
        cmd = [python]
    else:
        cmd = list(python)
    with tempfile.TemporaryDirectory(prefix="lightspeed-blend-") as tmp:
        out = os.path.join(tmp, "scene.lssnap")
        cmd += ["-m", _BATCH_MODULE, "export", path, out]
        if frame is not None:
            cmd += ["--frame", str(int(frame))]
        if viewport:
            cmd.append("--viewport")
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, errors="replace",
                                  timeout=timeout, stdin=subprocess.DEVNULL, check=False)
        except subprocess.TimeoutExpired as exc:
            raise BlendLoadError(f"{path}: Blender did not finish exporting within "
                                 f"{timeout:g} s") from exc
        except OSError as exc:
            raise BlendLoadError(f"{path}: cannot start the Blender exporter "
                                 f"{cmd[0]!r} ({exc.strerror or exc})") from exc
        if proc.returncode != 0:
            raise BlendLoadError(
                _child_message(path, proc.returncode, proc.stderr, proc.stdout),
                proc.returncode)
        if not os.path.isfile(out):
            raise BlendLoadError(f"{path}: the Blender exporter wrote no snapshot")
        try:
            return SceneSnapshot.load(out)
        except SnapshotError as exc:
            raise BlendLoadError(f"{path}: the exported snapshot is unreadable ({exc})") \
                from exc


def load_scene(path: str | os.PathLike[str], frame: int | None = None,
               timeout: float = DEFAULT_TIMEOUT_S) -> SceneSnapshot:
    """Read a scene by extension: .blend, .usd/.usda/.usdc, or .lssnap.

    ``frame`` and ``timeout`` apply to .blend files (other formats hold one time).
    Raises :class:`SceneLoadError` (or :class:`BlendLoadError`) naming the file.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in SCENE_EXTENSIONS:
        raise SceneLoadError(
            f"{path}: unknown scene format '{ext or '(no extension)'}' (expected "
            f"{', '.join(SCENE_EXTENSIONS)})")
    if not os.path.exists(path):
        raise (BlendLoadError if ext == ".blend" else SceneLoadError)(
            f"{os.path.abspath(path)}: no such file")
    if ext == ".blend":
        return load_blend(path, frame=frame, timeout=timeout)
    if ext == ".lssnap":
        return SceneSnapshot.load(path)
    from . import usd  # written separately; imported only when a USD file is read

    return usd.read_usd(path)
