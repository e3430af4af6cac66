"""lightspeed.compiler and lightspeed.runtime import and work where bpy cannot load."""

from __future__ import annotations

import subprocess
import sys
import textwrap

BLOCK = textwrap.dedent("""
    import importlib.abc, sys
    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split('.')[0] in ('bpy', 'mathutils', 'gpu', 'bmesh', 'bpy_extras'):
                raise ImportError(f'{name} is blocked in this test')
            return None
    sys.meta_path.insert(0, Block())
""")


def _run(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", BLOCK + textwrap.dedent(code)],
                          capture_output=True, text=True, timeout=120)


def test_blocker_really_blocks_bpy() -> None:
    proc = _run("import bpy")
    assert proc.returncode != 0 and "blocked" in proc.stderr


def test_every_compiler_and_runtime_module_imports_without_bpy() -> None:
    proc = _run("""
        import pkgutil, importlib
        import lightspeed.compiler, lightspeed.runtime
        names = []
        for pkg in (lightspeed.compiler, lightspeed.runtime):
            for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):
                if info.name.endswith('.__main__'):
                    continue  # runs its command when imported
                importlib.import_module(info.name)
                names.append(info.name)
        assert not [m for m in sys.modules if m.split('.')[0] == 'bpy']
        print(len(names))
    """)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout.split()[-1]) >= 2


def test_compiler_sources_do_not_import_bpy(repo_root) -> None:
    import re

    pattern = re.compile(r"^\s*(import|from)\s+(bpy|mathutils|gpu|bmesh)\b", re.M)
    offenders = [str(p) for d in ("compiler", "runtime") for p in (repo_root / d).rglob("*.py")
                 if pattern.search(p.read_text())]
    assert offenders == []
