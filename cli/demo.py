"""``lightspeed demo``: the bundled demo scene end to end (build, export, bake, an edit
sequence relit through a session, frames, and the last frame against the reference)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

from .common import (EXIT_OK, CommandError, add_bake_arguments, add_light_samples_argument,
                     bake_options, emit, write_scene)
from .render import add_shadow_device_argument


DEMO_ACCENT = "DemoAccent"  # the light the demo adds and removes again
#: The package holding the bundled scene scripts (package data: ``blender_scenes/``).
SCENES_PACKAGE = "lightspeed.scenes"


def bundled_scenes() -> list[str]:
    """Names of the bundled scenes ``lightspeed.scenes`` builds (``basic``, ``demo``, ...)."""
    from lightspeed import scenes  # no bpy: the package only lists its scene modules

    return sorted(scenes.SCENES)


def build_bundled_scene(name: str, out_dir: Path, timeout: float = 600.0) -> Path:
    """Build bundled scene ``name`` into ``OUT/<name>.blend`` with Blender in a subprocess.

    Runs ``python -m lightspeed.scenes.<name> OUT/<name>.blend`` with this interpreter (which
    has the bpy module), so it works from an installed wheel as from a checkout.
    """
    if name not in bundled_scenes():
        raise CommandError(f"no bundled scene '{name}' (bundled: "
                           f"{', '.join(bundled_scenes())})")
    out_dir.mkdir(parents=True, exist_ok=True)
    blend = out_dir / f"{name}.blend"
    proc = subprocess.run([sys.executable, "-m", f"{SCENES_PACKAGE}.{name}",
                           str(blend.resolve())], capture_output=True, text=True,
                          timeout=timeout, cwd=out_dir)
    if proc.returncode != 0 or not blend.exists():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        raise CommandError(f"building the bundled scene '{name}' failed: " + " | ".join(tail))
    return blend


def build_demo_blend(out_dir: Path) -> Path:
    """Build the bundled demo scene into OUT/demo.blend with Blender in a subprocess."""
    return build_bundled_scene("demo", out_dir)


def demo_edits(session: Any, frames: int) -> list[tuple[str, Callable[[], None]]]:
    """The demo's edit sequence: one ``(description, apply)`` per frame.

    The key light (``Key``, else the first light) orbits a quarter turn about the world
    Z axis (keeping its aim relative to the scene) while its colour goes from warm to cool; the rim light
    (``Rim``, else the last light) ramps its energy up; then a point light is added
    and removed again.  The split adapts to ``frames``.
    """
    import math

    import numpy as np

    from lightspeed.compiler.scene import Light

    names = [n for n in session.lights if n != "World"]
    key = "Key" if "Key" in names else (names[0] if names else None)
    rim = "Rim" if "Rim" in names else (names[-1] if names else None)
    n_addrm = 2 if frames >= 4 else 0
    n_ramp = (max(1, frames // 4) if frames >= 2 else 0) if rim is not None else 0
    n_orbit = frames - n_ramp - n_addrm if key is not None else 0
    if key is None:
        n_addrm = frames
    edits: list[tuple[str, Callable[[], None]]] = []
    if n_orbit:
        k0 = session.light(key)
        m0 = np.asarray(k0.matrix_world, dtype=np.float64)
        c0 = np.asarray(k0.color, dtype=np.float64)
        cool = np.array([0.72, 0.85, 1.0])
        for f in range(n_orbit):
            t = (f + 1) / n_orbit
            th = 0.5 * math.pi * t
            rz = np.eye(4)
            rz[:2, :2] = [[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]]
            col = tuple(float(x) for x in (1 - t) * c0 + t * cool)

            def orbit(m=rz @ m0, col=col) -> None:
                session.set_light(key, matrix_world=m, color=col)

            edits.append((f"{key} orbit {math.degrees(th):.0f} deg, colour "
                          f"({col[0]:.2f}, {col[1]:.2f}, {col[2]:.2f})", orbit))
    if n_ramp:
        e0 = session.light(rim).energy
        for f in range(n_ramp):
            e = e0 * (1.0 + 1.5 * (f + 1) / n_ramp)

            def ramp(e=e) -> None:
                session.set_light(rim, energy=e)

            edits.append((f"{rim} energy {e:.0f} W", ramp))
    for f in range(n_addrm):
        if f % 2 == 0:
            def add() -> None:
                m = np.eye(4)
                m[:3, 3] = (0.4, -1.6, 1.3)
                if DEMO_ACCENT in session.lights:
                    session.remove_light(DEMO_ACCENT)
                session.add_light(Light(DEMO_ACCENT, type="POINT", energy=40.0,
                                        color=(1.0, 0.55, 0.25), radius=0.15,
                                        matrix_world=m))

            edits.append((f"add point light {DEMO_ACCENT}", add))
        else:
            def remove() -> None:
                session.remove_light(DEMO_ACCENT)

            edits.append((f"remove {DEMO_ACCENT}", remove))
    return edits[:frames]


#: ``--reference-shadows``: the session's shadow device (auto), the GLSL tracer, the CPU.
REFERENCE_SHADOWS = ("auto", "gl", "cpu")


def demo_reference(bake_result: Any, session: Any, ctx: Any, shadows: str = "auto") -> Any:
    """``compiler.reference.render_reference`` of the bake with the session's current
    lights (``Session.light``), sample counts and material inputs.

    Shadows are traced again from scratch: ``"auto"`` on the session's own shadow device
    (``session.shadow_device``), so preview and reference trace the same rays; ``"gl"``
    by the GPU tracer (with a context: ``runtime.tracers.GpuTracer``); ``"cpu"`` by the
    CPU tracer (Embree, else the numpy BVH). Transparent shadows always on the CPU.
    """
    from lightspeed.compiler.bake.shade import WORLD_LIGHT
    from lightspeed.compiler.reference import CpuTracer, render_reference

    if shadows not in REFERENCE_SHADOWS:
        raise ValueError(f"reference shadows {shadows!r}: expected one of "
                         f"{', '.join(REFERENCE_SHADOWS)}")
    if shadows == "auto":
        shadows = "gl" if getattr(session, "shadow_device", "cpu") == "gpu" else "cpu"
    if ctx is None:
        tracer = CpuTracer.for_bake(bake_result)
    else:
        from lightspeed.runtime.tracers import tracer_for

        tracer, _ = tracer_for(ctx, bake_result, "gpu" if shadows == "gl" else "cpu")
    try:
        return render_reference(
            bake_result, [session.light(n) for n in session.lights if n != WORLD_LIGHT],
            tracer, light_samples=session.light_samples,
            world_samples=session.world_samples, params=session.material_params,
            shadow_rule=session.shadow_rule)  # the session's decisions
    finally:
        tracer.release()


def _latency(values_s: list[float]) -> dict[str, Any]:
    import numpy as np

    if not values_s:
        return {"frames": 0, "median_ms": None, "max_ms": None}
    v = np.asarray(values_s) * 1000.0
    return {"frames": len(v), "median_ms": float(np.median(v)), "max_ms": float(v.max())}


def _ms(x: Any) -> str:
    return "-" if x is None else f"{x:.1f}"


def cmd_demo(args: argparse.Namespace) -> int:
    """Build, export, bake and relight the demo scene through an edit sequence.

    Writes OUT/demo.usda, OUT/demo.lssnap, the cache OUT/cache, the final level of
    every frame as OUT/frames/frame_NNN.png (sRGB), the last frame and its reference as
    OUT/final.exr and OUT/reference.exr, and OUT/summary.json (also printed with --json).
    """
    import numpy as np

    from lightspeed.compiler.bake.baker import BakeError, bake
    from lightspeed.compiler.bake.cache_io import write_bake
    from lightspeed.compiler.blendfile import load_scene
    from lightspeed.compiler.imageio import write_image
    from lightspeed.compiler.metrics import compare_images, srgb_encode

    if args.frames < 1:
        raise CommandError("--frames must be at least 1")
    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    say = (lambda msg: None) if args.json else (lambda msg: print(msg, file=sys.stderr))
    t0 = time.perf_counter()
    scene_path = Path(args.scene) if args.scene else build_demo_blend(out_dir)
    t1 = time.perf_counter()
    snap = load_scene(str(scene_path))
    t2 = time.perf_counter()
    usd_path = out_dir / "demo.usda"
    write_scene(snap, str(usd_path))
    snap_path = out_dir / "demo.lssnap"
    snap.save(snap_path)
    t3 = time.perf_counter()
    summary = snap.summary()
    notes: list[str] = []

    # One GL context for the bake and the session (None: the session falls back to numpy).
    ctx = None
    backend = args.backend
    if backend == "gl":
        from lightspeed.compiler.gl_context import GLError, create_context

        try:
            ctx = create_context()
        except GLError as exc:
            backend = "numpy"
            notes.append(f"no OpenGL 4.3 context ({exc}): relighting with the numpy "
                         f"backend (much slower)")
            say("demo: " + notes[-1])
    cache_dir = out_dir / "cache"
    frames_dir = out_dir / "frames"
    frames_dir.mkdir(exist_ok=True)
    for old in frames_dir.glob("frame_*.png"):
        old.unlink()
    session = None
    try:
        res_text = "x".join(map(str, args.res)) if args.res else "scene resolution"
        say(f"demo: baking {res_text}, {args.spp} spp ...")
        options = bake_options(args)
        try:
            result = bake(snap, options, ctx=ctx)
        except BakeError as exc:
            raise CommandError(str(exc)) from exc
        t4 = time.perf_counter()
        write_bake(result, str(cache_dir))
        t5 = time.perf_counter()
        bake_stats = result.stats()

        from lightspeed.runtime.session import Session

        asked = getattr(args, "shadow_device", "auto")
        try:
            session = Session(str(cache_dir), backend=backend, ctx=ctx,
                              light_samples=args.light_samples,
                              shadow_device=asked if backend == "gl" else "auto")
        except Exception as exc:  # a GL backend that cannot start: relight with numpy
            if backend != "gl":
                raise
            backend = "numpy"
            notes.append(f"the GL backend failed ({exc}): relighting with numpy")
            say("demo: " + notes[-1])
            session = Session(str(cache_dir), backend="numpy",
                              light_samples=args.light_samples)
        if backend == "numpy" and asked == "gpu":
            notes.append("--shadow-device gpu needs the GL backend: shadow rays on the CPU")
            say("demo: " + notes[-1])
        shadow_device = session.shadow_device
        t6 = time.perf_counter()
        first = {lv: session.render(lv) for lv in (0, 3)}  # traces every light's shadows
        t7 = time.perf_counter()
        say(f"demo: session ({backend}, shadow rays on the {shadow_device.upper()}) "
            f"started; first render {t7 - t6:.2f} s; {args.frames} frames ...")
        write_image(str(frames_dir / "start.png"), srgb_encode(first[3].image[..., :3]))

        frames: list[dict[str, Any]] = []
        for f, (what, apply) in enumerate(demo_edits(session, args.frames)):
            apply()
            traced = session.stats["shadow_passes"]
            rec: dict[str, Any] = {"frame": f, "edit": what}
            for lv in (0, 3):
                ts = time.perf_counter()
                r = session.render(lv)
                wall = time.perf_counter() - ts
                rec[f"level{lv}"] = {"wall_s": wall, **r.timings}
                if lv == 0:
                    rec["shadows_traced"] = session.stats["shadow_passes"] - traced
            final = r.image
            png = frames_dir / f"frame_{f:03d}.png"
            write_image(str(png), srgb_encode(final[..., :3]))
            rec["png"] = str(png)
            frames.append(rec)
            say(f"  frame {f}: {what}: level 0 {rec['level0']['wall_s'] * 1e3:.1f} ms, "
                f"level 3 {rec['level3']['wall_s'] * 1e3:.1f} ms")
        t8 = time.perf_counter()

        say("demo: reference of the last frame ...")
        ref = demo_reference(result, session, ctx, args.reference_shadows)
        t9 = time.perf_counter()
        write_image(str(out_dir / "final.exr"), final)
        write_image(str(out_dir / "reference.exr"), ref)
        err = compare_images(final, ref)
        err["bar_max_rel"] = 1e-4
        err["within_bar"] = bool(err["finite"] and err["max_rel"] <= 1e-4)
        stats = dict(session.stats)
    finally:
        if session is not None:
            session.release()
        if ctx is not None:
            ctx.release()

    def lat(lv: int, retraced: bool | None = None) -> dict[str, Any]:
        return _latency([fr[f"level{lv}"]["wall_s"] for fr in frames
                         if retraced is None or (fr["shadows_traced"] > 0) == retraced])

    latency = {"level0": lat(0), "level3": lat(3),
               "level0_shading_only": lat(0, False), "level0_shadows_retraced": lat(0, True),
               "level3_shading_only": lat(3, False), "level3_shadows_retraced": lat(3, True)}
    res_w, res_h = result.width, result.height
    report = {
        "command": "demo", "scene": str(scene_path), "usd": str(usd_path),
        "snapshot": str(snap_path), "cache": str(cache_dir), "frames_dir": str(frames_dir),
        "summary": summary,
        "bake": {"resolution": [res_w, res_h], "spp": args.spp,
                 "shading_rate": args.shading_rate, "bake_s": result.timings["total_s"],
                 "write_s": t5 - t4, "timings": result.timings, "stats": bake_stats,
                 "diagnostics": result.diagnostics},
        "session": {"backend": backend, "light_samples": args.light_samples,
                    "shadow_device": shadow_device, "backend_note": session.backend_note,
                    "start_s": t6 - t5, "first_render_s": t7 - t6, "stats": stats},
        "latency": latency, "frames": frames,
        "error": {"frame": len(frames) - 1, "level": 3, "against": "reference",
                  "reference_shadows": args.reference_shadows,
                  "session_shadow_device": getattr(session, "shadow_device", "cpu"),
                  "reference_s": t9 - t8, **err},
        "timings": {"build_s": t1 - t0, "export_s": t2 - t1, "write_s": t3 - t2,
                    "bake_s": t4 - t3, "frames_s": t8 - t7, "reference_s": t9 - t8,
                    "total_s": t9 - t0},
        "notes": notes,
    }
    (out_dir / "summary.json").write_text(json.dumps(report, indent=2, sort_keys=True,
                                                     default=str))
    l0, l3 = latency["level0"], latency["level3"]
    l0s, l0r = latency["level0_shading_only"], latency["level0_shadows_retraced"]
    text = (f"demo: {scene_path}\n"
            f"  {summary['instances']} instances, {summary['triangles']} triangles, "
            f"{summary['lights']} lights {summary['light_types']}, "
            f"{len(summary['materials'])} materials; wrote {usd_path}, {snap_path}\n"
            f"  bake {res_w}x{res_h}, {args.spp} spp: {result.timings['total_s']:.2f} s, "
            f"{bake_stats['shading_samples_kept']} shading samples -> {cache_dir}\n"
            f"  session ({backend}, shadow rays on the {shadow_device.upper()}): first "
            f"render {t7 - t6:.2f} s (every light's shadows)\n"
            f"  {len(frames)} frames -> {frames_dir}/frame_*.png\n"
            f"  latency level 0 (4x4): median {_ms(l0['median_ms'])} ms, max "
            f"{_ms(l0['max_ms'])} ms (shading only: median {_ms(l0s['median_ms'])}, "
            f"max {_ms(l0s['max_ms'])}; shadows retraced: median {_ms(l0r['median_ms'])}, "
            f"max {_ms(l0r['max_ms'])})\n"
            f"  latency level 3 (full): median {_ms(l3['median_ms'])} ms, max "
            f"{_ms(l3['max_ms'])} ms\n"
            f"  last frame vs reference: max_abs {err['max_abs']:.3g} "
            f"({err['max_rel']:.2g} of the image max, bar 1e-4: "
            f"{'ok' if err['within_bar'] else 'OVER'}), rmse {err['rmse']:.3g}, "
            f"mean_8bit_pct {err['mean_8bit_pct']:.3g}\n"
            f"  total {t9 - t0:.1f} s; summary {out_dir / 'summary.json'}")
    text += "".join(f"\n  note: {n}" for n in notes)
    emit(args, report, text)
    return EXIT_OK


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed demo``."""
    s = sub.add_parser("demo", parents=parents, help="run the demo scene end to end")
    s.add_argument("-o", "--output", default="out/demo", help="output directory")
    s.add_argument("--scene", help="use this scene instead of the bundled demo scene")
    # The bake's flags from the schema; the demo's preset: 4 spp at 480x270.
    add_bake_arguments(s, defaults={"spp": 4, "resolution": "480x270"},
                       shown={"resolution": "480x270, about a minute on 2 cores"})
    s.add_argument("--frames", type=int, default=8, help="frames of the edit sequence")
    add_light_samples_argument(s)
    s.add_argument("--backend", choices=("gl", "numpy"), default="gl",
                   help="relighting backend (gl falls back to numpy without GL 4.3)")
    s.add_argument("--reference-shadows", choices=REFERENCE_SHADOWS, default="auto",
                   help="shadow tracer of the reference: auto (the session's shadow device, so "
                        "both trace the same rays), gl (the GLSL tracer) or cpu (Embree, else "
                        "the numpy BVH)")
    add_shadow_device_argument(s)
    s.set_defaults(func=cmd_demo)
