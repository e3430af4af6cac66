"""Build the Blender extension: wheels, manifest, zip, and an install check with bpy.

Usage (``make extension``)::

    .venv/bin/python scripts/build_extension.py [--out out] [--no-verify]
        [--platforms linux-x64[,windows-x64,macos-arm64,macos-x64]]

1. ``pip wheel --no-deps``: the project wheel (lightspeed.compiler, .runtime, .cli,
   .scenes, .addon), built from a copy of what pyproject.toml packages (so that a stale
   ``build/`` folder in the checkout cannot put deleted modules into it);
2. the dependency wheels the runtime and the baker need inside Blender, at the versions
   installed in this environment, for each platform of ``--platforms`` (Blender's names;
   default: ``linux-x64``, the one this script verifies), downloaded by platform tag and
   Blender's Python (``pip download --no-deps --only-binary=:all: --platform TAG
   --python-version 3.11``, from the local cache or the package index), never built:
   moderngl, glcontext, OpenImageIO on every platform (a platform without one of them is
   an error), and ``embreex`` (Embree, the CPU shadow tracer) where the index has a
   wheel for that platform: manylinux x86_64 and win_amd64 today, not macOS (its 4.4
   wheels need macOS 13, above Blender's minimum of 11; older macOS has only the 2.17
   line), where the add-on falls back to the GPU tracer with a note
   (``embree_rays.embree_available()``).  Left out: numpy (Blender ships its own; a
   second copy in the same process breaks both) and usd-core (only USD files need it,
   and Blender ships its own ``pxr``);
3. all wheels into ``addon/wheels/``, their paths and the platforms into
   ``addon/blender_manifest.toml`` (Blender installs the wheels matching the system);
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
#: Bundled on every platform: the extension does not work without them.
DEPENDENCIES = ("moderngl", "glcontext", "OpenImageIO")
#: Bundled where the package index has a wheel for the platform; the add-on runs without
#: them (embreex: the GPU tracer instead of Embree, with a note).
OPTIONAL_DEPENDENCIES = ("embreex",)
#: The Python of the Blender versions the manifest admits (4.2 to 5.0 bundle 3.11).
PYTHON_VERSION = "3.11"
#: Blender's platform names -> the wheel platform tags pip may pick for each (Blender's
#: own minimums: glibc 2.28, 64-bit Windows, macOS 11; pip extends a macOS tag to the
#: older macOS versions itself).
PLATFORM_TAGS: dict[str, tuple[str, ...]] = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
                  "manylinux2014_x86_64", "manylinux_2_5_x86_64", "manylinux1_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_11_0_arm64",),
    "macos-x64": ("macosx_11_0_x86_64",),
}
DEFAULT_PLATFORMS = ("linux-x64",)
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


def requirement(name: str, optional: bool) -> str:
    """The pin of dependency ``name``: its installed version; an optional one that is not
    installed here (no wheel for this machine) takes pyproject.toml's version range."""
    try:
        return f"{name}=={md.version(name)}"
    except md.PackageNotFoundError as exc:
        if not optional:
            raise BuildError(f"{name} is not installed in {sys.prefix}; run make setup") from exc
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        deps = tomllib.load(f)["project"]["dependencies"]
    for dep in deps:
        spec = dep.split(";")[0].strip()
        if re.match(rf"{re.escape(name)}\b", spec, re.I):
            return spec
    raise BuildError(f"{name} is neither installed nor in pyproject.toml's dependencies")


def download_wheel(pin: str, platform: str, dest: str) -> str | None:
    """Download the wheel of ``pin`` for Blender platform ``platform`` and Blender's Python
    into ``dest``; returns its file name, or None when the index has none."""
    tags = [a for t in PLATFORM_TAGS[platform] for a in ("--platform", t)]
    abi = "cp" + PYTHON_VERSION.replace(".", "")
    with tempfile.TemporaryDirectory(prefix="lightspeed-whl-") as tmp:
        proc = subprocess.run(
            [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
             "--python-version", PYTHON_VERSION, "--implementation", "cp", "--abi", abi,
             *tags, "-d", tmp, "-q", pin], capture_output=True, text=True)
        found = [f for f in os.listdir(tmp) if f.endswith(".whl")]
        if proc.returncode != 0 or len(found) != 1:
            text = proc.stderr or proc.stdout
            if "No matching distribution" in text or "from versions: none" in text:
                return None
            tail = " | ".join(text.strip().splitlines()[-4:])
            raise BuildError(f"pip download {pin} for {platform} failed "
                             f"(exit {proc.returncode}): {tail}")
        shutil.copy2(os.path.join(tmp, found[0]), os.path.join(dest, found[0]))
        return found[0]


