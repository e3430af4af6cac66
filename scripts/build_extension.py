"""Build the Blender extension: one zip per platform, each checked, and the one for this
machine installed, rendered and unregistered through bpy.

Usage (``make extension``)::

    .venv/bin/python scripts/build_extension.py [--out out] [--no-verify]
        [--platforms linux-x64,windows-x64,macos-arm64,macos-x64]

Why one zip per platform (``out/lightspeed-<version>-<platform>.zip``, ``linux_x64``
etc., the names ``blender --command extension build --split-platforms`` gives): the
extension format also allows one zip listing every platform's wheels (Blender installs
the ones matching the system), but that zip would weigh every platform's OpenImageIO and
Embree (about 60 MB instead of 10-20), and extensions.blender.org takes one file per
platform for the same version (that is what ``--split-platforms`` is for).  Each zip's
manifest names exactly its platform and exactly its wheels, so a zip can never claim a
platform it carries no wheels for.

The Python ABI: Blender 4.2 to 5.0 bundle Python 3.11 (the ``bpy`` 4.2.x-5.0.x modules
on the package index are cp311; 5.1 and later are cp313).  The wheels are cp311 and the
add-on is tested against bpy 5.0.1, so every manifest says ``blender_version_min =
"4.2.0"`` and ``blender_version_max = "5.1.0"`` (exclusive): a Blender 5.1+ does not
offer to install wheels of the wrong ABI.  Admitting 5.1+ means adding its row to
:data:`BLENDER_PYTHONS` (the build then downloads and ships cp313 wheels beside the cp311
ones; Blender installs those of its own Python) once the add-on is tested there.

Steps:

1. ``pip wheel --no-deps``: the project wheel (lightspeed.compiler, .runtime, .cli,
   .scenes, .addon), built from a copy of what pyproject.toml packages (a stale ``build/``
   folder in the checkout cannot put deleted modules into it);
2. per platform, the dependency wheels at the versions installed here, downloaded by
   platform tag and Blender's Python (``pip download --no-deps --only-binary=:all:
   --platform TAG --python-version 3.11 --implementation cp --abi cp311``), never built:
   moderngl, glcontext and OpenImageIO are required (where the installed version has
   no wheel for a platform, the newest in pyproject.toml's range that has one, said in a
   note: moderngl 5.12.0 on macOS x86_64, whose 5.13.0 has none; a platform the index
   has no wheel in range of one of them for is not built, with a message, and the exit
   status is 1); embreex
   (Embree, the CPU shadow tracer) is bundled where the index has a wheel for Blender's
   minimum OS (manylinux x86_64, win_amd64; not macOS: nothing for arm64, and the 4.4
   line Lightspeed uses has no x86_64 wheel for macOS 11), elsewhere the add-on uses its
   fallback tracer and says so.  Left out everywhere: numpy (Blender ships its own; a
   second copy in the same process breaks both) and usd-core (only USD files need it,
   and Blender ships its own ``pxr``).  Every wheel's tags are checked against the
   platform and the Python before it is packed (:func:`wheel_problems`);
3. per platform, the add-on folder (without ``wheels/``) plus its wheels and a manifest
   written from ``addon/blender_manifest.toml`` (``platforms``, ``wheels``, version and
   Blender range filled in) are zipped with the manifest at the zip's root; the tracked
   files in ``addon/`` are not modified;
4. every zip is read back (:func:`check_extension_zip`: manifest, wheels, tags, Blender
   range) and, where the bpy module is installed, validated by Blender's own extension
   validator (``blender_ext.py validate``, what ``blender --command extension validate``
   runs; extensions.blender.org applies the same rules);
5. unless ``--no-verify``: the zip of this machine's platform is installed through bpy
   into a throw-away Blender user folder (``bpy.ops.extensions.package_install_files``)
   in a child Python that cannot see the project checkout (``-S``: no ``.pth`` files,
   so not the editable install); the child checks that ``lightspeed.compiler`` comes from
   the extension's wheels and the LIGHTSPEED engine is registered, renders one 48x27 F12
   frame of the bundled basic scene through it (bake through the compiler service, then
   relight), checks the image, disables the extension and checks that the engine and
   its properties are gone.

Exit status 0 when every requested platform was built and checked (and verified);
1 with a message naming the step and the platform that failed.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata as md
import os
import platform as host
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import tomllib
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ADDON = os.path.join(ROOT, "addon")
MANIFEST = os.path.join(ADDON, "blender_manifest.toml")
PROJECT = "lightspeed"
#: Bundled on every platform: the extension does not work without them.
DEPENDENCIES = ("moderngl", "glcontext", "OpenImageIO")
#: Bundled where the package index has a wheel for the platform; the add-on runs without
#: them (embreex: the fallback shadow tracer instead of Embree, with a note).
OPTIONAL_DEPENDENCIES = ("embreex",)


@dataclasses.dataclass(frozen=True)
class BlenderPython:
    """The Python that Blender versions ``[blender_min, blender_max)`` bundle."""

    blender_min: str
    blender_max: str | None
    python: str


#: Every Blender the extension could admit, with its bundled Python (from the bpy modules
#: on the package index: 4.2.0-5.0.1 are cp311, 5.1.0 and later cp313).
KNOWN_BLENDER_PYTHONS: tuple[BlenderPython, ...] = (
    BlenderPython("4.2.0", "5.1.0", "3.11"),
    BlenderPython("5.1.0", None, "3.13"),
)
#: The rows the manifests admit (contiguous): the wheels are downloaded for each row's
#: Python; the manifest's range is their union.
BLENDER_PYTHONS: tuple[BlenderPython, ...] = KNOWN_BLENDER_PYTHONS[:1]


@dataclasses.dataclass(frozen=True)
class Platform:
    """A Blender platform: the wheel tags pip may pick for it and how to recognise them."""

    name: str
    pip_tags: tuple[str, ...]
    #: ``re.fullmatch`` patterns of one platform tag this platform installs; the groups
    #: ``major``/``minor`` (a glibc or macOS version) must not exceed ``os_max``.
    tag_patterns: tuple[str, ...]
    #: The oldest OS Blender 4.2+ runs on (glibc 2.28, macOS 11): wheels needing a newer
    #: one would not load everywhere the zip installs.
    os_max: tuple[int, int] | None


_MANYLINUX_ALIASES = {"manylinux1": (2, 5), "manylinux2010": (2, 12), "manylinux2014": (2, 17)}
PLATFORMS: dict[str, Platform] = {p.name: p for p in (
    Platform("linux-x64",
             ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
              "manylinux2014_x86_64", "manylinux_2_5_x86_64", "manylinux1_x86_64"),
             (r"manylinux_(?P<major>\d+)_(?P<minor>\d+)_x86_64",
              r"(?P<alias>manylinux1|manylinux2010|manylinux2014)_x86_64"), (2, 28)),
    Platform("windows-x64", ("win_amd64",), (r"win_amd64",), None),
    Platform("macos-arm64", ("macosx_11_0_arm64",),
             (r"macosx_(?P<major>\d+)_(?P<minor>\d+)_(?:arm64|universal2)",), (11, 0)),
    Platform("macos-x64", ("macosx_11_0_x86_64",),
             (r"macosx_(?P<major>\d+)_(?P<minor>\d+)_(?:x86_64|intel|universal2|universal)",),
             (11, 0)),
)}
EXCLUDE_DIRS = {"__pycache__", ".pytest_cache", "wheels"}
_WHEEL_RE = re.compile(r"(?P<name>[^-]+)-(?P<version>[^-]+)(?:-(?P<build>\d[^-]*))?-"
                       r"(?P<python>[^-]+)-(?P<abi>[^-]+)-(?P<platform>[^-]+)\.whl")


class BuildError(RuntimeError):
    """A step failed; the message says which and why."""


# --------------------------------------------------------------------------- versions


def version_tuple(text: str) -> tuple[int, ...]:
    """``"4.2.0"`` -> ``(4, 2, 0)``."""
    try:
        return tuple(int(x) for x in text.split("."))
    except ValueError as exc:
        raise BuildError(f"not a version: {text!r}") from exc


def blender_range(rows: tuple[BlenderPython, ...] | None = None) -> tuple[str, str | None]:
    """The ``(blender_version_min, blender_version_max)`` the rows (default:
    :data:`BLENDER_PYTHONS`) admit (max exclusive, None for open-ended); the rows must be
    contiguous."""
    rows = BLENDER_PYTHONS if rows is None else rows
    for a, b in zip(rows, rows[1:]):
        if a.blender_max != b.blender_min:
            raise BuildError(f"BLENDER_PYTHONS not contiguous at {a.blender_max}")
    return rows[0].blender_min, rows[-1].blender_max


def pythons_for_blender_range(vmin: str, vmax: str | None) -> list[str]:
    """The Pythons bundled by the Blender versions ``[vmin, vmax)`` (from
    :data:`KNOWN_BLENDER_PYTHONS`); a range reaching outside the known rows is an error."""
    lo, hi = version_tuple(vmin), None if vmax is None else version_tuple(vmax)
    known_lo = version_tuple(KNOWN_BLENDER_PYTHONS[0].blender_min)
    if lo < known_lo:
        raise BuildError(f"no known Python for Blender {vmin} (older than "
                         f"{KNOWN_BLENDER_PYTHONS[0].blender_min})")
    pythons = []
    for row in KNOWN_BLENDER_PYTHONS:
        rlo = version_tuple(row.blender_min)
        rhi = None if row.blender_max is None else version_tuple(row.blender_max)
        overlaps = (rhi is None or lo < rhi) and (hi is None or rlo < hi)
        if overlaps and row.python not in pythons:
            pythons.append(row.python)
    return pythons


# --------------------------------------------------------------------------- wheel tags


@dataclasses.dataclass(frozen=True)
class WheelTags:
    """The parts of a wheel file name (PEP 427; compressed tag sets split on dots)."""

    name: str
    version: str
    pythons: tuple[str, ...]
    abis: tuple[str, ...]
    platforms: tuple[str, ...]


def wheel_tags(filename: str) -> WheelTags:
    """Parse a wheel file name; a name that is not one raises BuildError."""
    m = _WHEEL_RE.fullmatch(os.path.basename(filename))
    if not m:
        raise BuildError(f"{filename!r} is not a wheel file name")
    return WheelTags(m["name"], m["version"], tuple(m["python"].split(".")),
                     tuple(m["abi"].split(".")), tuple(m["platform"].split(".")))


def platform_tag_supported(tag: str, platform: str) -> bool:
    """Whether Blender on ``platform`` installs and can load a wheel of platform ``tag``."""
    if tag == "any":
        return True
    spec = PLATFORMS[platform]
    for pattern in spec.tag_patterns:
        m = re.fullmatch(pattern, tag)
        if not m:
            continue
        groups = m.groupdict()
        if groups.get("alias"):
            needed = _MANYLINUX_ALIASES[groups["alias"]]
        elif groups.get("major") is not None:
            needed = (int(groups["major"]), int(groups["minor"]))
        else:
            return True
        return spec.os_max is None or needed <= spec.os_max
    return False


def python_tags_supported(tags: WheelTags, python: str) -> bool:
    """Whether CPython ``python`` ("3.11") loads a wheel of these python/abi tags."""
    major, minor = (int(x) for x in python.split("."))
    cp = f"cp{major}{minor}"
    if "none" in tags.abis:  # pure Python (or a binary without the C API)
        return any(t in (f"py{major}", f"py{major}{minor}", cp) for t in tags.pythons)
    if cp in tags.abis:
        return cp in tags.pythons
    if "abi3" in tags.abis:  # stable ABI: built for cpXY, loads on any later 3.x
        for t in tags.pythons:
            m = re.fullmatch(rf"cp{major}(\d+)", t)
            if m and int(m.group(1)) <= minor:
                return True
    return False


def wheel_problems(filename: str, platform: str, pythons: list[str]) -> list[str]:
    """Why ``filename`` is wrong for ``platform`` and any of ``pythons`` (empty: right)."""
    try:
        tags = wheel_tags(filename)
    except BuildError as exc:
        return [str(exc)]
    problems = []
    if not any(platform_tag_supported(t, platform) for t in tags.platforms):
        problems.append(f"{filename}: platform tag {'.'.join(tags.platforms)} is not "
                        f"{platform} (or needs a newer OS than Blender's minimum)")
    problems += [f"{filename}: does not load on Python {py} "
                 f"({'.'.join(tags.pythons)}-{'.'.join(tags.abis)})"
                 for py in pythons if not python_tags_supported(tags, py)]
    return problems


def wheel_pythons(filename: str, pythons: list[str]) -> list[str]:
    """Which of ``pythons`` load ``filename``."""
    tags = wheel_tags(filename)
    return [py for py in pythons if python_tags_supported(tags, py)]


# --------------------------------------------------------------------------- wheels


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
    ignore = shutil.ignore_patterns(*EXCLUDE_DIRS, "*.pyc", "*.zip")
    for folder in sorted(set(project["tool"]["setuptools"]["package-dir"].values())):
        shutil.copytree(os.path.join(ROOT, folder), os.path.join(dest, folder),
                        ignore=ignore)


def build_project_wheel(dest: str) -> str:
    """Build the project wheel into ``dest``; returns its path."""
    os.makedirs(dest, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="lightspeed-src-") as src, \
            tempfile.TemporaryDirectory(prefix="lightspeed-whl-") as tmp:
        stage_sources(src)
        # Offline: this environment's setuptools, no index (as tests/cli/test_wheel.py).
        _run([sys.executable, "-m", "pip", "wheel", src, "--no-deps", "--no-build-isolation",
              "--no-index", "-w", tmp, "-q"], "pip wheel (project)")
        found = [f for f in os.listdir(tmp) if f.endswith(".whl")]
        if len(found) != 1:
            raise BuildError(f"pip wheel (project) wrote {found or 'no wheel'}")
        shutil.copy2(os.path.join(tmp, found[0]), os.path.join(dest, found[0]))
        return os.path.join(dest, found[0])


def project_range(name: str) -> str | None:
    """The version range of dependency ``name`` in pyproject.toml (``"moderngl>=5.10,<6"``),
    without its environment marker, or None."""
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        deps = tomllib.load(f)["project"]["dependencies"]
    for dep in deps:
        spec = dep.split(";")[0].strip()
        if re.match(rf"{re.escape(name)}(?![\w.-])", spec, re.I):
            return spec
    return None


def requirements(name: str, optional: bool) -> list[str]:
    """The pins to try for dependency ``name``, best first: the version installed here
    (the one the tests ran with), then pyproject.toml's range (for a platform the
    installed version has no wheel for: pip takes the newest in range that has one)."""
    pins = []
    try:
        pins.append(f"{name}=={md.version(name)}")
    except md.PackageNotFoundError as exc:
        if not optional:
            raise BuildError(f"{name} is not installed in {sys.prefix}; run make setup") from exc
    spec = project_range(name)
    if spec is not None and spec not in pins:
        pins.append(spec)
    if not pins:
        raise BuildError(f"{name} is neither installed nor in pyproject.toml's dependencies")
    return pins


def download_wheel(pin: str, platform: str, python: str, dest: str) -> str | None:
    """Download the wheel of ``pin`` for Blender platform ``platform`` and CPython
    ``python`` into ``dest``; returns its path, or None when the index has none.  Any
    other failure (no network, an index error) raises BuildError."""
    tags = [a for t in PLATFORMS[platform].pip_tags for a in ("--platform", t)]
    abi = "cp" + python.replace(".", "")
    with tempfile.TemporaryDirectory(prefix="lightspeed-dl-") as tmp:
        proc = subprocess.run(
            [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
             "--python-version", python, "--implementation", "cp", "--abi", abi,
             # -vv: pip says "no matching distribution" for an index it could not
             # reach too; only its debug lines tell the two apart.
             *tags, "-d", tmp, "-vv", pin], capture_output=True, text=True)
        found = [f for f in os.listdir(tmp) if f.endswith(".whl")]
        if proc.returncode != 0 or len(found) != 1:
            text = proc.stderr + proc.stdout
            unreachable = [ln.strip() for ln in text.splitlines()
                           if ln.strip().startswith("Could not fetch URL")]
            if unreachable:
                raise BuildError(f"pip download {pin} for {platform} (Python {python}): the "
                                 f"package index was not reached: {unreachable[0][:300]}")
            if "No matching distribution" in text or "from versions: none" in text:
                return None
            tail = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
            raise BuildError(f"pip download {pin} for {platform} (Python {python}) failed "
                             f"(exit {proc.returncode}): {tail}")
        shutil.copy2(os.path.join(tmp, found[0]), os.path.join(dest, found[0]))
        return os.path.join(dest, found[0])


@dataclasses.dataclass
class PlatformWheels:
    """What one platform's zip carries: wheel paths, and the optional pins left out."""

    platform: str
    wheels: list[str]
    missing_optional: list[str]
    #: Dependencies bundled at another version than the one installed here, and why.
    substituted: list[str] = dataclasses.field(default_factory=list)


