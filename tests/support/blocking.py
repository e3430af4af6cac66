"""Running code in a fresh interpreter where Blender's modules cannot be imported, to
prove that a module works without bpy (the compiler, the runtime, the add-on's pure
logic)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

#: Top-level modules of Blender's Python API (bpy's wheel installs them all).
BLENDER_MODULES = ("bpy", "mathutils", "gpu", "bmesh", "bpy_extras", "gpu_extras", "aud",
                   "freestyle", "idprop", "imbuf", "blf", "bl_math", "bl_ui",
                   "bl_operators", "addon_utils")

#: Prepended to a child's code: every import of one of BLENDER_MODULES fails.
BLOCK = textwrap.dedent(f"""
    import importlib.abc, sys
    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split('.')[0] in {BLENDER_MODULES!r}:
                raise ImportError(f'{{name}} is blocked in this test')
            return None
    sys.meta_path.insert(0, Block())
""")


def run_blocked(code: str, timeout: float = 180.0,
                cwd: str | Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``code`` (dedented) after :data:`BLOCK` in a new interpreter; the result."""
    return subprocess.run([sys.executable, "-c", BLOCK + textwrap.dedent(code)],
                          capture_output=True, text=True, timeout=timeout, cwd=cwd)
