"""Packed images' data goes to temporary files that live only as long as the process."""

from __future__ import annotations

import os
import subprocess
import sys

from lightspeed.compiler.frontends import textures


def test_packed_image_files_are_removed() -> None:
    path = textures._packed_file("a.png", "PNG", b"\x89PNG not really")
    assert os.path.isfile(path) and path.endswith(".png")
    assert textures._packed_file("a.png", "PNG", b"\x89PNG not really") == path  # cached
    textures.remove_packed_files()
    assert not os.path.exists(path)
    again = textures._packed_file("a.png", "PNG", b"\x89PNG not really")
    assert os.path.isfile(again)  # written anew, not a dangling cached path
    textures.remove_packed_files()


def test_a_process_leaves_no_packed_image_file_behind() -> None:
    code = ("from lightspeed.compiler.frontends import textures; "
            "print(textures._packed_file('b.exr', 'OPEN_EXR', b'data'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.strip().splitlines()[-1]
    assert out.endswith(".exr") and not os.path.exists(out)