def fetch_platform_wheels(platform: str, project_wheel: str, dest: str,
                          pythons: list[str]) -> PlatformWheels:
    """The project wheel plus every dependency wheel of ``platform`` for each of
    ``pythons``, in ``dest``, each checked by :func:`wheel_problems`.  Raises BuildError
    when a required wheel is missing or a download fails."""
    os.makedirs(dest, exist_ok=True)
    wheels = [shutil.copy2(project_wheel, os.path.join(dest, os.path.basename(project_wheel)))]
    missing: list[str] = []
    notes: list[str] = []
    names = [(n, False) for n in DEPENDENCIES] + [(n, True) for n in OPTIONAL_DEPENDENCIES]
    for name, optional in names:
        pins = requirements(name, optional)
        for pin in pins:
            got = [download_wheel(pin, platform, py, dest) for py in pythons]
            if all(g is not None for g in got):  # all or nothing: not some Pythons only
                wheels += sorted({g for g in got if g is not None})
                if pin != pins[0]:
                    chosen = ", ".join(sorted({wheel_tags(g).version for g in got if g}))
                    notes.append(f"{name} {chosen} (the newest of {pin} with a {platform} "
                                 f"wheel; {pins[0]} has none)")
                break
        else:
            if not optional:
                raise BuildError(f"the package index has no {platform} wheel of "
                                 f"{' or '.join(pins)} for Python {', '.join(pythons)}")
            missing.append(pins[0])
    problems = [p for w in wheels for p in wheel_problems(
        os.path.basename(w), platform, wheel_pythons(os.path.basename(w), pythons) or pythons)]
    if problems:
        raise BuildError("; ".join(problems))
    return PlatformWheels(platform, wheels, missing, notes)


