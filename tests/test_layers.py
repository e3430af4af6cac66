"""The import rules of DESIGN.md section 2, as tests.

* ``lightspeed.compiler`` and ``lightspeed.runtime`` import and work where bpy cannot load;
* ``lightspeed.compiler`` never imports ``lightspeed.runtime``, ``lightspeed.cli`` (nor the
  add-on or the bundled scenes); ``lightspeed.runtime`` never imports ``lightspeed.cli``
  (nor the add-on or the scenes);
* only ``addon/`` (and the bundled scene scripts ``blender_scenes/``, which build scenes
  with bpy) import bpy, mathutils, gpu and the other Blender modules: ``compiler/``,
  ``runtime/`` and ``cli/`` do not;
* the ``bench/`` scripts are thin scripts over the packages: no ``sys.path`` edits, only
  public names (of ``lightspeed.*``, of each other, and the tests' ``tests.support``).

Each rule is checked twice: in the source, every import statement with ``ast`` (at module
level and inside functions, relative imports resolved against the package they are in,
``importlib.import_module`` of a constant name too); and at run time, importing every
module of a package in a fresh interpreter and listing what got loaded.
"""

from __future__ import annotations

import ast
import subprocess
import textwrap
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support.blocking import BLENDER_MODULES, run_blocked

REPO = Path(__file__).resolve().parent.parent
#: Package -> the packages (prefixes) it must never import.
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "lightspeed.compiler": ("lightspeed.runtime", "lightspeed.cli", "lightspeed.addon",
                            "lightspeed.scenes", *BLENDER_MODULES),
    "lightspeed.runtime": ("lightspeed.cli", "lightspeed.addon", "lightspeed.scenes",
                           *BLENDER_MODULES),
    "lightspeed.cli": ("lightspeed.addon", *BLENDER_MODULES),
}

def _run(code: str) -> subprocess.CompletedProcess[str]:
    return run_blocked(code, timeout=180, cwd=REPO)


def package_dirs() -> dict[str, Path]:
    """Installed package name -> source folder, from pyproject's ``package-dir``."""
    with open(REPO / "pyproject.toml", "rb") as f:
        mapping = tomllib.load(f)["tool"]["setuptools"]["package-dir"]
    return {pkg: REPO / folder for pkg, folder in mapping.items()}


# --------------------------------------------------------------------------- the source


@dataclass(frozen=True)
class ImportRef:
    """One imported module name, where it is imported."""

    module: str  # absolute dotted name
    path: str
    line: int


def module_name(package: str, root: Path, path: Path) -> str:
    """The dotted name of source file ``path`` of ``package`` (folder ``root``)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([package, *parts])


def imports_of(source: str, module: str, is_package: bool, path: str = "<string>"
               ) -> list[ImportRef]:
    """Every module ``source`` (the text of ``module``) imports, anywhere in the file.

    ``import a.b`` gives ``a.b``; ``from a import b`` gives ``a`` and ``a.b`` (``b`` may be
    a submodule); a relative ``from ..x import y`` is resolved against the package the
    module is in (so one that climbs out of it names the package it reaches); an
    ``importlib.import_module`` or ``__import__`` call with a constant name counts too.
    """
    package = module if is_package else module.rpartition(".")[0]
    out: list[ImportRef] = []
    for node in ast.walk(ast.parse(source, filename=path)):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".") if package else []
                if node.level - 1 > len(parts):
                    raise ValueError(f"{path}:{node.lineno}: relative import beyond the "
                                     f"top-level package")
                parts = parts[:len(parts) - (node.level - 1)]
                base = ".".join(parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            names = [base] + [f"{base}.{a.name}" for a in node.names if a.name != "*"]
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and ((isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                   or (isinstance(node.func, ast.Name)
                       and node.func.id in ("import_module", "__import__")))):
            names = [node.args[0].value]
        out += [ImportRef(n, path, node.lineno) for n in names if n]
    return out


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def violations(package: str, root: Path) -> list[str]:
    """``file:line imports X`` for every import in ``package``'s source it must not make."""
    bad = []
    for path in sorted(root.rglob("*.py")):
        name = module_name(package, root, path)
        rel = str(path.relative_to(REPO))
        for ref in imports_of(path.read_text(), name, path.name == "__init__.py", rel):
            hit = [p for p in FORBIDDEN[package] if _within(ref.module, p)]
            if hit:
                bad.append(f"{ref.path}:{ref.line} imports {ref.module}")
    return bad


