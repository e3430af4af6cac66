"""``lightspeed demo`` and ``lightspeed bench demo`` work from an installed wheel.

The wheel is built from a copy of what ``pyproject.toml`` packages (offline: no build
isolation, no index), installed with ``--no-deps`` into a new virtual environment outside
the checkout, whose dependencies (numpy, bpy, moderngl, OpenImageIO, usd-core, ...) come
from the project's own environment through a ``.pth`` file naming its site-packages
folder only: not the checkout, not the editable install's finder (a ``.pth`` line adds a
folder to ``sys.path``; the ``.pth`` files inside it, such as the editable install's, are
not run).  Both commands run from a temporary folder, at the smallest sizes; every
``lightspeed`` module they load must come from the new environment (its
``sitecustomize`` reports them).

Both build scenes and render with Blender (bpy) in subprocesses and bake and relight with
OpenGL, so the module is marked ``blender`` and ``gl``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = [pytest.mark.blender, pytest.mark.gl]

REPO = Path(__file__).resolve().parents[2]
#: The new environment's ``sitecustomize``: with ``LIGHTSPEED_TEST_ORIGINS`` set, each
#: process prints, at exit, the file of every ``lightspeed`` module it loaded (one line).
SITECUSTOMIZE = """\
import os
if os.environ.get("LIGHTSPEED_TEST_ORIGINS"):
    import atexit, json, sys

    def _origins():
        files = {n: getattr(m, "__file__", None) for n, m in list(sys.modules.items())
                 if n == "lightspeed" or n.startswith("lightspeed.")}
        print("ORIGINS " + json.dumps(files), file=sys.stderr, flush=True)

    atexit.register(_origins)
"""


@dataclass(frozen=True)
class WheelEnv:
    """A virtual environment with the project's wheel installed."""

    root: Path
    python: Path
    site: Path
    wheel: Path
    work: Path  # a temporary folder outside the checkout, the commands' cwd

    def env(self) -> dict[str, str]:
        """The environment the commands run in: nothing pointing into the checkout."""
        env = {k: v for k, v in os.environ.items()
               if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV")}
        env.update(PYTHONNOUSERSITE="1", VIRTUAL_ENV=str(self.root),
                   LIGHTSPEED_TEST_ORIGINS="1",
                   PATH=f"{self.python.parent}{os.pathsep}{env.get('PATH', '')}")
        return env

    def run(self, args: list[str], timeout: float) -> subprocess.CompletedProcess[str]:
        """Run ``args`` (a command of this environment) in the work folder."""
        return subprocess.run(args, cwd=self.work, env=self.env(), capture_output=True,
                              text=True, timeout=timeout)


def _pyproject() -> dict:
    with open(REPO / "pyproject.toml", "rb") as f:
        return tomllib.load(f)


def _stage_sources(dest: Path) -> None:
    """Copy what the build reads (pyproject, readme, each package folder) into ``dest``,
    so that no ``build/`` folder of the checkout (stale files) can reach the wheel."""
    project = _pyproject()
    shutil.copy2(REPO / "pyproject.toml", dest / "pyproject.toml")
    shutil.copy2(REPO / project["project"]["readme"], dest / project["project"]["readme"])
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "wheels", "*.zip")
    for folder in sorted(set(project["tool"]["setuptools"]["package-dir"].values())):
        shutil.copytree(REPO / folder, dest / folder, ignore=ignore)


@pytest.fixture(scope="module")
def wheel_env(tmp_path_factory: pytest.TempPathFactory) -> WheelEnv:
    """Build the wheel, make the environment, install the wheel into it."""
    base = tmp_path_factory.mktemp("wheel")
    assert not base.resolve().is_relative_to(REPO), "the temporary folder is in the checkout"
    src, dist, root, work = base / "src", base / "dist", base / "venv", base / "work"
    for d in (src, dist, work):
        d.mkdir()
    _stage_sources(src)
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                           "--no-build-isolation", "--no-index", "-q", "-w", str(dist),
                           str(src)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, ("pip wheel failed (needs setuptools and wheel in the "
                                  "project environment: the test extra): "
                                  + proc.stdout + proc.stderr)
    (wheel,) = dist.glob("lightspeed-*.whl")

    proc = subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    python = root / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; "
                                "print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True,
                               timeout=60).stdout.strip())
    # The project environment's packages, and only them (no checkout, no editable finder).
    deps = Path(sysconfig.get_paths()["purelib"])
    (site / "project_dependencies.pth").write_text(f"{deps}\n")
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install",
                           "--no-deps", "--no-index", "-q", str(wheel)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return WheelEnv(root, python, site, wheel, work)


def _origins(stderr: str) -> dict[str, str | None]:
    line = next(ln for ln in reversed(stderr.splitlines()) if ln.startswith("ORIGINS "))
    return json.loads(line[len("ORIGINS "):])


def _assert_from_wheel(env: WheelEnv, origins: dict[str, str | None], *expected: str
                       ) -> None:
    for name in expected:
        assert name in origins, f"{name} was not loaded"
    outside = {n: f for n, f in origins.items()
               if f is not None and not Path(f).resolve().is_relative_to(env.site.resolve())}
    assert outside == {}, "modules loaded from outside the installed wheel"