# --------------------------------------------------------------------------- manifest, zip


def manifest_text(template: str, version: str, platform: str, wheels: list[str],
                  missing_optional: list[str],
                  rows: tuple[BlenderPython, ...] | None = None) -> str:
    """The manifest of one platform's zip, from ``addon/blender_manifest.toml``: its
    version, ``platforms = [platform]``, the Blender range of ``rows`` and
    ``wheels = ["./wheels/<file>", ...]`` (``rows``: :data:`BLENDER_PYTHONS` by default)."""
    vmin, vmax = blender_range(rows)

    def put(text: str, key: str, value: str | None) -> str:
        line = f"{key} = {value}" if value is not None else ""
        text, n = re.subn(rf"^{key}\s*=.*$\n?", line + ("\n" if line else ""), text,
                          count=1, flags=re.M)
        if n == 0 and line:
            text, n = re.subn(r"^(blender_version_min\s*=.*\n)", rf"\g<1>{line}\n", text,
                              count=1, flags=re.M)
            if n == 0:
                raise BuildError(f"{MANIFEST}: no blender_version_min line to put {key} by")
        return text

    text = put(template, "version", f'"{version}"')
    text = put(text, "platforms", f'["{platform}"]')
    text = put(text, "blender_version_min", f'"{vmin}"')
    text = put(text, "blender_version_max", None if vmax is None else f'"{vmax}"')
    body = "".join(f'  "./wheels/{os.path.basename(w)}",\n' for w in sorted(wheels))
    note = "".join(f"# Not bundled (no {platform} wheel on the package index): {pin}; the "
                   f"add-on falls back and says so.\n" for pin in missing_optional)
    text, n = re.subn(r"^wheels = \[(?:\]|\n(?:.*\n)*?\])\n?", f"{note}wheels = [\n{body}]\n",
                      text, count=1, flags=re.M)
    if n != 1:
        raise BuildError(f"{MANIFEST}: no 'wheels = [...]' list to fill")
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BuildError(f"the manifest written for {platform} is not TOML: {exc}") from exc
    return text


