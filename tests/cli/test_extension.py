"""The extension zips of ``scripts/build_extension.py`` (``make extension``).

Offline: every platform's zip is built through the script's own functions
(``fetch_platform_wheels``, ``assemble_zip``) from small fake wheels (empty zips named as
the package index names that platform's real wheels), then read back by
``check_extension_zip``, the check the build applies to the real zips: one platform per
manifest, named in the zip's file name, every wheel listed and present, every wheel's
platform tag that platform's and its Python tags those of every Blender the manifest's
``blender_version_min``/``max`` admit.  Wrong zips (a Windows wheel in the Linux zip, an
open-ended Blender range with cp311 wheels, an unlisted wheel, a missing dependency)
must be caught.  Where ``make extension`` has left real zips in ``out/``, they are
checked the same way, and the Linux one is installed, rendered and unregistered with
bpy (``verify``; on a clean clone, a zip with the real project wheel only).
"""

from __future__ import annotations

import importlib.util
import os
import re
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("build_extension",
                                               REPO / "scripts" / "build_extension.py")
be = importlib.util.module_from_spec(_spec)
sys.modules["build_extension"] = be
_spec.loader.exec_module(be)

#: What the package index serves for Python 3.11 (file names as of 2026-12; macOS x86_64
#: has moderngl only up to 5.12, and no embreex 4.4 for macOS at Blender's minimum).
INDEX: dict[str, dict[str, str | None]] = {
    "linux-x64": {
        "moderngl": "moderngl-5.13.0-cp311-cp311-manylinux2014_x86_64.manylinux_2_17_x86_64"
                    ".manylinux_2_28_x86_64.whl",
        "glcontext": "glcontext-3.3.0-cp311-cp311-manylinux1_x86_64.manylinux_2_28_x86_64"
                     ".manylinux_2_5_x86_64.whl",
        "OpenImageIO": "openimageio-3.0.21.0-cp311-cp311-manylinux_2_27_x86_64"
                       ".manylinux_2_28_x86_64.whl",
        "embreex": "embreex-4.4.0.post1-cp311-cp311-manylinux_2_27_x86_64"
                   ".manylinux_2_28_x86_64.whl",
    },
    "windows-x64": {
        "moderngl": "moderngl-5.13.0-cp311-cp311-win_amd64.whl",
        "glcontext": "glcontext-3.3.0-cp311-cp311-win_amd64.whl",
        "OpenImageIO": "openimageio-3.0.21.0-cp311-cp311-win_amd64.whl",
        "embreex": "embreex-4.4.0.post1-cp311-cp311-win_amd64.whl",
    },
    "macos-arm64": {
        "moderngl": "moderngl-5.13.0-cp311-cp311-macosx_11_0_arm64.whl",
        "glcontext": "glcontext-3.3.0-cp311-cp311-macosx_11_0_arm64.whl",
        "OpenImageIO": "openimageio-3.0.21.0-cp311-cp311-macosx_11_0_arm64.whl",
        "embreex": None,
    },
    "macos-x64": {
        "moderngl": "moderngl-5.12.0-cp311-cp311-macosx_10_9_x86_64.whl",
        "glcontext": "glcontext-3.3.0-cp311-cp311-macosx_10_9_x86_64.whl",
        "OpenImageIO": "openimageio-3.0.21.0-cp311-cp311-macosx_10_15_x86_64.whl",
        "embreex": None,
    },
}


def _fake_wheel(path: Path) -> str:
    with zipfile.ZipFile(path, "w"):
        pass
    return str(path)


@pytest.fixture
def fake_index(monkeypatch):
    """``download_wheel`` answers from :data:`INDEX` with empty wheel files; the pins are
    fixed (not this environment's versions)."""
    asked: list[tuple[str, str, str]] = []

    def download(pin: str, platform: str, python: str, dest: str) -> str | None:
        asked.append((pin, platform, python))
        name = re.split(r"[=<>!~]", pin, maxsplit=1)[0]
        wheel = INDEX[platform][name]
        if wheel is None or python != "3.11":
            return None
        if "==" in pin and be.wheel_tags(wheel).version != pin.split("==")[1]:
            return None  # the exact pin has no wheel here; the range will
        return _fake_wheel(Path(dest) / wheel)

    pins = {"moderngl": "5.13.0", "glcontext": "3.3.0", "OpenImageIO": "3.0.21.0",
            "embreex": "4.4.0.post1"}
    ranges = {"moderngl": "moderngl>=5.10,<6", "glcontext": "glcontext>=3,<4",
              "OpenImageIO": "OpenImageIO>=3.0,<3.1", "embreex": "embreex>=4.4,<4.5"}
    monkeypatch.setattr(be, "download_wheel", download)
    monkeypatch.setattr(be, "requirements",
                        lambda name, optional: [f"{name}=={pins[name]}", ranges[name]])
    return asked


