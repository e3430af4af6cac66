"""The ``lightspeed`` command line (DESIGN.md section 4).

Every command takes ``--json`` and then prints one JSON object on stdout.  Scene files are read through
:func:`lightspeed.compiler.blendfile.load_scene`, which runs Blender in a subprocess for
``.blend`` files, so this module never imports bpy.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

EXIT_OK = 0
EXIT_ERROR = 1

REPO_ROOT = Path(__file__).resolve().parent.parent


class CommandError(Exception):
    """A user-facing failure: printed as one line, exit status 1."""


def _emit(args: argparse.Namespace, result: dict[str, Any], text: str) -> None:
    if getattr(args, "json", False):
        print(json.dumps(result, indent=None, sort_keys=True, default=str))
    else:
        print(text)


# --------------------------------------------------------------------------- export


def _write_scene(snapshot: Any, out: str) -> None:
    suffix = Path(out).suffix.lower()
    if suffix in (".usd", ".usda", ".usdc"):
        from .usd_io import write_usd

        write_usd(snapshot, out)
    elif suffix == ".lssnap":
        snapshot.save(out)
    else:
        raise CommandError(f"{out}: unknown output type '{suffix}' (use .usd, .usda, "
                           f".usdc or .lssnap)")


def cmd_export(args: argparse.Namespace) -> int:
    """SCENE (.blend, USD or .lssnap) to USD or a snapshot file."""
    from .blendfile import load_scene

    t0 = time.perf_counter()
    snap = load_scene(args.scene, frame=args.frame)
    t1 = time.perf_counter()
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    _write_scene(snap, args.output)
    t2 = time.perf_counter()
    summary = snap.summary()
    result = {"command": "export", "scene": args.scene, "output": args.output,
              "summary": summary, "timings": {"load_s": t1 - t0, "write_s": t2 - t1}}
    lines = [f"wrote {args.output}: {summary['instances']} instances, "
             f"{summary['triangles']} triangles, {summary['lights']} lights, "
             f"{len(summary['materials'])} materials ({t1 - t0:.2f} s load, "
             f"{t2 - t1:.2f} s write)"]
    lines += [f"warning: {d}" for d in snap.diagnostics]
    _emit(args, result, "\n".join(lines))
    return EXIT_OK


# --------------------------------------------------------------------------- demo


def _build_demo_blend(out_dir: Path) -> Path:
    """Build the bundled demo scene into OUT/demo.blend with Blender in a subprocess."""
    script = REPO_ROOT / "blender_scenes" / "demo.py"
    if not script.exists():
        raise CommandError(f"the demo scene script {script} is missing; pass --scene FILE")
    blend = out_dir / "demo.blend"
    proc = subprocess.run([sys.executable, str(script), str(blend)], capture_output=True,
                          text=True, timeout=600)
    if proc.returncode != 0 or not blend.exists():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        raise CommandError("building the demo scene failed: " + " | ".join(tail))
    return blend


DEMO_ACCENT = "DemoAccent"  # the light the demo adds and removes again


def _demo_edits(session: Any, frames: int) -> list[tuple[str, Callable[[], None]]]:
    """The demo's edit sequence: one ``(description, apply)`` per frame.

    The key light (``Key``, else the first light) orbits a quarter turn about the world
    Z axis (keeping its aim relative to the scene) while its colour goes from warm to cool; the rim light
    (``Rim``, else the last light) ramps its energy up; then a point light is added
    and removed again.  The split adapts to ``frames``.
    """
    import math

    import numpy as np

    from .scene import Light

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


def demo_reference(bake_result: Any, session: Any, ctx: Any, shadows: str) -> Any:
    """``lightspeed reference`` of the bake with the session's current lights.

    The lights are rebuilt from the session's public light states (``Session.light``),
    the light instances from them by ``shade.scene_lights`` with the session's sample
    counts; the colours are the full, unspecialized programs (``shade.reference_colors``).
    Shadows: traced again from scratch, by the GPU tracer (``shadows="gl"``, equal to the
    numpy tracer, tests/gl/test_shadow_rays.py) or the numpy tracer (``"numpy"``: slow).
    """
    import copy
    import dataclasses

    import numpy as np

    from .bake import shade
    from .scene import Light

    scene = dataclasses.replace(bake_result.scene, lights=[
        session.light(n) for n in session.lights if n != shade.WORLD_LIGHT])
    res = copy.copy(bake_result)
    res.scene = scene
    lights = shade.scene_lights(scene, session.light_samples, bake_result.background,
                                session.world_samples)
    sctx = shade.shadow_context(scene, res, world=True)
    pts = shade.shading_points(res)
    if shadows != "gl" or ctx is None or sctx is None or sctx.transparent is not None:
        vis = shade.sample_visibility(res, lights, sctx, pts)
    else:
        from lightspeed.runtime.shadow_rays import GpuShadowTracer

        from .backends import glsl

        by_name = {lt.name: lt for lt in scene.lights}
        by_name.setdefault(shade.WORLD_LIGHT, Light(shade.WORLD_LIGHT, type="SUN"))
        P32 = np.ascontiguousarray(pts["P"], np.float32)
        N32 = np.ascontiguousarray(pts["Ng"], np.float32)
        tracer = GpuShadowTracer(ctx, sctx.bvh)
        vis = []
        try:
            for li in lights:
                lt = by_name[li.name]
                recv = shade.receiver_mask(scene, lt, res.instances, res.sample_instance)
                if not lt.cast_shadow:
                    vis.append(shade.light_visibility(sctx, scene, lt, li,
                                                      pts["P"].astype(np.float64),
                                                      pts["Ng"].astype(np.float64), recv))
                    continue
                module = glsl.generate_light_glsl(li.program)
                r = tracer.light_visibility(module, module.pack(li.params), li.samples,
                                            P32, N32, blocker_mask=shade.blocker_mask(
                                                sctx, scene, lt), receiver_mask=recv)
                try:
                    vis.append(np.ascontiguousarray(r.read().T))
                finally:
                    r.release()
        finally:
            tracer.release()
    return shade.gather(res, shade.reference_colors(res, lights, vis))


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

    from .bake.baker import BakeError, BakeOptions, bake
    from .bake.cache_io import write_bake
    from .blendfile import load_scene
    from .imageio import write_image
    from .metrics import compare_images, srgb_encode

    if args.frames < 1:
        raise CommandError("--frames must be at least 1")
    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    say = (lambda msg: None) if args.json else (lambda msg: print(msg, file=sys.stderr))
    t0 = time.perf_counter()
    scene_path = Path(args.scene) if args.scene else _build_demo_blend(out_dir)
    t1 = time.perf_counter()
    snap = load_scene(str(scene_path))
    t2 = time.perf_counter()
    usd_path = out_dir / "demo.usda"
    _write_scene(snap, str(usd_path))
    snap_path = out_dir / "demo.lssnap"
    snap.save(snap_path)
    t3 = time.perf_counter()
    summary = snap.summary()
    notes: list[str] = []

    # One GL context for the bake and the session (None: the session falls back to numpy).
    ctx = None
    backend = args.backend
    if backend == "gl":
        from .bake.raster import RasterError, create_context

        try:
            ctx = create_context()
        except RasterError as exc:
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
        say(f"demo: baking {args.res or 'scene resolution'}, {args.spp} spp ...")
        options = BakeOptions(spp=args.spp, shading_rate=args.shading_rate,
                              resolution=parse_res(args.res))
        try:
            result = bake(snap, options, ctx=ctx)
        except BakeError as exc:
            raise CommandError(str(exc)) from exc
        t4 = time.perf_counter()
        write_bake(result, str(cache_dir))
        t5 = time.perf_counter()
        bake_stats = result.stats()

        from lightspeed.runtime.session import Session

        try:
            session = Session(str(cache_dir), backend=backend, ctx=ctx,
                              light_samples=args.light_samples)
        except Exception as exc:  # a GL backend that cannot start: relight with numpy
            if backend != "gl":
                raise
            backend = "numpy"
            notes.append(f"the GL backend failed ({exc}): relighting with numpy")
            say("demo: " + notes[-1])
            session = Session(str(cache_dir), backend="numpy",
                              light_samples=args.light_samples)
        t6 = time.perf_counter()
        first = {lv: session.render(lv) for lv in (0, 3)}  # traces every light's shadows
        t7 = time.perf_counter()
        say(f"demo: session ({backend}) started; first render {t7 - t6:.2f} s; "
            f"{args.frames} frames ...")
        write_image(str(frames_dir / "start.png"), srgb_encode(first[3].image[..., :3]))

        frames: list[dict[str, Any]] = []
        for f, (what, apply) in enumerate(_demo_edits(session, args.frames)):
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
                    "start_s": t6 - t5, "first_render_s": t7 - t6, "stats": stats},
        "latency": latency, "frames": frames,
        "error": {"frame": len(frames) - 1, "level": 3, "against": "reference",
                  "reference_shadows": args.reference_shadows if ctx is not None else "numpy",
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
            f"  session ({backend}): first render {t7 - t6:.2f} s (every light's shadows)\n"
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
    _emit(args, report, text)
    return EXIT_OK


# --------------------------------------------------------------------------- compare


def cmd_compare(args: argparse.Namespace) -> int:
    """Error metrics of image A against reference B, and an optional heat map."""
    from .imageio import read_image, write_image
    from .metrics import compare_images, heatmap

    a, b = read_image(args.a), read_image(args.b)
    try:
        result = compare_images(a, b)
    except ValueError as exc:
        raise CommandError(f"{args.a} vs {args.b}: {exc}") from exc
    if args.heatmap:
        write_image(args.heatmap, heatmap(a, b, args.heatmap_scale))
        result["heatmap"] = args.heatmap
    text = "  ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}"
                     for k, v in result.items())
    _emit(args, {"command": "compare", "a": args.a, "b": args.b, **result}, text)
    return EXIT_OK


# --------------------------------------------------------------------------- cycles


def parse_res(text: str | None) -> tuple[int, int] | None:
    """``"WxH"`` -> (width, height); None for an empty value (CommandError otherwise)."""
    if not text:
        return None
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError as exc:
        raise CommandError(f"--res {text!r}: expected WxH, e.g. 960x540") from exc


def cmd_cycles(args: argparse.Namespace) -> int:
    """Render SCENE with Cycles, settings matched to Lightspeed (direct lighting)."""
    from .cycles import CyclesError, render_cycles

    try:
        report = render_cycles(args.scene, args.output, spp=args.spp,
                               res=parse_res(args.res), seed=args.seed)
    except CyclesError as exc:
        raise CommandError(str(exc)) from exc
    _emit(args, {"command": "cycles", **report},
          f"wrote {report['output']}: {report['spp']} spp in {report['render_s']:.2f} s")
    return EXIT_OK


# --------------------------------------------------------------------------- bake


def _bake_options(args: argparse.Namespace):
    from .bake.baker import BakeOptions

    return BakeOptions(spp=args.spp, shading_rate=args.shading_rate, seed=args.seed,
                       max_layers=args.max_layers,
                       opacity_threshold=args.opacity_threshold,
                       dynamic=tuple(args.dynamic or ()), resolution=parse_res(args.res),
                       half_channels=getattr(args, "half", False),
                       memory_budget_mb=args.memory_budget,
                       ifb_min_weight=args.ifb_min_weight)


def _progress(args: argparse.Namespace):
    if getattr(args, "json", False):
        return None
    return lambda what, frac: print(f"  [{frac * 100:3.0f}%] {what}", file=sys.stderr)


def cmd_bake(args: argparse.Namespace) -> int:
    """Compile and bake SCENE into the cache directory CACHE."""
    from .bake.baker import BakeError, bake
    from .bake.cache_io import write_bake
    from .blendfile import load_scene

    t0 = time.perf_counter()
    scene = load_scene(args.scene)
    t1 = time.perf_counter()
    try:
        result = bake(scene, _bake_options(args), progress=_progress(args))
    except BakeError as exc:
        raise CommandError(str(exc)) from exc
    result.timings["load_s"] = t1 - t0
    t2 = time.perf_counter()
    write_bake(result, args.output)
    result.timings["write_s"] = time.perf_counter() - t2
    st = result.stats()
    out = {"command": "bake", "scene": args.scene, "cache": args.output, "stats": st,
           "timings": result.timings, "diagnostics": result.diagnostics}
    text = (f"baked {args.output}: {st['resolution'][0]}x{st['resolution'][1]}, "
            f"{st['passes']} passes, {st['shading_samples_kept']} shading samples "
            f"({st['shading_samples_diced']} diced), {st['ifb_entries']} IFB entries for "
            f"{st['subpixel_samples']} subpixel samples, {len(st['materials'])} materials "
            f"in {result.timings['total_s']:.2f} s")
    text += "".join(f"\nwarning: {d}" for d in result.diagnostics)
    _emit(args, out, text)
    return EXIT_OK


def cmd_reference(args: argparse.Namespace) -> int:
    """The in-house reference: full shading of the same samples, ray-traced shadows."""
    from .bake import shade
    from .bake.baker import BakeError, bake
    from .blendfile import load_scene
    from .imageio import write_image

    scene = load_scene(args.scene)
    t0 = time.perf_counter()
    try:
        result = bake(scene, _bake_options(args), progress=_progress(args))
    except BakeError as exc:
        raise CommandError(str(exc)) from exc
    t1 = time.perf_counter()
    lights = shade.scene_lights(result.scene, args.light_samples, result.background,
                                args.world_samples)
    vis = shade.sample_visibility(result, lights)
    t2 = time.perf_counter()
    img = shade.gather(result, shade.reference_colors(result, lights, vis))
    t3 = time.perf_counter()
    write_image(args.output, img)
    timings = {"visibility_s": t1 - t0, "shadows_s": t2 - t1, "shading_s": t3 - t2}
    _emit(args, {"command": "reference", "output": args.output, "timings": timings,
                 "stats": result.stats()},
          f"wrote {args.output} ({img.shape[1]}x{img.shape[0]}) in {t3 - t0:.2f} s")
    return EXIT_OK


def cmd_info(args: argparse.Namespace) -> int:
    """Statistics of a cache: compression (Figures 5, 10), what the scene needs, timings."""
    from .bake.cache import CacheError, read_manifest

    try:
        m = read_manifest(args.cache)
    except CacheError as exc:
        raise CommandError(str(exc)) from exc
    st = m.get("stats", {})
    lines = [f"cache {args.cache}: {st.get('resolution')}, scene {m['scene_hash'][:12]}, "
             f"options {m['options_hash'][:12]}",
             f"  subpixel samples {st.get('subpixel_samples')} -> IFB entries "
             f"{st.get('ifb_entries')} ({st.get('entries_per_subpixel', 0):.3f} per subpixel; "
             f"{st.get('ifb_entries_pruned', 0)} pruned, a pixel moved "
             f"<= {st.get('ifb_pruned_max_fraction', 0.0):.2e} of its weight)",
             f"  shading samples diced {st.get('shading_samples_diced')} -> kept "
             f"{st.get('shading_samples_kept')}",
             "  material                 samples  dynamic  varying  unique  ops(static/dyn)"]
    for name, ms in st.get("materials", {}).items():
        lines.append(f"  {name[:24]:24} {ms['samples']:8d} {ms['channels_dynamic']:8d} "
                     f"{ms['channels_varying']:8d} {ms['channels_unique']:7d}  "
                     f"{ms['ops_static']}/{ms['ops_dynamic']}")
    needs = m.get("needs", {})
    lines.append("  needs: " + ", ".join(f"{k}={v}" for k, v in needs.items() if k != "report"))
    if "report" in needs:  # what the scene needed, pass by pass, and what it cost
        from .bake.needs import format_report

        lines += format_report(needs["report"])
    lines.append("  timings: " + ", ".join(f"{k}={v:.3f}" for k, v in m.get("timings", {})
                                           .items()))
    _emit(args, {"command": "info", "cache": args.cache, **m}, "\n".join(lines))
    return EXIT_OK


# --------------------------------------------------------------------------- render


def _parse_set(text: str) -> tuple[str, str, object]:
    """``"Light.prop=value"`` or ``"Material.Node.Input=value"`` -> (owner, prop, value)."""
    if "=" not in text:
        raise CommandError(f"--set {text!r}: expected NAME.PROPERTY=VALUE")
    lhs, value = text.split("=", 1)
    if "." not in lhs:
        raise CommandError(f"--set {text!r}: expected NAME.PROPERTY=VALUE")
    owner, prop = lhs.rsplit(".", 1)
    parts = [p.strip() for p in value.split(",")]
    try:
        val: object = float(parts[0]) if len(parts) == 1 else tuple(float(p) for p in parts)
    except ValueError:
        val = value.strip()
    return owner, prop, val


def cmd_render(args: argparse.Namespace) -> int:
    """Relight a cache with edits and write one refinement level."""
    from lightspeed.runtime.session import NeedsRebake, Session, SessionError

    from .bake.cache import CacheError
    from .imageio import write_image

    try:
        session = Session(args.cache, backend=args.backend, light_samples=args.light_samples,
                          shadow_mode=args.shadows)
    except (CacheError, SessionError) as exc:
        raise CommandError(str(exc)) from exc
    try:
        for text in args.set:
            owner, prop, val = _parse_set(text)
            if owner in session.lights or "." not in owner:  # lights: "Name.prop"
                session.set_light(owner, **{prop: val})
            else:
                session.set_material_input(f"{owner}.{prop}", val)
        result = session.render(args.level)
    except (SessionError, NeedsRebake) as exc:
        raise CommandError(str(exc)) from exc
    finally:
        session.release()
    write_image(args.output, result.image)
    note = f"\nnote: {session.backend_note}" if session.backend_note else ""
    _emit(args, {"command": "render", "output": args.output, "level": result.level,
                 "backend": session.backend, "backend_note": session.backend_note,
                 "shadows": args.shadows, "timings": result.timings,
                 "stats": session.stats, "nodes_run": session.graph.trail},
          f"wrote {args.output} (level {result.level}, {session.backend}) in "
          f"{result.timings['total_s'] * 1000:.1f} ms{note}")
    return EXIT_OK


# --------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``lightspeed`` command."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--json", action="store_true",
                        help="print one machine-readable JSON object on stdout")
    p = argparse.ArgumentParser(prog="lightspeed", description=(
        "Lightspeed for Blender: automatic interactive lighting preview."))
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("demo", parents=[common], help="run the demo scene end to end")
    s.add_argument("-o", "--output", default="out/demo", help="output directory")
    s.add_argument("--scene", help="use this scene instead of the bundled demo scene")
    s.add_argument("--res", default="480x270",
                   help="bake resolution WxH (default 480x270: about a minute on 2 cores)")
    s.add_argument("--spp", type=int, default=4, help="subpixel samples of the bake")
    s.add_argument("--shading-rate", type=float, default=1.0,
                   help="pixels per micro-polygon edge; 0: one sample per hit")
    s.add_argument("--frames", type=int, default=8, help="frames of the edit sequence")
    s.add_argument("--light-samples", type=int, default=None,
                   help="samples over each light's shape (default: 1, area lights 16)")
    s.add_argument("--backend", choices=("gl", "numpy"), default="gl",
                   help="relighting backend (gl falls back to numpy without GL 4.3)")
    s.add_argument("--reference-shadows", choices=("gl", "numpy"), default="gl",
                   help="shadow tracer of the reference (numpy: independent but slow)")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("export", parents=[common],
                       help="export a .blend (or USD) to USD or a snapshot")
    s.add_argument("scene", help=".blend, .usd/.usda/.usdc or .lssnap")
    s.add_argument("-o", "--output", required=True, help="OUT.usd, .usda, .usdc or .lssnap")
    s.add_argument("--frame", type=int, default=None, help="frame to export")
    s.set_defaults(func=cmd_export)

    sampling = argparse.ArgumentParser(add_help=False)
    sampling.add_argument("--res", help="WxH (default: the scene's)")
    sampling.add_argument("--spp", type=int, default=16, help="subpixel samples (passes)")
    sampling.add_argument("--shading-rate", type=float, default=1.0,
                          help="pixels per micro-polygon edge; 0: one sample per hit")
    sampling.add_argument("--max-layers", type=int, default=8, help="transparency depth")
    sampling.add_argument("--opacity-threshold", type=float, default=0.996)
    sampling.add_argument("--seed", type=int, default=0)
    sampling.add_argument("--dynamic", action="append", default=[],
                          help='editable material input "Mat.Node.Input" (repeatable)')
    sampling.add_argument("--memory-budget", type=float, default=1024.0,
                          help="MB; larger caches are cut into screen tiles")
    sampling.add_argument("--ifb-min-weight", type=float, default=1e-4,
                          help="prune IFB entries lighter than this share of their "
                               "pixel's weight (0: exact)")

    s = sub.add_parser("bake", parents=[common, sampling],
                       help="compile and bake a scene's caches")
    s.add_argument("scene")
    s.add_argument("-o", "--output", required=True, help="cache directory")
    s.add_argument("--half", action="store_true", help="store channels as float16")
    s.set_defaults(func=cmd_bake)

    s = sub.add_parser("render", parents=[common], help="relight from a cache")
    s.add_argument("cache")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--level", type=int, choices=range(4), default=3,
                   help="0: 4x4 blocks, 1: 2x2, 2: one entry per pixel, 3: full")
    s.add_argument("--set", action="append", default=[],
                   help='"Light.prop=value" or "Material.Node.Input=value" (repeatable)')
    s.add_argument("--backend", choices=("auto", "gl", "numpy"), default="auto",
                   help="auto: GL when an OpenGL 4.3 context can be made, else numpy")
    s.add_argument("--shadows", choices=("rays", "maps"), default="rays",
                   help="ray-traced shadows through the bake's BVH, or shadow maps")
    s.add_argument("--light-samples", type=int, default=None,
                   help="samples over each light's shape (default: 1, area lights 16)")
    s.set_defaults(func=cmd_render)

    s = sub.add_parser("reference", parents=[common, sampling],
                       help="in-house reference hider")
    s.add_argument("scene")
    s.add_argument("-o", "--output", required=True, help="OUT.exr")
    s.add_argument("--light-samples", type=int, default=64,
                   help="samples over each light's shape")
    s.add_argument("--world-samples", type=int, default=256)
    s.set_defaults(func=cmd_reference)

    s = sub.add_parser("cycles", parents=[common], help="Cycles with matched settings")
    s.add_argument("scene")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--spp", type=int, default=64)
    s.add_argument("--res", help="WxH (default: the scene's)")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=cmd_cycles)

    s = sub.add_parser("compare", parents=[common], help="error metrics between images")
    s.add_argument("a")
    s.add_argument("b")
    s.add_argument("--heatmap", help="write the 8-bit error heat map (PNG)")
    s.add_argument("--heatmap-scale", type=float, default=10.0,
                   help="error (percent of 8-bit max) shown as white")
    s.set_defaults(func=cmd_compare)

    s = sub.add_parser("bench", parents=[common], help="run time against error")
    from . import benchmark

    benchmark.add_arguments(s)
    s.set_defaults(func=lambda a: benchmark.cmd_bench(a))

    s = sub.add_parser("serve", parents=[common], help="the compiler service (loopback)")
    s.add_argument("--port", type=int, default=0, help="TCP port (0: a free one)")
    s.add_argument("--host", default="127.0.0.1", help="loopback address only (127.0.0.1, ::1)")
    s.add_argument("--shader-cache", help="compiled-shader cache directory (default "
                   "$LIGHTSPEED_SHADER_CACHE or ~/.cache/lightspeed/shaders)")
    s.add_argument("--max-jobs", type=int, default=1, help="bakes that may run at once")
    s.add_argument("--watch-stdin", action="store_true", help="exit when stdin closes")

    def cmd_serve(a: argparse.Namespace) -> int:
        """``lightspeed serve`` (``service.cmd_serve``, imported when it runs)."""
        from .service import cmd_serve as run

        return run(a)

    s.set_defaults(func=cmd_serve)

    s = sub.add_parser("info", parents=[common], help="cache statistics")
    s.add_argument("cache")
    s.set_defaults(func=cmd_info)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lightspeed`` console script."""
    from .scene import SnapshotError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (CommandError, SnapshotError, OSError) as exc:
        msg = str(exc)
        if getattr(args, "json", False):
            print(json.dumps({"command": args.command, "error": msg}))
        else:
            print(f"lightspeed {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