def zip_name(version: str, platform: str) -> str:
    """``lightspeed-0.1.0-linux_x64.zip``: Blender's ``--split-platforms`` naming."""
    return f"{PROJECT}-{version}-{platform.replace('-', '_')}.zip"


def _addon_files(addon_dir: str) -> list[tuple[str, str]]:
    """(absolute path, path in the zip) of the add-on's own files: not the root's
    ``wheels/`` or manifest (written separately), no caches, dot files or zips."""
    files = []
    for dirpath, dirs, names in os.walk(addon_dir):
        rel_dir = os.path.relpath(dirpath, addon_dir)
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")
                         and d not in ("__pycache__", ".pytest_cache")
                         and not (rel_dir == "." and d == "wheels"))
        for n in sorted(names):
            rel = os.path.normpath(os.path.join(rel_dir, n)).replace(os.sep, "/")
            if n.startswith(".") or n.endswith((".pyc", ".zip")) or rel == "blender_manifest.toml":
                continue
            files.append((os.path.join(dirpath, n), rel))
    return files


def assemble_zip(pw: PlatformWheels, out_dir: str, version: str,
                 addon_dir: str = ADDON) -> str:
    """Write ``out_dir/<zip_name>``: the manifest (from ``addon_dir``'s template) at the
    root, the add-on's files, ``wheels/`` with the platform's wheels (stored: they are
    zips already).  Written to a temporary name, then renamed."""
    with open(os.path.join(addon_dir, "blender_manifest.toml")) as f:
        template = f.read()
    text = manifest_text(template, version, pw.platform, pw.wheels, pw.missing_optional)
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, zip_name(version, pw.platform))
    tmp = os.path.join(out_dir, "." + os.path.basename(path))
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as z:
            z.writestr("blender_manifest.toml", text)
            for full, rel in _addon_files(addon_dir):
                z.write(full, rel)
            for w in sorted(pw.wheels):
                z.write(w, "wheels/" + os.path.basename(w), compress_type=zipfile.ZIP_STORED)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def check_extension_zip(path: str) -> list[str]:
    """Read a built zip back; returns what is wrong (empty: nothing).

    Checks: the manifest is at the root and is TOML; it names exactly one known platform,
    the one in the zip's name; every listed wheel is in the zip under ``wheels/`` and
    every wheel in the zip is listed; every wheel's platform tag is that platform's and
    its Python tags load on every Python that the Blender versions
    ``[blender_version_min, blender_version_max)`` bundle (a wheel built for one of several
    Pythons must have a sibling for each other); the required dependencies and the project
    are there.
    """
    problems: list[str] = []
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        if "blender_manifest.toml" not in names:
            return [f"{path}: no blender_manifest.toml at the zip's root"]
        try:
            manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            return [f"{path}: manifest is not TOML: {exc}"]
    if "__init__.py" not in names:
        problems.append(f"{path}: no __init__.py at the zip's root")
    platforms = manifest.get("platforms") or []
    if len(platforms) != 1 or platforms[0] not in PLATFORMS:
        return problems + [f"{path}: platforms = {platforms}, expected one of {list(PLATFORMS)}"]
    platform = platforms[0]
    if not os.path.basename(path).endswith(f"-{platform.replace('-', '_')}.zip"):
        problems.append(f"{path}: the name does not end in -{platform.replace('-', '_')}.zip")
    try:
        pythons = pythons_for_blender_range(manifest.get("blender_version_min", "0"),
                                            manifest.get("blender_version_max"))
    except BuildError as exc:
        return problems + [f"{path}: {exc}"]
    listed = manifest.get("wheels") or []
    files = [w[2:] if w.startswith("./") else w for w in listed]
    for f in files:
        if f not in names:
            problems.append(f"{path}: manifest lists {f}, not in the zip")
    unlisted = sorted(n for n in names if n.endswith(".whl") and n not in files)
    problems += [f"{path}: {n} is in the zip but not in the manifest" for n in unlisted]
    by_project: dict[str, set[str]] = {}
    for f in files:
        base = os.path.basename(f)
        ok = wheel_pythons(base, pythons) if _WHEEL_RE.fullmatch(base) else []
        problems += wheel_problems(base, platform, ok or pythons)
        name = re.sub(r"[-_.]+", "_", wheel_tags(base).name.lower()) if ok else base
        by_project.setdefault(name, set()).update(ok)
    for name, ok in by_project.items():
        lacking = [py for py in pythons if py not in ok]
        if ok and lacking:
            problems.append(f"{path}: no {name} wheel for Python {', '.join(lacking)} "
                            f"(Blender {manifest.get('blender_version_min')} to "
                            f"{manifest.get('blender_version_max') or 'any'})")
    for dep in (PROJECT, *DEPENDENCIES):
        if re.sub(r"[-_.]+", "_", dep.lower()) not in by_project:
            problems.append(f"{path}: no {dep} wheel")
    return problems


