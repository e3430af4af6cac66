"""Matched Cycles renders, run in a Blender subprocess (this module never imports bpy)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

_MODULE = "lightspeed.addon.engine.cycles_batch"
#: The child's exit status when a denoised render is asked of a build without
#: OpenImageDenoise (``cycles_batch.EXIT_NO_DENOISER``).
_EXIT_NO_DENOISER = 4


class CyclesError(RuntimeError):
    """The Cycles render failed; the message names the scene and the reason."""


class DenoiserUnavailable(CyclesError):
    """``denoise=True`` but this Blender build has no OpenImageDenoise."""


def render_cycles(scene: str, output: str, spp: int = 64, res: tuple[int, int] | None = None,
                  seed: int = 0, time_limit: float = 0.0, timeout: float = 3600.0,
                  denoise: bool = False, camera: str | None = None) -> dict:
    """Render ``scene`` with Cycles (direct lighting, matched settings) to an EXR.

    ``denoise``: denoise with OpenImageDenoise as an artist's viewport does (albedo and
    normal guiding passes, the viewport's default prefilter ``FAST`` and quality
    ``BALANCED``; the child's ``DENOISE``); ``render_s`` then includes the denoising.
    ``camera``: a USD stage's camera prim path (default: its first render camera).
    Raises :class:`DenoiserUnavailable` when the build has no OpenImageDenoise.  Returns
    the child's report: ``{"output", "spp", "render_s", "resolution", "denoise"}``
    (``denoise``: the denoiser settings used, or None).
    """
    if not os.path.exists(scene):
        raise CyclesError(f"{scene}: no such file")
    cmd = [sys.executable, "-m", _MODULE, os.path.abspath(scene), os.path.abspath(output),
           "--spp", str(int(spp)), "--seed", str(int(seed))]
    if res:
        cmd += ["--res", f"{res[0]}x{res[1]}"]
    if time_limit:
        cmd += ["--time-limit", str(time_limit)]
    if denoise:
        cmd.append("--denoise")
    if camera:
        cmd += ["--camera", str(camera)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise CyclesError(f"{scene}: Cycles did not finish within {timeout:.0f} s") from exc
    if denoise and proc.returncode == _EXIT_NO_DENOISER:
        why = (proc.stderr or "").strip().splitlines()
        raise DenoiserUnavailable(f"{scene}: " + (why[-1] if why else
                                                  "OpenImageDenoise is not in this build"))
    if proc.returncode != 0:
        tail = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
        raise CyclesError(f"{scene}: Cycles render failed (exit {proc.returncode}): {tail}")
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise CyclesError(f"{scene}: Cycles render gave no report")
