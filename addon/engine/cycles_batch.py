"""Cycles renders with settings matched to Lightspeed's (run in a subprocess).

``python -m lightspeed.addon.engine.cycles_batch SCENE OUT.exr [--spp N]
[--res WxH] [--seed S] [--time-limit SECONDS] [--denoise] [--camera PRIM]`` opens the file
(a ``.blend`` with auto-run scripts off, or a USD stage imported with Blender's own
``wm.usd_import`` into an empty scene with a black world, as an artist would: then the
scene camera is the stage's camera as :func:`lightspeed.compiler.usd.foreign.stage_camera`
chooses it, ``--camera`` naming its prim path, and the resolution is the one ``read_usd``
gives the bake), sets Cycles to direct lighting only (no diffuse, glossy, transmission or
volume bounces; transparent bounces kept so layered transparency still matches), no
denoising (``--denoise``: OpenImageDenoise with the :data:`DENOISE` settings), no
adaptive sampling, a fixed seed, the scene's own camera and pixel filter, and writes
the Combined pass as a linear float EXR.  A JSON line with the render time goes to
stdout.  Exit status 3: the scene cannot be opened; 4: ``--denoise`` but this Blender
build has no OpenImageDenoise; 5: a USD stage without a camera (or ``--camera`` names no
camera of it).
"""

from __future__ import annotations

import argparse
import json
import os
import re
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
#: Exit status for a USD stage Cycles cannot be pointed at: no camera, or ``--camera``
#: names none of its cameras.
EXIT_NO_CAMERA = 5
USD_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")


class NoCamera(RuntimeError):
    """The USD stage gives Cycles no camera to render through (the message says why)."""


def _base_name(name: str) -> str:
    """A Blender name without its ``.001`` style de-duplication suffix."""
    return re.sub(r"\.\d{3}$", "", name)


def black_world(scene) -> None:
    """Give ``scene`` a black world before a USD import: Blender's importer turns a
    DomeLight into the scene's world only where the scene has one (an artist's default
    scene does), and a stage without a dome then lights nothing, as ``read_usd`` reads
    it."""
    import bpy

    world = bpy.data.worlds.new("World")
    world.color = (0.0, 0.0, 0.0)
    tree = getattr(world, "node_tree", None)
    background = tree.nodes.get("Background") if tree is not None else None
    if background is not None:
        background.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    scene.world = world


def set_usd_camera(scene, stage_path: str, camera: str | None = None) -> tuple[str, object]:
    """After ``wm.usd_import`` of ``stage_path``: make the stage's camera (``camera``: its
    prim path) the scene camera; returns ``(prim path, StageCamera)``.

    Blender's importer leaves ``scene.camera`` unset.  The prim is chosen with usd-core
    exactly as the CLI's reader chooses it; the Blender object is the imported camera
    named after the prim (or, where the importer merged a lone camera into its parent
    transform, after the parent), the nearest to the prim's world position among several.
    Raises :class:`NoCamera` with a message naming the file and what to do.
    """
    from lightspeed.compiler.scene import SnapshotError
    from lightspeed.compiler.usd.foreign import stage_camera

    try:
        chosen = stage_camera(stage_path, camera)
    except SnapshotError as exc:
        raise NoCamera(str(exc)) from exc
    if chosen is None:
        raise NoCamera(f"{stage_path}: the USD stage has no camera, so Cycles has nothing "
                       f"to render through; add a UsdGeom.Camera prim to the stage (its "
                       f"first camera, or the RenderSettings' camera, is used)")
    objects = [o for o in scene.objects if o.type == "CAMERA"]
    parts = chosen.path.strip("/").split("/")
    names = {parts[-1]} | ({parts[-2]} if len(parts) > 1 else set())
    named = [o for o in objects if _base_name(o.name) in names]
    candidates = named or objects
    if not candidates:
        raise NoCamera(f"{stage_path}: Blender's USD import made no camera object for "
                       f"<{chosen.path}>")
    want = chosen.matrix_world[:3, 3]

    def distance(obj) -> float:
        t = obj.matrix_world.translation
        return sum((float(t[i]) - float(want[i])) ** 2 for i in range(3))

    obj = min(candidates, key=distance)
    scene.camera = obj
    return chosen.path, chosen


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
    p.add_argument("--camera", default=None,
                   help="USD stages: prim path of the camera (default: the first render "
                        "camera)")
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
    is_usd = args.scene.lower().endswith(USD_EXTENSIONS)
    if args.camera and not is_usd:
        print(f"{args.scene}: --camera applies to USD stages only", file=sys.stderr)
        return EXIT_NO_CAMERA
    try:
        if is_usd:
            bpy.ops.wm.read_factory_settings(use_empty=True)
            black_world(bpy.context.scene)
            bpy.ops.wm.usd_import(filepath=args.scene)
            # The import sets the frame range to the stage's time codes but leaves the
            # current frame at 1: render the first frame of the stage, as read_usd reads it.
            bpy.context.scene.frame_set(bpy.context.scene.frame_start)
        else:
            bpy.ops.wm.open_mainfile(filepath=args.scene, load_ui=False, use_scripts=False)
    except RuntimeError as exc:
        print(f"{args.scene}: cannot open ({exc})", file=sys.stderr)
        return 3
    res = None
    if args.res:
        w, h = args.res.lower().split("x")
        res = (int(w), int(h))
    camera_path = None
    if is_usd:
        try:
            camera_path, chosen = set_usd_camera(bpy.context.scene, args.scene, args.camera)
        except NoCamera as exc:
            print(str(exc), file=sys.stderr)
            return EXIT_NO_CAMERA
        if res is None:
            res = chosen.resolution
    scene = bpy.context.scene
    configure(scene, args.spp, res, args.seed, args.time_limit, args.denoise)
    seconds = render_to(args.output)
    print(json.dumps({"output": args.output, "spp": args.spp, "render_s": seconds,
                      "denoise": DENOISE if args.denoise else None,
                      "camera": camera_path,
                      "resolution": [scene.render.resolution_x * scene.render.resolution_percentage
                                     // 100,
                                     scene.render.resolution_y * scene.render.resolution_percentage
                                     // 100]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
