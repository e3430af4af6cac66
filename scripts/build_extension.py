"""Build the Blender extension: wheels, manifest, zip, and an install check with bpy.

Usage (``make extension``)::

    .venv/bin/python scripts/build_extension.py [--out out] [--no-verify]

1. ``pip wheel --no-deps``: the project wheel (lightspeed.compiler, .runtime, .cli,
   .scenes, .addon), built from a copy of what pyproject.toml packages (so that a stale
   ``build/`` folder in the checkout cannot put deleted modules into it);
2. the dependency wheels the runtime and the baker need inside Blender, at the versions
   installed in this environment (``pip download --no-deps --only-binary=:all:``, from
   the local cache or the package index): moderngl, glcontext, OpenImageIO.  Left out:
   numpy (Blender ships its own; a second copy in the same process breaks both) and
   usd-core (only USD files need it, and Blender ships its own ``pxr``);
3. all wheels into ``addon/wheels/`` and their paths into ``addon/blender_manifest.toml``;
4. the zip ``out/lightspeed-<version>.zip``: ``blender --command extension build`` when a
   ``blender`` binary exists, else the same layout in Python (the add-on folder's
   contents at the zip's root);
5. unless ``--no-verify``: a child process with the bpy module and a temporary user
   folder installs the zip (``bpy.ops.extensions.package_install_files``) and checks that
   the LIGHTSPEED engine registers.

Exit status 0 on success; 1 with a message naming the step that failed.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ADDON = os.path.join(ROOT, "addon")
MANIFEST = os.path.join(ADDON, "blender_manifest.toml")
DEPENDENCIES = ("moderngl", "glcontext", "OpenImageIO")
EXCLUDE_DIRS = {"__pycache__", ".pytest_cache"}


class BuildError(RuntimeError):
    """A step failed; the message says which and why."""


def _run(cmd: list[str], what: str) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-4:])
        raise BuildError(f"{what} failed (exit {proc.returncode}): {tail}")
    return proc.stdout


def project_version() -> str:
    """The version in pyproject.toml."""
    with open(os.path.join(ROOT, "pyproject.toml")) as f:
        m = re.search(r'^version\s*=\s*"([^"]+)"', f.read(), re.M)
    if not m:
        raise BuildError("pyproject.toml has no version")
    return m.group(1)


def stage_sources(dest: str) -> None:
    """Copy what the wheel is built from into ``dest``: pyproject.toml, the readme and
    each package folder of ``[tool.setuptools.package-dir]`` (no caches, no wheels)."""
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        project = tomllib.load(f)
    readme = project["project"].get("readme")
    for name in ("pyproject.toml", *([readme] if readme else [])):
        shutil.copy2(os.path.join(ROOT, name), os.path.join(dest, name))
    ignore = shutil.ignore_patterns(*EXCLUDE_DIRS, "*.pyc", "wheels", "*.zip")
    for folder in sorted(set(project["tool"]["setuptools"]["package-dir"].values())):
        shutil.copytree(os.path.join(ROOT, folder), os.path.join(dest, folder),
                        ignore=ignore)


def build_wheels(dest: str) -> list[str]:
    """The project wheel and the dependency wheels, in ``dest``; returns file names."""
    if os.path.isdir(dest):
        shutil.rmtree(dest)
    os.makedirs(dest)
    with tempfile.TemporaryDirectory(prefix="lightspeed-src-") as src:
        stage_sources(src)
        _run([sys.executable, "-m", "pip", "wheel", src, "--no-deps",
              "-w", dest, "-q"], "pip wheel (project)")
    pins = []
    for name in DEPENDENCIES:
        try:
            pins.append(f"{name}=={md.version(name)}")
        except md.PackageNotFoundError as exc:
            raise BuildError(f"{name} is not installed in {sys.prefix}; run make setup") from exc
    _run([sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
          "-d", dest, "-q", *pins], f"pip download ({', '.join(pins)})")
    return sorted(f for f in os.listdir(dest) if f.endswith(".whl"))


def write_manifest_wheels(wheels: list[str], version: str) -> None:
    """Put ``./wheels/<file>`` entries (and the version) into the manifest."""
    with open(MANIFEST) as f:
        text = f.read()
    body = "".join(f'  "./wheels/{w}",\n' for w in wheels)
    text, n = re.subn(r"^wheels = \[\n(?:.*\n)*?\]", f"wheels = [\n{body}]", text, flags=re.M)
    if n != 1:
        raise BuildError(f"{MANIFEST}: no 'wheels = [...]' list to fill")
    text = re.sub(r'^version = "[^"]*"', f'version = "{version}"', text, flags=re.M)
    if not re.search(r"^platforms\s*=", text, re.M):
        text = text.replace("blender_version_min", 'platforms = ["linux-x64"]\n'
                            "blender_version_min", 1)
    with open(MANIFEST, "w") as f:
        f.write(text)


def zip_extension(out_dir: str, version: str) -> str:
    """The extension zip (Blender's own build when a blender binary exists)."""
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, f"lightspeed-{version}.zip")
    if os.path.exists(path):
        os.unlink(path)
    blender = shutil.which("blender")
    if blender:
        _run([blender, "--command", "extension", "build", "--source-dir", ADDON,
              "--output-filepath", path], "blender --command extension build")
        return path
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for dirpath, dirs, files in os.walk(ADDON):
            dirs[:] = sorted(d for d in dirs if d not in EXCLUDE_DIRS)
            for f in sorted(files):
                if f.endswith((".pyc", ".zip")):
                    continue
                full = os.path.join(dirpath, f)
                z.write(full, os.path.relpath(full, ADDON))
    return path


