"""The bundled ``blender_scenes`` scenes, saved and exported once per test session.

Several test files bake every bundled scene at their own settings, and each used to
save the scene and export it again: ``load_blend`` starts a Blender child process, a
few seconds each on a 2-core machine, the same work for every file.  The session
fixture ``bundled_scenes`` (tests/conftest.py) hands out one :class:`BundledScenes`:
each scene is built, saved and exported on first use only, and every caller gets its
own deep copy of the exported snapshot, so no test can see another's changes.

Importing this module does not import bpy; building a scene does.
"""

from __future__ import annotations

import copy
import threading
from pathlib import Path

from lightspeed.compiler.blendfile import load_blend
from lightspeed.compiler.scene import SceneSnapshot


class BundledScenes:
    """Each bundled scene as a saved .blend (with its assets) and its snapshot."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._blends: dict[str, Path] = {}
        self._snapshots: dict[str, SceneSnapshot] = {}
        self._lock = threading.Lock()  # a test may ask from a worker thread

    def blend(self, name: str) -> Path:
        """Scene ``name`` saved as ``ROOT/name/name.blend``, its assets beside it.

        Callers must not overwrite the file: later tests read it.  Building the scene
        in-process leaves it as bpy's current scene, as ``blender_scenes.save`` does.
        """
        with self._lock:
            if name not in self._blends:
                import blender_scenes  # imports bpy lazily: only tests that build pay

                path = self.root / name / f"{name}.blend"
                path.parent.mkdir(parents=True, exist_ok=True)
                self._blends[name] = Path(blender_scenes.save(name, str(path)))
            return self._blends[name]

    def snapshot(self, name: str) -> SceneSnapshot:
        """``load_blend`` of :meth:`blend` (one Blender child per scene and session),
        as a fresh deep copy for the caller."""
        blend = self.blend(name)
        with self._lock:
            if name not in self._snapshots:
                self._snapshots[name] = load_blend(str(blend))
            return copy.deepcopy(self._snapshots[name])
