"""load_scene dispatch and load_blend's subprocess plumbing, without bpy.

The Blender child is replaced by small stand-in interpreters (shell or Python scripts
passed as ``python=``) that fail, crash, hang or write a snapshot, so every error path
of :func:`load_blend` is checked here in milliseconds.
"""

from __future__ import annotations

import os
import stat
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import lightspeed.compiler
from lightspeed.compiler import blendfile
from lightspeed.compiler.blendfile import (
    BlendLoadError,
    SceneLoadError,
    load_blend,
    load_scene,
)
from lightspeed.compiler.scene import Instance, Mesh, SceneSnapshot, SnapshotError


def _snapshot() -> SceneSnapshot:
    mesh = Mesh(name="Tri", positions=np.eye(3, dtype=np.float32),
                triangles=np.array([[0, 1, 2]], np.int32),
                corner_normals=np.zeros((1, 3, 3), np.float32),
                material_index=np.zeros(1, np.int32))
    return SceneSnapshot(name="S", meshes={"Tri": mesh},
                         instances=[Instance(name="Tri", object_name="Tri", mesh="Tri",
                                             object_id=1)])


def _script(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return str(path)


@pytest.fixture
def blend(tmp_path: Path) -> Path:
    path = tmp_path / "scene.blend"
    path.write_bytes(b"BLENDER-v500")  # the stand-ins never read it
    return path


# --------------------------------------------------------------------------- load_scene


def test_unknown_extension_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "scene.obj"
    path.write_text("v 0 0 0\n")
    with pytest.raises(SceneLoadError, match=r"scene\.obj: unknown scene format '\.obj'"):
        load_scene(path)
    with pytest.raises(SceneLoadError, match="no extension"):
        load_scene(tmp_path / "scene")


@pytest.mark.parametrize("name", ["missing.blend", "missing.usda", "missing.lssnap",
                                  "MISSING.USDC"])
def test_missing_file_is_named(tmp_path: Path, name: str) -> None:
    with pytest.raises(SceneLoadError, match=f"{name}: no such file"):
        load_scene(tmp_path / name)


def test_missing_blend_raises_blend_load_error_without_a_child(tmp_path: Path) -> None:
    with pytest.raises(BlendLoadError, match="nope.blend: no such file"):
        load_blend(tmp_path / "nope.blend", python="/nonexistent/python")
    assert issubclass(BlendLoadError, SnapshotError)


def test_lssnap_is_loaded(tmp_path: Path) -> None:
    path = tmp_path / "scene.lssnap"
    _snapshot().save(path)
    snap = load_scene(path)
    assert snap.instance("Tri").mesh == "Tri" and snap.triangle_count == 1


def test_blend_dispatches_to_load_blend(monkeypatch: pytest.MonkeyPatch, blend: Path) -> None:
    seen = {}

    def fake(path, frame=None, timeout=0.0):
        seen.update(path=path, frame=frame, timeout=timeout)
        return _snapshot()

    monkeypatch.setattr(blendfile, "load_blend", fake)
    assert load_scene(blend, frame=7, timeout=12.0).name == "S"
    assert seen == {"path": str(blend), "frame": 7, "timeout": 12.0}


@pytest.mark.parametrize("ext", [".usd", ".usda", ".usdc", ".USDA"])
def test_usd_dispatches_to_usd_io(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                  ext: str) -> None:
    path = tmp_path / f"stage{ext}"
    path.write_text("#usda 1.0\n")
    fake = types.ModuleType("lightspeed.compiler.usd")
    fake.read_usd = lambda p: SceneSnapshot(name=f"usd:{os.path.basename(p)}")
    monkeypatch.setitem(sys.modules, "lightspeed.compiler.usd", fake)
    monkeypatch.setattr(lightspeed.compiler, "usd", fake, raising=False)
    assert load_scene(path).name == f"usd:stage{ext}"


# --------------------------------------------------------------------------- load_blend


def test_child_error_line_is_carried(tmp_path: Path, blend: Path) -> None:
    # argv of the stand-in: -m MODULE export SCENE OUT [--frame N]
    python = _script(tmp_path, "fail.sh",
                     "#!/bin/sh\necho 'Blender noise' >&2\n"
                     "echo \"lightspeed-batch: error: $4: cannot read the .blend file "
                     "(File format is not supported)\" >&2\nexit 3\n")
    with pytest.raises(BlendLoadError) as info:
        load_blend(blend, python=python)
    assert str(info.value) == (f"{blend}: cannot read the .blend file (File format is not "
                               "supported)")
    assert info.value.returncode == 3


def test_child_crash_is_reported(tmp_path: Path, blend: Path) -> None:
    python = _script(tmp_path, "crash.sh", "#!/bin/sh\necho 'Writing: crash.txt' >&2\n"
                                           "kill -SEGV $$\n")
    with pytest.raises(BlendLoadError, match=r"scene\.blend: Blender crashed \(SIGSEGV\)"
                                             r".*crash\.txt"):
        load_blend(blend, python=python)


def test_child_failure_without_message(tmp_path: Path, blend: Path) -> None:
    python = _script(tmp_path, "quiet.sh", "#!/bin/sh\nexit 5\n")
    with pytest.raises(BlendLoadError, match=r"failed \(exit status 5\)") as info:
        load_blend(blend, python=python)
    assert info.value.returncode == 5


def test_child_timeout(tmp_path: Path, blend: Path) -> None:
    python = _script(tmp_path, "hang.sh", "#!/bin/sh\nexec sleep 30\n")
    with pytest.raises(BlendLoadError, match="did not finish exporting within 0.3 s"):
        load_blend(blend, python=python, timeout=0.3)


def test_child_that_writes_nothing(tmp_path: Path, blend: Path) -> None:
    python = _script(tmp_path, "noop.sh", "#!/bin/sh\nexit 0\n")
    with pytest.raises(BlendLoadError, match="wrote no snapshot"):
        load_blend(blend, python=python)


def test_child_snapshot_is_read_back(tmp_path: Path, blend: Path) -> None:
    src = tmp_path / "ready.lssnap"
    _snapshot().save(src)
    python = _script(tmp_path, "ok.py", (
        f"#!{sys.executable}\n"
        "import shutil, sys\n"
        "args = sys.argv[1:]\n"
        "assert args[:3] == ['-m', 'lightspeed.addon.engine.batch', 'export'], args\n"
        "assert args[5:] == ['--frame', '4'], args\n"
        f"shutil.copy({str(src)!r}, args[4])\n"))
    snap = load_blend(blend, frame=4, python=python)
    assert snap.triangle_count == 1


def test_unstartable_interpreter(blend: Path) -> None:
    with pytest.raises(BlendLoadError, match="cannot start the Blender exporter"):
        load_blend(blend, python="/nonexistent/python3")