@pytest.fixture
def project_wheel(tmp_path) -> str:
    """A fake project wheel (the real one is built by pip, which the wheel test covers)."""
    (tmp_path / "project").mkdir()
    return _fake_wheel(tmp_path / "project" / "lightspeed-0.1.0-py3-none-any.whl")


def _build(platform: str, tmp_path: Path, project_wheel: str) -> str:
    pw = be.fetch_platform_wheels(platform, project_wheel, str(tmp_path / platform),
                                  ["3.11"])
    return be.assemble_zip(pw, str(tmp_path / "out"), "0.1.0")


def _manifest(path: str) -> dict:
    with zipfile.ZipFile(path) as z:
        return tomllib.loads(z.read("blender_manifest.toml").decode())


def _rewrite(path: str, out: str, manifest_edit=None, extra: dict[str, bytes] | None = None,
             drop: tuple[str, ...] = ()) -> str:
    """Copy the zip ``path`` to ``out`` with its manifest text edited, files added or
    dropped."""
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            if info.filename in drop:
                continue
            data = src.read(info.filename)
            if info.filename == "blender_manifest.toml" and manifest_edit is not None:
                data = manifest_edit(data.decode()).encode()
            dst.writestr(info, data)
        for name, data in (extra or {}).items():
            dst.writestr(name, data)
    return out


# --------------------------------------------------------------------------- tags


@pytest.mark.parametrize("wheel, platform, ok", [
    (INDEX["linux-x64"]["moderngl"], "linux-x64", True),
    ("embreex-4.4.0.post1-cp311-cp311-manylinux_2_34_x86_64.whl", "linux-x64", False),
    ("glcontext-3.3.0-cp311-cp311-win_amd64.whl", "linux-x64", False),
    ("glcontext-3.3.0-cp311-cp311-manylinux2014_aarch64.whl", "linux-x64", False),
    ("glcontext-3.3.0-cp311-cp311-win_amd64.whl", "windows-x64", True),
    ("glcontext-3.3.0-cp311-cp311-win32.whl", "windows-x64", False),
    ("glcontext-3.3.0-cp311-cp311-macosx_11_0_arm64.whl", "macos-arm64", True),
    ("glcontext-3.3.0-cp311-cp311-macosx_11_0_arm64.whl", "macos-x64", False),
    ("x-1.0-cp311-cp311-macosx_10_9_universal2.whl", "macos-x64", True),
    ("x-1.0-cp311-cp311-macosx_10_9_universal2.whl", "macos-arm64", True),
    ("embreex-4.4.0-cp311-cp311-macosx_13_0_x86_64.whl", "macos-x64", False),
    ("lightspeed-0.1.0-py3-none-any.whl", "macos-arm64", True),
])
def test_platform_tags(wheel, platform, ok):
    assert (be.wheel_problems(wheel, platform, ["3.11"]) == []) is ok


@pytest.mark.parametrize("wheel, ok", [
    ("x-1.0-cp311-cp311-win_amd64.whl", True),
    ("x-1.0-cp313-cp313-win_amd64.whl", False),
    ("x-1.0-cp310-cp310-win_amd64.whl", False),
    ("x-1.0-cp38-abi3-win_amd64.whl", True),
    ("x-1.0-cp312-abi3-win_amd64.whl", False),
    ("x-1.0-py3-none-any.whl", True),
    ("x-1.0-py2-none-any.whl", False),
])
def test_python_tags(wheel, ok):
    assert (be.wheel_problems(wheel, "windows-x64", ["3.11"]) == []) is ok


def test_blender_pythons():
    """The admitted range maps to Python 3.11 only; beyond 5.1 Blender bundles 3.13."""
    assert be.blender_range() == ("4.2.0", "5.1.0")
    assert be.pythons_for_blender_range("4.2.0", "5.1.0") == ["3.11"]
    assert be.pythons_for_blender_range("4.2.0", None) == ["3.11", "3.13"]
    assert be.pythons_for_blender_range("5.1.0", "6.0.0") == ["3.13"]
    with pytest.raises(be.BuildError):
        be.pythons_for_blender_range("4.1.0", "5.1.0")
    template = tomllib.loads((REPO / "addon" / "blender_manifest.toml").read_text())
    assert (template["blender_version_min"], template["blender_version_max"]) == \
        be.blender_range()
    assert template["platforms"] == list(be.PLATFORMS)


