"""Batch export of a .blend file to a scene snapshot, outside Blender's UI.

Usage::

    python -m lightspeed.addon.engine.batch export SCENE.blend OUT.lssnap [--frame N]

Opens the file with Python auto-execution **off** (text blocks registered to run on load,
Python drivers and handlers in the file never run), evaluates the scene the way a final
render does and writes the snapshot with :meth:`SceneSnapshot.save`.

The depsgraph is a *render* depsgraph (render visibility, render subdivision levels,
ORCO layers), obtained by rendering once with a tiny internal render engine whose
``render()`` only exports; ``RenderEngine.frame_set`` drives motion-blur sampling.  A
scene without a camera, or one the render pipeline refuses, falls back to the view
layer's (viewport) depsgraph, with a diagnostic saying so.

Exit status: 0 written; 2 bad command line; 3 the file cannot be loaded (missing, not a
.blend, corrupt) or bpy is missing; 4 the scene cannot be exported.  Errors print one line
to stderr, ``lightspeed-batch: error: <file>: <reason>``.

Importing this module does not import bpy (the bpy-only parts load on use).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import sys
import tempfile
from typing import Any, Iterator

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_LOAD = 3
EXIT_EXPORT = 4
ERROR_PREFIX = "lightspeed-batch: error: "

_ENGINE_ID = "LIGHTSPEED_BATCH_EXPORT"


class BatchError(Exception):
    """A failure with an exit status and a one-line message."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


@contextlib.contextmanager
def _silenced(enabled: bool = True) -> Iterator[None]:
    """Send Blender's own stdout/stderr chatter (C stdio) to a scratch file meanwhile."""
    if not enabled:
        yield
        return
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = (os.dup(1), os.dup(2))
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            libc.fflush(None)  # C buffers go to the sink, not to the restored streams
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def _one_line(text: str) -> str:
    text = " ".join(str(text).split())
    return text[len("Error: "):] if text.startswith("Error: ") else text


def open_blend(path: str) -> None:
    """Open a .blend with script auto-execution off; raise BatchError if it fails."""
    import bpy

    if not os.path.exists(path):
        raise BatchError(f"{path}: no such file", EXIT_LOAD)
    if not os.path.isfile(path):
        raise BatchError(f"{path}: not a file", EXIT_LOAD)
    # Never trust the file: no auto-run text blocks, Python drivers or handlers.
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    try:
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False, use_scripts=False)
    except RuntimeError as exc:
        raise BatchError(f"{path}: cannot read the .blend file ({_one_line(str(exc))})",
                         EXIT_LOAD) from exc
    if bpy.context.preferences.filepaths.use_scripts_auto_execute:
        raise BatchError(f"{path}: script auto-execution was switched on by loading; "
                         "refusing to export", EXIT_LOAD)


def export_current(scene: Any = None, *, render_depsgraph: bool = True,
                   tangents: str = "auto") -> Any:
    """Export ``scene`` (default: the context scene) as a final render would see it.

    With ``render_depsgraph`` the export runs inside a render of a tiny internal engine
    (a render-mode depsgraph, motion blur through ``RenderEngine.frame_set``); otherwise,
    or when the scene cannot be rendered (no camera), the view layer's depsgraph is used.
    """
    import bpy

    from lightspeed.addon.engine.export import export_scene

    scene = scene or bpy.context.scene
    if render_depsgraph and scene.camera is not None:
        snap, why = _export_in_render(scene, tangents)
        if snap is not None:
            return snap
    else:
        why = "the scene has no camera" if render_depsgraph else ""
    if scene == bpy.context.scene:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    else:
        depsgraph = scene.view_layers[0].depsgraph
        depsgraph.update()
    snap = export_scene(depsgraph, tangents=tangents)
    if why:
        snap.diagnostics.append(f"exported from the viewport depsgraph: {why} (render-only "
                                "visibility and subdivision levels may differ)")
    return snap


def _export_in_render(scene: Any, tangents: str) -> tuple[Any, str]:
    """Run the export inside ``bpy.ops.render.render`` with the internal engine."""
    import bpy

    from lightspeed.addon.engine.export import export_scene

    box: dict[str, Any] = {}

    class _ExportEngine(bpy.types.RenderEngine):
        bl_idname = _ENGINE_ID
        bl_label = "Lightspeed export"
        bl_use_postprocess = False

        def render(self, depsgraph: Any) -> None:
            if "snap" in box or "error" in box:
                return  # one view layer only
            try:
                box["snap"] = export_scene(depsgraph, frame_set=self.frame_set,
                                           tangents=tangents)
            except BaseException as exc:  # noqa: BLE001 - handed back to the caller
                box["error"] = exc

    r = scene.render
    saved = (r.engine, r.use_single_layer, r.use_compositing, r.use_sequencer)
    bpy.utils.register_class(_ExportEngine)
    try:
        r.engine = _ENGINE_ID
        r.use_single_layer = True
        r.use_compositing = False
        r.use_sequencer = False
        try:
            bpy.ops.render.render(scene=scene.name)
        except RuntimeError as exc:
            return None, _one_line(str(exc))
    finally:
        r.engine, r.use_single_layer, r.use_compositing, r.use_sequencer = saved
        bpy.utils.unregister_class(_ExportEngine)
    if "error" in box:
        raise box["error"]
    if "snap" not in box:
        return None, "the render pipeline did not run the exporter"
    return box["snap"], ""


def export_file(path: str, out: str, frame: int | None = None, *, quiet: bool = True,
                render_depsgraph: bool = True) -> Any:
    """Load ``path``, export it (at ``frame``) and write the snapshot to ``out``."""
    try:
        import bpy
    except ImportError as exc:
        raise BatchError(f"{path}: the bpy module is not available to {sys.executable} "
                         f"({exc}); install bpy==5.0.1", EXIT_LOAD) from exc
    from lightspeed.compiler.scene import SnapshotError

    path = os.path.abspath(path)
    with _silenced(quiet):
        open_blend(path)
        scene = bpy.context.scene
        if frame is not None:
            scene.frame_set(int(frame))
        try:
            snap = export_current(scene, render_depsgraph=render_depsgraph)
        except SnapshotError as exc:
            raise BatchError(f"{path}: {_one_line(str(exc))}", EXIT_EXPORT) from exc
    snap.source = path
    try:
        snap.save(out)
    except OSError as exc:
        raise BatchError(f"{path}: cannot write {out} ({exc.strerror or exc})",
                         EXIT_EXPORT) from exc
    return snap


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m lightspeed.addon.engine.batch",
                                     description="Export a .blend to a Lightspeed snapshot.")
    sub = parser.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="write SCENE.blend's snapshot to OUT.lssnap")
    ex.add_argument("scene", help="the .blend file")
    ex.add_argument("out", help="the .lssnap file to write")
    ex.add_argument("--frame", type=int, default=None, help="frame to export")
    ex.add_argument("--viewport", action="store_true",
                    help="export the viewport depsgraph instead of a render depsgraph")
    ex.add_argument("--verbose", action="store_true", help="let Blender's output through")
    args = parser.parse_args(argv)
    try:
        snap = export_file(args.scene, args.out, args.frame, quiet=not args.verbose,
                           render_depsgraph=not args.viewport)
    except BatchError as exc:
        print(ERROR_PREFIX + str(exc), file=sys.stderr, flush=True)
        return exc.status
    summary = snap.summary()
    print(json.dumps({"snapshot": os.path.abspath(args.out), "source": snap.source,
                      "triangles": summary["triangles"], "instances": summary["instances"],
                      "lights": summary["lights"], "diagnostics": summary["diagnostics"]}),
          flush=True)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