@pytest.mark.parametrize("source, module, is_package, expected", [
    ("import lightspeed.runtime.session", "lightspeed.compiler.x", False,
     {"lightspeed.runtime.session"}),
    ("def f():\n    from lightspeed.cli import common", "lightspeed.compiler.x", False,
     {"lightspeed.cli", "lightspeed.cli.common"}),
    ("from ...runtime import session", "lightspeed.compiler.bake.x", False,
     {"lightspeed.runtime", "lightspeed.runtime.session"}),
    ("from .. import runtime", "lightspeed.compiler", True,
     {"lightspeed", "lightspeed.runtime"}),
    ("from . import ir", "lightspeed.compiler", True,
     {"lightspeed.compiler", "lightspeed.compiler.ir"}),
    ("from .shade import gather", "lightspeed.compiler.bake.baker", False,
     {"lightspeed.compiler.bake.shade", "lightspeed.compiler.bake.shade.gather"}),
    ("import importlib\nimportlib.import_module('bpy')", "lightspeed.cli.x", False,
     {"importlib", "bpy"}),
    ("if True:\n    import mathutils as m", "lightspeed.cli.x", False, {"mathutils"}),
])
def test_import_resolution(source: str, module: str, is_package: bool,
                           expected: set[str]) -> None:
    assert {r.module for r in imports_of(source, module, is_package)} == expected


def test_every_rule_has_its_package_in_pyproject() -> None:
    dirs = package_dirs()
    for package in FORBIDDEN:
        assert package in dirs and dirs[package].is_dir(), package
    assert dirs["lightspeed.scenes"].name == "blender_scenes"


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_sources_import_only_what_their_layer_may(package: str) -> None:
    """compiler: no runtime/cli/add-on/bpy; runtime: no cli/add-on/bpy; cli: no add-on/bpy."""
    root = package_dirs()[package]
    assert list(root.rglob("*.py")), root
    assert violations(package, root) == []


def test_a_violation_is_found(tmp_path: Path) -> None:
    root = tmp_path / "compiler"
    (root / "bake").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "bake" / "__init__.py").write_text("")
    (root / "bake" / "x.py").write_text("def f():\n    from ...runtime import session\n")
    bad = []
    for path in sorted(root.rglob("*.py")):
        refs = imports_of(path.read_text(), module_name("lightspeed.compiler", root, path),
                          path.name == "__init__.py", path.name)
        bad += [r for r in refs if _within(r.module, "lightspeed.runtime")]
    assert [(r.path, r.line) for r in bad] == [("x.py", 2), ("x.py", 2)]


# --------------------------------------------------------------------------- run time


def test_blocker_really_blocks_bpy() -> None:
    proc = _run("import bpy")
    assert proc.returncode != 0 and "blocked" in proc.stderr


_IMPORT_ALL = """
    import importlib, pkgutil, sys
    def import_all(pkg_name):
        pkg = importlib.import_module(pkg_name)
        names = [pkg_name]
        for info in pkgutil.walk_packages(pkg.__path__, pkg_name + '.'):
            if info.name.endswith('.__main__'):
                continue  # runs its command when imported
            importlib.import_module(info.name)
            names.append(info.name)
        return names
    def loaded(prefixes):
        return sorted(m for m in sys.modules
                      if any(m == p or m.startswith(p + '.') for p in prefixes))
"""