_VERIFY = r"""
import os, sys
import bpy
zip_path = sys.argv[-1]
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                         enable_on_install=True)
import addon_utils
names = [m.__name__ for m in addon_utils.modules() if m.__name__.endswith("lightspeed")]
engines = {getattr(c, "bl_idname", "") for c in bpy.types.RenderEngine.__subclasses__()}
print("MODULES", names)
print("ENGINE", "LIGHTSPEED" in engines)
"""


def verify(zip_path: str) -> str:
    """Install the zip with the bpy module in a temporary user folder; check the engine."""
    with tempfile.TemporaryDirectory(prefix="lightspeed-ext-") as home:
        env = dict(os.environ, BLENDER_USER_RESOURCES=home, HOME=home,
                   XDG_CACHE_HOME=os.path.join(home, "cache"))
        # Not the project checkout: the extension must work from its own wheels.
        env.pop("PYTHONPATH", None)
        proc = subprocess.run([sys.executable, "-c", _VERIFY, zip_path], capture_output=True,
                              text=True, env=env, cwd=home, timeout=600)
        out = proc.stdout + proc.stderr
        if proc.returncode != 0 or "ENGINE True" not in proc.stdout:
            tail = " | ".join(out.strip().splitlines()[-8:])
            raise BuildError(f"installing {zip_path} with bpy did not register the "
                             f"LIGHTSPEED engine: {tail}")
        return next((ln for ln in proc.stdout.splitlines() if ln.startswith("MODULES")), "")


def main(argv: list[str] | None = None) -> int:
    """Build (and verify) the extension zip."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "out"))
    ap.add_argument("--no-verify", action="store_true")
    args = ap.parse_args(argv)
    try:
        version = project_version()
        wheels = build_wheels(os.path.join(ADDON, "wheels"))
        write_manifest_wheels(wheels, version)
        path = zip_extension(args.out, version)
        print(f"wrote {path} ({os.path.getsize(path) / 2**20:.1f} MB) with "
              f"{len(wheels)} wheels: {', '.join(wheels)}")
        if not args.no_verify:
            print(f"verified with bpy: {verify(path)}")
    except (BuildError, subprocess.TimeoutExpired, OSError) as exc:
        print(f"build_extension: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