def blender_validator() -> str | None:
    """Blender's own ``blender_ext.py`` (from the installed bpy module), or None."""
    try:
        import importlib.util
        spec = importlib.util.find_spec("bpy")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    for loc in spec.submodule_search_locations:
        for version in sorted(os.listdir(loc), reverse=True):
            p = os.path.join(loc, version, "scripts", "addons_core", "bl_pkg", "cli",
                             "blender_ext.py")
            if os.path.isfile(p):
                return p
    return None


def blender_validate(path: str) -> str | None:
    """Run Blender's validator on the zip (what extensions.blender.org checks); returns
    None when it passes or is not installed, else its messages."""
    script = blender_validator()
    if script is None:
        return None
    proc = subprocess.run([sys.executable, script, "validate", path], capture_output=True,
                          text=True, timeout=120)
    if proc.returncode != 0 or "FATAL_ERROR" in proc.stdout + proc.stderr:
        return " | ".join((proc.stdout + proc.stderr).strip().splitlines()[-6:])
    return None


# --------------------------------------------------------------------------- verify


def this_platform() -> str | None:
    """Blender's name of this machine's platform, when it is one we build."""
    system = {"linux": "linux", "windows": "windows", "darwin": "macos"}.get(
        host.system().lower())
    machine = {"x86_64": "x64", "amd64": "x64", "arm64": "arm64", "aarch64": "arm64"}.get(
        host.machine().lower())
    name = f"{system}-{machine}"
    return name if name in PLATFORMS else None