def build_wheels(dest: str, platforms: tuple[str, ...] = DEFAULT_PLATFORMS
                 ) -> tuple[list[str], dict[str, list[str]]]:
    """The project wheel and every platform's dependency wheels, in ``dest``.

    Returns the wheel file names and, per platform, the optional dependencies the package
    index has no wheel for (bundled without them; the add-on falls back).
    """
    if os.path.isdir(dest):
        shutil.rmtree(dest)
    os.makedirs(dest)
    with tempfile.TemporaryDirectory(prefix="lightspeed-src-") as src:
        stage_sources(src)
        _run([sys.executable, "-m", "pip", "wheel", src, "--no-deps",
              "-w", dest, "-q"], "pip wheel (project)")
    missing: dict[str, list[str]] = {p: [] for p in platforms}
    pins = [(requirement(n, False), False) for n in DEPENDENCIES]
    pins += [(requirement(n, True), True) for n in OPTIONAL_DEPENDENCIES]
    for platform in platforms:
        for pin, optional in pins:
            if download_wheel(pin, platform, dest) is not None:
                continue
            if not optional:
                raise BuildError(f"the package index has no {platform} wheel of {pin} for "
                                 f"Python {PYTHON_VERSION}")
            missing[platform].append(pin)
    return sorted(f for f in os.listdir(dest) if f.endswith(".whl")), missing


def write_manifest_wheels(wheels: list[str], version: str,
                          platforms: tuple[str, ...] = DEFAULT_PLATFORMS) -> None:
    """Put ``./wheels/<file>`` entries, the version and the platforms into the manifest."""
    with open(MANIFEST) as f:
        text = f.read()
    body = "".join(f'  "./wheels/{w}",\n' for w in wheels)
    text, n = re.subn(r"^wheels = \[\n(?:.*\n)*?\]", f"wheels = [\n{body}]", text, flags=re.M)
    if n != 1:
        raise BuildError(f"{MANIFEST}: no 'wheels = [...]' list to fill")
    text = re.sub(r'^version = "[^"]*"', f'version = "{version}"', text, flags=re.M)
    line = "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]"
    text, n = re.subn(r"^platforms\s*=.*$", line, text, count=1, flags=re.M)
    if n == 0:
        text = text.replace("blender_version_min", f"{line}\nblender_version_min", 1)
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
    ap.add_argument("--platforms", default=",".join(DEFAULT_PLATFORMS),
                    help="Blender platforms to bundle wheels for, comma-separated "
                         f"({', '.join(PLATFORM_TAGS)}; default: %(default)s)")
    args = ap.parse_args(argv)
    platforms = tuple(p.strip() for p in args.platforms.split(",") if p.strip())
    unknown = [p for p in platforms if p not in PLATFORM_TAGS]
    if unknown or not platforms:
        ap.error(f"--platforms: unknown {', '.join(unknown) or '(none given)'} "
                 f"(known: {', '.join(PLATFORM_TAGS)})")
    # Absolute: the verification runs in another working directory.
    out_dir = os.path.abspath(args.out)
    try:
        version = project_version()
        wheels, missing = build_wheels(os.path.join(ADDON, "wheels"), platforms)
        write_manifest_wheels(wheels, version, platforms)
        path = zip_extension(out_dir, version)
        print(f"wrote {path} ({os.path.getsize(path) / 2**20:.1f} MB) for "
              f"{', '.join(platforms)} with {len(wheels)} wheels: {', '.join(wheels)}")
        for platform, pins in missing.items():
            if pins:
                print(f"note: no {platform} wheel of {', '.join(pins)} on the package "
                      f"index: the add-on falls back there (Embree: the GPU tracer)")
        if not args.no_verify:
            print(f"verified with bpy: {verify(path)}")
    except (BuildError, subprocess.TimeoutExpired, OSError) as exc:
        print(f"build_extension: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