# --------------------------------------------------------------------------- zips


@pytest.mark.parametrize("platform", list(INDEX))
def test_platform_zip(platform, tmp_path, fake_index, project_wheel):
    path = _build(platform, tmp_path, project_wheel)
    assert os.path.basename(path) == f"lightspeed-0.1.0-{platform.replace('-', '_')}.zip"
    assert be.check_extension_zip(path) == []
    m = _manifest(path)
    assert m["platforms"] == [platform]
    assert (m["blender_version_min"], m["blender_version_max"]) == ("4.2.0", "5.1.0")
    expected = sorted(["lightspeed-0.1.0-py3-none-any.whl",
                       *(w for w in INDEX[platform].values() if w)])
    assert sorted(os.path.basename(w) for w in m["wheels"]) == expected
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        assert "__init__.py" in names and "engine/engine.py" in names
        assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
        assert sorted(n for n in names if n.endswith(".whl")) == \
            sorted(f"wheels/{w}" for w in expected)
        text = z.read("blender_manifest.toml").decode()
    if INDEX[platform]["embreex"] is None:
        assert "Not bundled" in text and "embreex" in text
    if platform == "macos-x64":  # the exact pin has no wheel there: the range's newest
        assert any("moderngl-5.12.0" in w for w in m["wheels"])
    # The tracked template is not modified by a build.
    assert (REPO / "addon" / "blender_manifest.toml").read_text().count("wheels = []") == 1


def test_wrong_zips_are_caught(tmp_path, fake_index, project_wheel):
    good = _build("linux-x64", tmp_path, project_wheel)
    out = tmp_path / "bad"
    out.mkdir()
    win = "glcontext-3.3.0-cp311-cp311-win_amd64.whl"

    def add_win(text: str) -> str:
        return text.replace("wheels = [\n", f'wheels = [\n  "./wheels/{win}",\n')

    cases = {
        "foreign wheel": _rewrite(good, str(out / "a-linux_x64.zip"), add_win,
                                  {f"wheels/{win}": b""}),
        "open range": _rewrite(good, str(out / "b-linux_x64.zip"),
                               lambda t: re.sub(r"^blender_version_max.*\n", "", t,
                                                flags=re.M)),
        "unlisted wheel": _rewrite(good, str(out / "c-linux_x64.zip"), None,
                                   {"wheels/x-1.0-py3-none-any.whl": b""}),
        "listed, absent": _rewrite(good, str(out / "d-linux_x64.zip"), None, None,
                                   (f"wheels/{INDEX['linux-x64']['embreex']}",)),
        "two platforms": _rewrite(good, str(out / "e-linux_x64.zip"),
                                  lambda t: t.replace('platforms = ["linux-x64"]',
                                                      'platforms = ["linux-x64", '
                                                      '"windows-x64"]')),
        "wrong name": _rewrite(good, str(out / "f-windows_x64.zip")),
        "no OpenImageIO": _rewrite(
            good, str(out / "g-linux_x64.zip"),
            lambda t: t.replace(f'  "./wheels/{INDEX["linux-x64"]["OpenImageIO"]}",\n', ""),
            None, (f"wheels/{INDEX['linux-x64']['OpenImageIO']}",)),
    }
    expect = {"foreign wheel": "win_amd64 is not linux-x64", "open range": "Python 3.13",
              "unlisted wheel": "not in the manifest", "listed, absent": "not in the zip",
              "two platforms": "expected one of", "wrong name": "does not end in",
              "no OpenImageIO": "no OpenImageIO wheel"}
    for case, path in cases.items():
        problems = be.check_extension_zip(path)
        assert any(expect[case] in p for p in problems), (case, problems)


def test_missing_required_wheel_is_an_error(tmp_path, fake_index, project_wheel,
                                            monkeypatch):
    """A platform without a required wheel is not built (the build says which)."""
    monkeypatch.setitem(INDEX["macos-arm64"], "OpenImageIO", None)
    with pytest.raises(be.BuildError, match="no macos-arm64 wheel of OpenImageIO"):
        _build("macos-arm64", tmp_path, project_wheel)