_VERIFY = r"""
import importlib.abc, os, sys
sys.path.append(sys.argv[1])  # site-packages without its .pth files: no editable install
zip_path, home, hidden = sys.argv[2], sys.argv[3], set(filter(None, sys.argv[4].split(",")))
class Hide(importlib.abc.MetaPathFinder):  # a platform without these wheels
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in hidden:
            raise ImportError(f"No module named {name!r} (hidden by the verification)")
        return None
sys.meta_path.insert(0, Hide())
import bpy
res = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                               enable_on_install=True)
print("INSTALL", res)
import addon_utils
mods = [m.__name__ for m in addon_utils.modules() if m.__name__.endswith(".lightspeed")]
print("MODULES", mods)
import lightspeed.compiler, lightspeed.scenes
src = os.path.realpath(lightspeed.compiler.__file__)
print("FROM", src)
assert src.startswith(os.path.realpath(home)), f"lightspeed.compiler from {src}"
def engine_registered():
    return any(getattr(c, "bl_idname", "") == "LIGHTSPEED" and c.is_registered
               for c in bpy.types.RenderEngine.__subclasses__())
print("ENGINE", engine_registered())
assert engine_registered(), "the LIGHTSPEED engine is not registered"
sc = lightspeed.scenes.build("basic", os.path.join(home, "assets"))
# The scene builder's factory reset disables add-ons: enable the installed one again.
if not engine_registered():
    bpy.ops.preferences.addon_enable(module=mods[0])
print("ENGINE", engine_registered(), "after the scene's factory reset")
sc = bpy.context.scene
sc.render.engine = "LIGHTSPEED"
sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 48, 27, 100
sc.lightspeed.samples = 2
sc.lightspeed.cache_root = os.path.join(home, "cache")
sc.render.image_settings.file_format = "PNG"
sc.render.filepath = os.path.join(home, "f12.png")
print("RENDER", bpy.ops.render.render(write_still=True))
img = bpy.data.images.load(sc.render.filepath)
px = list(img.pixels)
lit = max(max(px[i:i + 3]) for i in range(0, len(px), 4))
print("IMAGE", img.size[0], img.size[1], "max", round(lit, 4))
assert tuple(img.size) == (48, 27) and lit > 0.05, "the F12 image is empty"
for m in hidden:
    print("HIDDEN", m, "imported" if m in sys.modules else "not imported")
module = mods[0]
bpy.ops.preferences.addon_disable(module=module)
gone = not hasattr(bpy.types.Scene, "lightspeed") and not engine_registered()
print("UNREGISTERED", gone)
assert gone, "the engine or its properties stayed registered"
print("VERIFY OK")
"""