def test_wheel_holds_every_package_and_its_data(wheel_env: WheelEnv) -> None:
    """Every source package (a folder with ``__init__.py``) and its data is in the wheel."""
    project = _pyproject()
    names = set(zipfile.ZipFile(wheel_env.wheel).namelist())
    for pkg, folder in project["tool"]["setuptools"]["package-dir"].items():
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / folder)
            module_dir = "/".join([*pkg.split("."), *rel.parts])
            assert f"{module_dir}/__init__.py" in names, f"{module_dir} is not in the wheel"
    for pkg, patterns in project["tool"]["setuptools"].get("package-data", {}).items():
        folder = REPO / project["tool"]["setuptools"]["package-dir"][pkg]
        for pattern in patterns:
            for f in folder.glob(pattern):
                arc = "/".join([*pkg.split("."), *f.relative_to(folder).parts])
                assert arc in names, f"{arc} is not in the wheel"
    for scene in ("demo", "basic", "_common"):
        assert f"lightspeed/scenes/{scene}.py" in names
    assert "lightspeed/addon/blender_manifest.toml" in names
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"lightspeed"}


def test_installed_packages_import_from_the_wheel(wheel_env: WheelEnv) -> None:
    code = (
        "import importlib, pkgutil, sys\n"
        "import lightspeed.cli.main, lightspeed.scenes\n"
        "assert not any(p.startswith({repo!r}) and not p.startswith({venv!r})\n"
        "               for p in sys.path), sys.path\n"
        "for pkg in ('lightspeed.compiler', 'lightspeed.runtime', 'lightspeed.cli'):\n"
        "    for info in pkgutil.walk_packages(importlib.import_module(pkg).__path__,\n"
        "                                      pkg + '.'):\n"
        "        if not info.name.endswith('.__main__'):\n"
        "            importlib.import_module(info.name)\n"
        "import lightspeed.scenes as s\n"
        "print(sorted(s.SCENES))\n").format(repo=str(REPO), venv=str(REPO / ".venv"))
    proc = wheel_env.run([str(wheel_env.python), "-c", code], timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "'demo'" in proc.stdout
    _assert_from_wheel(wheel_env, _origins(proc.stderr), "lightspeed.cli.main",
                       "lightspeed.scenes", "lightspeed.compiler.bake.baker",
                       "lightspeed.runtime.session")


def test_scene_script_runs_as_an_installed_module(wheel_env: WheelEnv) -> None:
    out = wheel_env.work / "scenes" / "basic.blend"
    out.parent.mkdir(exist_ok=True)
    proc = wheel_env.run([str(wheel_env.python), "-m", "lightspeed.scenes.basic", str(out)],
                         timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert out.is_file() and out.stat().st_size > 0
    _assert_from_wheel(wheel_env, _origins(proc.stderr), "lightspeed.scenes._common",
                       "lightspeed.scenes.basic")


def test_demo_runs_from_the_wheel(wheel_env: WheelEnv) -> None:
    out = wheel_env.work / "demo"
    lightspeed = wheel_env.python.parent / "lightspeed"
    assert lightspeed.is_file(), "the wheel installed no lightspeed command"
    proc = wheel_env.run([str(lightspeed), "demo", "-o", str(out), "--res", "48x27",
                          "--spp", "1", "--frames", "2", "--json"], timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["command"] == "demo"
    assert Path(report["scene"]).resolve() == (out / "demo.blend").resolve()
    assert report["bake"]["resolution"] == [48, 27]
    assert report["summary"]["lights"] >= 2 and report["summary"]["triangles"] > 0
    assert len(report["frames"]) == 2
    assert report["error"]["finite"]
    for name in ("summary.json", "final.exr", "reference.exr", "frames/frame_001.png"):
        assert (out / name).is_file(), name
    assert json.loads((out / "summary.json").read_text())["bake"]["resolution"] == [48, 27]
    _assert_from_wheel(wheel_env, _origins(proc.stderr), "lightspeed.cli.demo",
                       "lightspeed.compiler.bake.baker", "lightspeed.runtime.session")


def test_bench_demo_runs_from_the_wheel(wheel_env: WheelEnv) -> None:
    out = wheel_env.work / "bench"
    proc = wheel_env.run([str(wheel_env.python.parent / "lightspeed"), "bench", "demo", "-o",
                          str(out),
                          "--res", "32x18", "--cycles-spp", "1", "--converged-spp", "4",
                          "--spp", "1", "--edits", "1", "--no-sweep", "--levels", "3",
                          "--json", "--quiet"], timeout=400)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["resolution"] == [32, 18]
    assert report["cycles"]["converged"]["spp"] == 4
    assert [c["spp"] for c in report["cycles"]["series"]] == [1]
    assert (out / "bench.json").is_file() and (out / "demo.blend").is_file()
    _assert_from_wheel(wheel_env, _origins(proc.stderr), "lightspeed.cli.bench",
                       "lightspeed.cli.demo", "lightspeed.compiler.cycles",
                       "lightspeed.runtime.session")