def test_both_abis_when_the_range_needs_them(tmp_path, project_wheel, monkeypatch):
    """With 5.1+ admitted, each dependency needs a cp313 wheel beside the cp311 one."""
    monkeypatch.setattr(be, "BLENDER_PYTHONS", be.KNOWN_BLENDER_PYTHONS)

    def download(pin: str, platform: str, python: str, dest: str) -> str:
        name = pin.split("==")[0].lower()
        cp = "cp" + python.replace(".", "")
        return _fake_wheel(Path(dest) / f"{name}-1.0-{cp}-{cp}-win_amd64.whl")

    monkeypatch.setattr(be, "download_wheel", download)
    monkeypatch.setattr(be, "requirements", lambda name, optional: [f"{name}==1.0"])
    pythons = [row.python for row in be.BLENDER_PYTHONS]
    pw = be.fetch_platform_wheels("windows-x64", project_wheel, str(tmp_path / "w"),
                                  pythons)
    text = be.manifest_text((REPO / "addon" / "blender_manifest.toml").read_text(),
                            "0.1.0", "windows-x64", pw.wheels, [], be.BLENDER_PYTHONS)
    assert "blender_version_max" not in text
    path = be.assemble_zip(pw, str(tmp_path / "out"), "0.1.0")
    manifest = _manifest(path)
    assert "blender_version_max" not in manifest
    assert be.check_extension_zip(path) == []
    no313 = _rewrite(path, str(tmp_path / "x-windows_x64.zip"),
                     lambda t: re.sub(r'  "\./wheels/moderngl-1\.0-cp313.*\n', "", t), None,
                     ("wheels/moderngl-1.0-cp313-cp313-win_amd64.whl",))
    assert any("no moderngl wheel for Python 3.13" in p
               for p in be.check_extension_zip(no313))


# --------------------------------------------------------------------------- real zips


def _real_zips() -> list[Path]:
    return sorted((REPO / "out").glob("lightspeed-*-*_*.zip"))


def test_real_zips_agree():
    """Every zip ``make extension`` left in ``out/`` (none: nothing to check)."""
    for path in _real_zips():
        assert be.check_extension_zip(str(path)) == [], path
        with zipfile.ZipFile(path) as z:
            for name in z.namelist():
                if name.endswith(".whl"):
                    with z.open(name) as f:  # real wheels, never placeholders
                        assert zipfile.is_zipfile(f) and z.getinfo(name).file_size > 1000


@pytest.mark.blender
@pytest.mark.gl
def test_linux_zip_installs_renders_unregisters(tmp_path):
    """``verify``: install through bpy into a throw-away user folder, F12, unregister.

    On the real ``out/`` Linux zip where ``make extension`` made one; otherwise (a clean
    clone, offline CI) on a zip built here the same way with the real project wheel only,
    whose dependencies the child then finds in this environment's site-packages."""
    real = [p for p in _real_zips() if p.name.endswith("-linux_x64.zip")]
    if real:
        path = str(real[0])
    else:
        wheel = be.build_project_wheel(str(tmp_path / "project"))
        path = be.assemble_zip(be.PlatformWheels("linux-x64", [wheel], []),
                               str(tmp_path / "out"), be.project_version())
    report = "\n".join(be.verify(path))
    assert "ENGINE True" in report and "UNREGISTERED True" in report, report
    assert "VERIFY OK" in report, report


@pytest.mark.blender
@pytest.mark.gl
def test_zip_on_a_platform_without_embree_and_gl_4_3(tmp_path):
    """macOS plays here: no embreex wheel (its import fails) and Mesa capped at OpenGL
    4.1. The zip still registers, bakes (the rasteriser needs 4.1 only), relights F12
    with the numpy backend and the numpy BVH, says both in its notes, and unregisters."""
    wheel = be.build_project_wheel(str(tmp_path / "project"))
    path = be.assemble_zip(be.PlatformWheels("linux-x64", [wheel], []),
                           str(tmp_path / "out"), be.project_version())
    report = "\n".join(be.verify(path, hide=("embreex", "gl43")))
    assert "ENGINE True" in report and "VERIFY OK" in report, report
    assert "HIDDEN embreex not imported" in report, report
    assert "no OpenGL 4.3 context" in report and "relighting on the CPU with numpy" in report
    assert "numpy BVH) without Embree" in report, report
    assert "UNREGISTERED True" in report, report
    with pytest.raises(be.BuildError, match="cannot hide OpenImageIO"):
        be.verify(path, hide=("OpenImageIO",))