#: What ``verify(hide=...)`` can take away, to play a platform that lacks it: a Python
#: distribution (its import fails) or ``"gl43"`` (Mesa capped at OpenGL 4.1, as macOS).
HIDEABLE = ("embreex", "gl43")


def verify(zip_path: str, timeout: float = 600, hide: tuple[str, ...] = ()) -> list[str]:
    """Install the zip through bpy in a throw-away user folder, render one F12 frame with
    the LIGHTSPEED engine, unregister; returns the child's report lines.  ``hide``
    (names from :data:`HIDEABLE`) plays a platform without those parts: their wheels
    cannot be imported, or the OpenGL device stops at 4.1."""
    unknown = [h for h in hide if h not in HIDEABLE]
    if unknown:
        raise BuildError(f"verify: cannot hide {', '.join(unknown)} (known: "
                         f"{', '.join(HIDEABLE)})")
    site_packages = sysconfig.get_paths()["purelib"]
    with tempfile.TemporaryDirectory(prefix="lightspeed-ext-") as home:
        env = dict(os.environ, BLENDER_USER_RESOURCES=home, HOME=home,
                   XDG_CACHE_HOME=os.path.join(home, "cache"))
        env.pop("PYTHONPATH", None)  # not the project checkout: only the zip's wheels
        if "gl43" in hide:  # Mesa reports 4.1 core and refuses GLSL 4.30, as macOS does
            env.update(MESA_GL_VERSION_OVERRIDE="4.1", MESA_GLSL_VERSION_OVERRIDE="410")
        modules = ",".join(h for h in hide if h != "gl43")
        proc = subprocess.run([sys.executable, "-S", "-c", _VERIFY, site_packages,
                               os.path.abspath(zip_path), home, modules],
                              capture_output=True, text=True, env=env, cwd=home,
                              timeout=timeout)
        keys = ("INSTALL", "MODULES", "FROM", "ENGINE", "RENDER", "IMAGE", "HIDDEN",
                "UNREGISTERED", "VERIFY", "Info: Lightspeed")
        report = [ln for ln in proc.stdout.splitlines() if ln.startswith(keys)]
        if proc.returncode != 0 or "VERIFY OK" not in proc.stdout:
            tail = " | ".join((proc.stdout + proc.stderr).strip().splitlines()[-8:])
            raise BuildError(f"installing {zip_path} with bpy, rendering F12 and "
                             f"unregistering failed: {tail}")
        return report


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    """Build, check (and verify) one extension zip per platform."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "out"),
                    help="folder for the zips (default: %(default)s)")
    ap.add_argument("--no-verify", action="store_true",
                    help="skip installing and rendering the zip of this platform with bpy")
    ap.add_argument("--platforms", default=",".join(PLATFORMS),
                    help=f"Blender platforms, comma-separated (default: %(default)s)")
    args = ap.parse_args(argv)
    platforms = tuple(p.strip() for p in args.platforms.split(",") if p.strip())
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown or not platforms:
        ap.error(f"--platforms: unknown {', '.join(unknown) or '(none given)'} "
                 f"(known: {', '.join(PLATFORMS)})")
    # Absolute at once: pip and the verification run in other working directories.
    out_dir = os.path.abspath(args.out)
    failed: dict[str, str] = {}
    built: dict[str, str] = {}
    try:
        version = project_version()
        pythons = [row.python for row in BLENDER_PYTHONS]
        vmin, vmax = blender_range()
        os.makedirs(out_dir, exist_ok=True)
        legacy = os.path.join(out_dir, f"{PROJECT}-{version}.zip")
        if os.path.exists(legacy):  # the single-platform zip of earlier builds
            os.unlink(legacy)
            print(f"removed {legacy} (replaced by one zip per platform)")
        with tempfile.TemporaryDirectory(prefix="lightspeed-ext-build-") as work:
            project_wheel = build_project_wheel(os.path.join(work, "project"))
            for platform in platforms:
                stale = os.path.join(out_dir, zip_name(version, platform))
                if os.path.exists(stale):
                    os.unlink(stale)  # a platform that fails now leaves no old zip
                try:
                    pw = fetch_platform_wheels(platform, project_wheel,
                                               os.path.join(work, platform), pythons)
                    path = assemble_zip(pw, out_dir, version)
                    problems = check_extension_zip(path)
                    if (msg := blender_validate(path)) is not None:
                        problems.append(f"Blender's validator: {msg}")
                    if problems:
                        os.unlink(path)
                        raise BuildError("; ".join(problems))
                except BuildError as exc:
                    failed[platform] = str(exc)
                    print(f"build_extension: {platform}: not built: {exc}", file=sys.stderr)
                    continue
                built[platform] = path
                names = ", ".join(os.path.basename(w) for w in pw.wheels)
                print(f"wrote {path} ({os.path.getsize(path) / 2**20:.1f} MB; Blender {vmin} "
                      f"to {vmax or 'any'} (exclusive), Python {', '.join(pythons)}): {names}")
                for note in pw.substituted:
                    print(f"note: {platform}: {note}")
                for pin in pw.missing_optional:
                    print(f"note: {platform}: no wheel of {pin} on the package index: "
                          f"shadow rays on the CPU use the numpy BVH there (the session's "
                          f"note, shown in the status panel, says so)")
        target = this_platform()
        if not args.no_verify:
            if target in built:
                for line in verify(built[target]):
                    print(f"verified {target} with bpy: {line}")
            elif target in platforms:
                failed.setdefault(target, "not verified: its zip was not built")
            else:
                print(f"note: this machine ({host.system()} {host.machine()}) is none of the "
                      f"platforms built: nothing verified with bpy")
    except (BuildError, subprocess.TimeoutExpired, OSError) as exc:
        print(f"build_extension: error: {exc}", file=sys.stderr)
        return 1
    if failed:
        print(f"build_extension: error: not built or not verified: {', '.join(failed)}; "
              f"built: {', '.join(built) or 'none'}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