def test_every_compiler_and_runtime_module_imports_without_bpy() -> None:
    proc = _run(textwrap.dedent(_IMPORT_ALL) + textwrap.dedent("""
        names = import_all('lightspeed.compiler') + import_all('lightspeed.runtime')
        assert not loaded(['bpy', 'mathutils', 'gpu'])
        print(len(names))
    """))
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout.split()[-1]) >= 2


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_importing_a_package_loads_nothing_it_must_not(package: str) -> None:
    """Every module of ``package`` imported in a fresh interpreter (bpy blocked): none of
    the packages it must not import is loaded."""
    proc = _run(textwrap.dedent(_IMPORT_ALL) + textwrap.dedent(f"""
        names = import_all({package!r})
        print(len(names))
        print('LOADED', loaded({list(FORBIDDEN[package])!r}))
    """))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert int(lines[-2]) >= 2
    assert lines[-1] == "LOADED []"


def test_compiler_sources_do_not_import_bpy(repo_root) -> None:
    import re

    pattern = re.compile(r"^\s*(import|from)\s+(bpy|mathutils|gpu|bmesh)\b", re.M)
    offenders = [str(p) for d in ("compiler", "runtime", "cli") for p in
                 (repo_root / d).rglob("*.py") if pattern.search(p.read_text())]
    assert offenders == []


# --------------------------------------------------------------------------- bench/


def bench_problems(path: Path) -> list[str]:
    """What keeps a bench script from being a thin script over the packages.

    ``sys.path`` edits; private names (``_x``) of ``lightspeed.*`` or of a sibling bench
    script (``from lightspeed.x import _y``, a module ``lightspeed.x._y``); relative
    imports; ``blender_scenes`` (installed as ``lightspeed.scenes``) and any part of the
    tests other than their shared helpers ``tests.support``.
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    siblings = {p.stem for p in path.parent.glob("*.py")}
    out = []
    nodes = [n for n in ast.walk(tree) if hasattr(n, "lineno")]
    for node in sorted(nodes, key=lambda n: (n.lineno, n.col_offset)):
        where = f"{path.name}:{node.lineno}"
        if (isinstance(node, ast.Attribute) and node.attr == "path"
                and isinstance(node.value, ast.Name) and node.value.id == "sys"):
            out.append(f"{where} uses sys.path")
            continue
        if isinstance(node, ast.Import):
            pairs = [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                out.append(f"{where} imports relatively")
                continue
            pairs = [(node.module or "", [a.name for a in node.names])]
        else:
            continue
        for mod, names in pairs:
            top = mod.split(".")[0]
            if top == "lightspeed" or top in siblings:
                private = [p for p in mod.split(".")[1:] + names if p.startswith("_")]
                if private:
                    out.append(f"{where} imports private {mod}: {', '.join(private)}")
            elif top == "blender_scenes" or (top == "tests" and not _within(
                    mod, "tests.support")):
                out.append(f"{where} imports {mod}")
    return out


def test_bench_checker_finds_problems(tmp_path: Path) -> None:
    (tmp_path / "a_bench.py").write_text(
        "import sys, os\nsys.path.insert(0, os.getcwd())\n"
        "from lightspeed.cli.bench import _emit, time_levels\n"
        "from b_bench import _build, build\nfrom tests.support.synthetic import scene\n"
        "import lightspeed.compiler.bake.raster\nfrom tests.cli import test_cli\n"
        "import blender_scenes\nfrom . import b_bench\n")
    (tmp_path / "b_bench.py").write_text("")
    assert bench_problems(tmp_path / "a_bench.py") == [
        "a_bench.py:2 uses sys.path",
        "a_bench.py:3 imports private lightspeed.cli.bench: _emit",
        "a_bench.py:4 imports private b_bench: _build",
        "a_bench.py:7 imports tests.cli",
        "a_bench.py:8 imports blender_scenes",
        "a_bench.py:9 imports relatively"]


@pytest.mark.parametrize("script", sorted(p.name for p in (REPO / "bench").glob("*.py")))
def test_bench_scripts_are_thin(script: str) -> None:
    assert bench_problems(REPO / "bench" / script) == []
