"""Cycles renders with settings matched to Lightspeed's (run in a subprocess).

``python -m lightspeed.addon.engine.cycles_batch SCENE.blend OUT.exr [--spp N]
[--res WxH] [--seed S] [--time-limit SECONDS] [--denoise]`` opens the file with auto-run
scripts off, sets Cycles to direct lighting only (no diffuse, glossy, transmission or
volume bounces; transparent bounces kept so layered transparency still matches), no
denoising (``--denoise``: OpenImageDenoise with the :data:`DENOISE` settings), no
adaptive sampling, a fixed seed, the scene's own camera and pixel filter, and writes
the Combined pass as a linear float EXR.  A JSON line with the render time goes to
stdout.  Exit status 4: ``--denoise`` but this Blender build has no OpenImageDenoise.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

#: ``--denoise``: the viewport's denoiser, as an artist previews with it: OpenImageDenoise
#: on the CPU with albedo and normal guiding passes (issue 15's choice; Blender 5.0's
#: viewport default guides with albedo only) and the viewport's default prefilter (FAST)
#: and quality (BALANCED).  Set on the final-render properties, which this render reads.
DENOISE: dict[str, object] = {"denoiser": "OPENIMAGEDENOISE",
                              "denoising_input_passes": "RGB_ALBEDO_NORMAL",
                              "denoising_prefilter": "FAST", "denoising_quality": "BALANCED",
                              "denoising_use_gpu": False}
#: Exit status when ``--denoise`` is asked of a build without OpenImageDenoise.
EXIT_NO_DENOISER = 4


def has_oidn() -> bool:
    """Whether this Blender build's Cycles has OpenImageDenoise."""
    import _cycles

    return bool(getattr(_cycles, "with_openimagedenoise", False))


def configure(scene, spp: int, res: tuple[int, int] | None = None, seed: int = 0,
              time_limit: float = 0.0, denoise: bool = False) -> None:
    """Set a bpy scene up for a matched direct-lighting Cycles render (``denoise``: with
    the :data:`DENOISE` denoiser)."""
    scene.render.engine = "CYCLES"
    cy = scene.cycles
    cy.device = "CPU"
    cy.samples = int(spp)
    cy.use_adaptive_sampling = False
    cy.use_denoising = bool(denoise)
    if denoise:
        for key, value in DENOISE.items():
            setattr(cy, key, value)
        for layer in scene.view_layers:
            layer.cycles.use_denoising = True
    cy.seed = int(seed)
    cy.max_bounces = 0
    cy.diffuse_bounces = 0
    cy.glossy_bounces = 0
    cy.transmission_bounces = 0
    cy.volume_bounces = 0
    cy.transparent_max_bounces = max(cy.transparent_max_bounces, 8)
    cy.time_limit = float(time_limit)
    if res is not None:
        scene.render.resolution_x, scene.render.resolution_y = res
        scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.image_settings.color_mode = "RGBA"


def render_to(path: str) -> float:
    """Render the context scene and save the Combined result; returns seconds."""
    import bpy

    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=False)
    dt = time.perf_counter() - t0
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    tmp = path + ".tmp.exr"
    bpy.data.images["Render Result"].save_render(filepath=tmp)
    os.replace(tmp, path)
    return dt


def main(argv: list[str] | None = None) -> int:
    """Command-line entry (see the module docstring)."""
    p = argparse.ArgumentParser(prog="cycles_batch")
    p.add_argument("scene")
    p.add_argument("output")
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--res", default=None, help="WxH")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-limit", type=float, default=0.0)
    p.add_argument("--denoise", action="store_true",
                   help="denoise with OpenImageDenoise (the DENOISE settings)")
    args = p.parse_args(argv)
    import bpy

    if args.denoise and not has_oidn():
        print("OpenImageDenoise is not in this Blender build (_cycles.with_openimagedenoise "
              "is false)", file=sys.stderr)
        return EXIT_NO_DENOISER

    if not os.path.exists(args.scene):
        print(f"{args.scene}: no such file", file=sys.stderr)
        return 3
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    try:
        if args.scene.lower().endswith((".usd", ".usda", ".usdc")):
            bpy.ops.wm.read_factory_settings(use_empty=True)
            bpy.ops.wm.usd_import(filepath=args.scene)
        else:
            bpy.ops.wm.open_mainfile(filepath=args.scene, load_ui=False, use_scripts=False)
    except RuntimeError as exc:
        print(f"{args.scene}: cannot open ({exc})", file=sys.stderr)
        return 3
    res = None
    if args.res:
        w, h = args.res.lower().split("x")
        res = (int(w), int(h))
    scene = bpy.context.scene
    configure(scene, args.spp, res, args.seed, args.time_limit, args.denoise)
    seconds = render_to(args.output)
    print(json.dumps({"output": args.output, "spp": args.spp, "render_s": seconds,
                      "denoise": DENOISE if args.denoise else None,
                      "resolution": [scene.render.resolution_x * scene.render.resolution_percentage
                                     // 100,
                                     scene.render.resolution_y * scene.render.resolution_percentage
                                     // 100]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
