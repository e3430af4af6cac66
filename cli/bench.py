"""``lightspeed bench``: run time against error, Lightspeed against Cycles, in one run.

On one machine and in one process (Cycles in Blender subprocesses):

* **Cycles** (direct lighting, matched settings: :mod:`lightspeed.compiler.cycles`) at a
  series of sample counts and a converged render; each timed (``render_s``: Blender's
  render call, without process start and file load) and measured against the converged
  image;
* **Lightspeed**: the bake (timed, cache bytes), then through one
  :class:`lightspeed.runtime.session.Session`, per refinement level, the time of a
  *one-light edit* (colour and energy of one light: the light cache holds the others) and
  of an *all-lights edit* (every light changes), each image measured against the
  converged Cycles image and against the in-house reference (``lightspeed reference``
  with the session's sampling: the two must agree to float precision);
* with ``--edit-kinds``, the same rows for other kinds of one-light edit
  (:data:`EDIT_KINDS`: the key light's specular factor, a spot's blend, a point or an
  area light moved, an area light's size), each with its speed ratio at equal error;
* a **sweep** of the quality knobs, one at a time from the base settings: shading rate,
  subpixel samples, shadow mode, shadow quality (light samples), half- vs single-precision
  cache channels; for each the bake time, cache bytes, full-level one-light edit time and
  error against converged Cycles.

Edits alternate between a changed light and the scene's own values; timings are the
median over every edit, errors are those of the images rendered after the edits that
restore the scene's values (what Cycles rendered).

The **speed ratio at equal error** of a Lightspeed point is the time Cycles needs to reach
the same error (its time-against-error curve, interpolated log-log, taking Cycles' best
error so far at each time) divided by the Lightspeed time.  Below Cycles' lowest error
(other than the converged render's, which is zero by definition) it is a bound
(``>= X``); above its highest (worse than one sample per pixel) it is ``<= X``.

Output in ``-o DIR``: ``bench.json``, ``bench.md`` (the tables), ``bench.png`` (log-log
time against error, Pareto front marked; matplotlib, the ``bench`` extra), the Cycles and
Lightspeed images and a heat map.  Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import copy
import inspect
import json
import math
import os
import platform
import shutil
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from .common import CommandError, add_bake_arguments, emit, parse_res
from .demo import build_bundled_scene, bundled_scenes
from .render import add_shadow_device_argument

SCENE_SUFFIXES = (".blend", ".usd", ".usda", ".usdc", ".lssnap")
CYCLES_SUFFIXES = (".blend", ".usd", ".usda", ".usdc")
METRICS = ("rmse", "mean_8bit_pct")
KNOBS = ("shading-rate", "spp", "shadow-mode", "light-samples", "half")
ONE_LIGHT_BAR = 100.0  # DESIGN.md section 5: full refinement >= 100x faster than Cycles
#: One-light edit kinds ``--edit-kinds`` measures (``color_energy`` is the one-light row).
EDIT_KINDS: dict[str, str] = {
    "color_energy": "colour and energy of the key light",
    "specular": "specular factor of the key light",
    "spot_blend": "blend of the first spot light",
    "move_point": "the first point light moved by a few centimetres",
    "move_area": "the first area light moved by a few centimetres",
    "size_area": "size of the first area light",
}
#: Light type each kind edits (the others edit the key light).
_KIND_TYPES = {"spot_blend": "SPOT", "move_point": "POINT", "move_area": "AREA",
               "size_area": "AREA"}
#: The move of ``move_*`` (m), scaled by 1, 2 on alternate changes.
MOVE_OFFSET = (0.06, -0.04, 0.03)

#: Sizes of a full run and of ``--quick`` (fits in a minute on 2 cores for the demo).
if TYPE_CHECKING:  # numpy is imported where it is used: building the CLI parser stays light
    import numpy as np

PRESETS: dict[str, dict[str, Any]] = {
    "full": {"res": None, "cycles_spp": "1,4,16,64,256,1024", "converged_spp": 4096,
             "converged_time_limit": 300.0, "spp": 16, "edits": 5,
             "sweep": {"shading-rate": "0.5,1,2", "spp": "4,16", "shadow-mode": "rays,maps",
                       "light-samples": "1,4,16", "half": "0,1"}},
    "quick": {"res": "160x90", "cycles_spp": "1,4,16,64", "converged_spp": 256,
              "converged_time_limit": 0.0, "spp": 4, "edits": 3,
              "sweep": {"shading-rate": "2", "spp": "16", "shadow-mode": "maps",
                        "light-samples": "4", "half": "1"}},
}


# --------------------------------------------------------------------------- progress


class Progress:
    """Progress lines on stderr: ``bench [  12.3 s] stage: what``."""

    def __init__(self, quiet: bool = False) -> None:
        self.t0 = time.perf_counter()
        self.quiet = quiet

    def elapsed(self) -> float:
        """Seconds since the run started."""
        return time.perf_counter() - self.t0

    def __call__(self, msg: str) -> None:
        if not self.quiet:
            print(f"bench [{self.elapsed():6.1f} s] {msg}", file=sys.stderr, flush=True)

    def bake_callback(self, label: str) -> Callable[[str, float], None]:
        """A ``bake(progress=...)`` callback printing each bake stage once."""
        seen: set[str] = set()

        def cb(what: str, frac: float) -> None:
            stage = what.split(" ")[0]
            if stage not in seen:
                seen.add(stage)
                self(f"{label}: {what}")

        return cb


# --------------------------------------------------------------------------- scenes


def resolve_scene(spec: str, out_dir: Path, cycles_scene: str | None = None
                  ) -> tuple[str, Path, Path]:
    """SCENE argument -> (name, file the snapshot is read from, file Cycles renders).

    A file (``.blend``, USD, ``.lssnap``) or the name of a bundled scene (built into
    ``out_dir``).  A snapshot file holds no Blender scene, so Cycles needs
    ``--cycles-scene``.
    """
    path = Path(spec)
    if path.is_file():
        if path.suffix.lower() not in SCENE_SUFFIXES:
            raise CommandError(f"{spec}: unknown scene type '{path.suffix}' (use "
                               f"{', '.join(SCENE_SUFFIXES)} or a bundled scene name)")
        name, scene = path.stem, path
    elif path.suffix == "" and spec in bundled_scenes():
        name, scene = spec, build_bundled_scene(spec, out_dir)
    else:
        raise CommandError(f"{spec}: no such file, and not a bundled scene (bundled: "
                           f"{', '.join(bundled_scenes())})")
    cyc = Path(cycles_scene) if cycles_scene else scene
    if cycles_scene and not cyc.exists():
        raise CommandError(f"--cycles-scene {cycles_scene}: no such file")
    if cyc.suffix.lower() not in CYCLES_SUFFIXES:
        raise CommandError(f"{cyc}: Cycles cannot render a '{cyc.suffix}' file; pass the "
                           f".blend or USD it came from with --cycles-scene FILE")
    return name, scene, cyc


def dir_bytes(path: Path) -> int:
    """Bytes of every file under ``path``."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


# --------------------------------------------------------------------------- Cycles


def _metrics(img: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    from lightspeed.compiler.metrics import compare_images

    m = compare_images(img[..., :3], ref[..., :3])
    return {k: m[k] for k in ("rmse", "mean_8bit_pct", "p99_8bit_pct", "max_abs", "max_rel")}


def cycles_series(scene: Path, spps: list[int], res: tuple[int, int] | None, out_dir: Path,
                  converged_spp: int, converged_time_limit: float = 0.0,
                  progress: Callable[[str], None] = lambda m: None, seed: int = 2,
                  converged_seed: int = 1) -> tuple[np.ndarray, dict, list[dict]]:
    """The converged Cycles render and a series of sample counts measured against it.

    Returns ``(converged RGBA image, converged record, [record per spp])``; a record has
    ``spp, render_s, wall_s, output`` and (series) the error metrics against the converged
    image.  Different seeds keep the series' noise independent of the converged image's.
    """
    from lightspeed.compiler.cycles import CyclesError, render_cycles
    from lightspeed.compiler.imageio import read_image

    out_dir.mkdir(parents=True, exist_ok=True)

    def one(spp: int, seed_: int, path: Path, limit: float = 0.0) -> dict:
        t0 = time.perf_counter()
        try:
            rep = render_cycles(str(scene), str(path), spp=spp, res=res, seed=seed_,
                                time_limit=limit)
        except CyclesError as exc:
            raise CommandError(str(exc)) from exc
        return {"spp": spp, "render_s": float(rep["render_s"]),
                "wall_s": time.perf_counter() - t0, "output": str(path),
                "resolution": rep.get("resolution")}

    limit = f" (time limit {converged_time_limit:g} s)" if converged_time_limit else ""
    progress(f"cycles: converged render, {converged_spp} spp{limit} ...")
    conv = one(converged_spp, converged_seed, out_dir / f"converged_{converged_spp}.exr",
               converged_time_limit)
    conv["time_limit_s"] = converged_time_limit
    converged = read_image(conv["output"])
    progress(f"cycles: converged in {conv['render_s']:.2f} s")
    series = []
    for spp in spps:
        rec = one(spp, seed, out_dir / f"cycles_{spp}.exr")
        rec.update(_metrics(read_image(rec["output"]), converged))
        series.append(rec)
        progress(f"cycles: {spp} spp in {rec['render_s']:.3f} s: rmse {rec['rmse']:.4g}, "
                 f"mean_8bit_pct {rec['mean_8bit_pct']:.3g}")
    return converged, conv, series


def cycles_time_at(series: list[dict], err: float, metric: str) -> dict[str, Any]:
    """The time (and spp) Cycles needs to reach error ``err`` in ``metric``.

    Points are taken in order of time with Cycles' best error so far (a noisier later
    point does not undo an earlier one); between two points time and spp are
    interpolated linearly in log-log.  ``kind``: ``interpolated``; ``lower_bound`` when
    ``err`` is below every point (Cycles needs more than its last render: ``time_s`` is that
    render's time, and ``estimate_s`` extrapolates the last two points' slope);
    ``upper_bound`` when ``err`` is above every point (its first render already does
    better); ``none`` without usable points.
    """
    pts = sorted((p for p in series if p.get(metric, 0) > 0 and p["render_s"] > 0),
                 key=lambda p: p["render_s"])
    if not pts or not math.isfinite(err) or err <= 0:
        return {"kind": "none", "time_s": None, "spp": None}
    env, best = [], math.inf
    for p in pts:
        best = min(best, p[metric])
        env.append((p["render_s"], best, p["spp"]))
    if err >= env[0][1]:
        return {"kind": "upper_bound", "time_s": env[0][0], "spp": env[0][2]}
    for (t0, e0, s0), (t1, e1, s1) in zip(env, env[1:]):
        if e1 <= err:  # e0 > err >= e1, so e0 > e1
            f = math.log(e0 / err) / math.log(e0 / e1)
            return {"kind": "interpolated", "time_s": t0 * (t1 / t0) ** f,
                    "spp": s0 * (s1 / s0) ** f}
    t1, e1, s1 = env[-1]
    out: dict[str, Any] = {"kind": "lower_bound", "time_s": t1, "spp": s1, "estimate_s": None}
    distinct = [(t, e) for t, e, _ in env if e > e1]
    if distinct:  # slope of log error against log time over the last decrease
        t0, e0 = distinct[-1]
        slope = math.log(e1 / e0) / math.log(t1 / t0) if t1 > t0 else 0.0
        if slope < 0:
            out["estimate_s"] = t1 * (err / e1) ** (1.0 / slope)
    return out


def ratio_at(series: list[dict], err: float, metric: str, seconds: float) -> dict[str, Any]:
    """Speed ratio at equal error: Cycles' time to reach ``err`` over ``seconds``."""
    at = cycles_time_at(series, err, metric)
    if at["time_s"] is None or seconds <= 0:
        return {**at, "ratio": None, "text": "n/a"}
    r = at["time_s"] / seconds
    sign = {"interpolated": "", "lower_bound": ">= ", "upper_bound": "<= "}[at["kind"]]
    out = {**at, "ratio": r, "text": f"{sign}{r:.3g}"}
    if at.get("estimate_s"):
        out["estimate_ratio"] = at["estimate_s"] / seconds
    return out


# --------------------------------------------------------------------------- Lightspeed


def time_levels(session: Any, edit: Callable[[int], None], levels: list[int], repeats: int,
                warmup: bool,
                on_image: Callable[[int, int, np.ndarray], None] | None = None
                ) -> dict[str, Any]:
    """Apply ``edit(r)`` then render every level in order, ``repeats`` times; medians.

    With ``warmup``, one edit (``edit(repeats)``) first, timed apart (``first_edit``): the
    first edit of a kind changes what the light cache holds.  ``on_image(r, level,
    image)`` sees every timed image.  Per level: ``median_ms``, ``max_ms``, ``min_ms``,
    the medians of the render's own timings, and ``cumulative_median_ms`` (the
    median time from the edit to this level when the levels are rendered in order).
    """
    walls: dict[int, list[float]] = {lv: [] for lv in levels}
    cums: dict[int, list[float]] = {lv: [] for lv in levels}
    parts: dict[int, list[dict[str, float]]] = {lv: [] for lv in levels}
    traced = []
    first: dict[str, float] = {}
    if warmup:
        edit(repeats)
        for lv in levels:
            t0 = time.perf_counter()
            session.render(lv)
            first[f"level{lv}_ms"] = 1e3 * (time.perf_counter() - t0)
    for r in range(repeats):
        edit(r)
        before = session.stats["shadow_passes"]
        cum = 0.0
        for lv in levels:
            t0 = time.perf_counter()
            res = session.render(lv)
            dt = time.perf_counter() - t0
            cum += dt
            walls[lv].append(dt)
            cums[lv].append(cum)
            parts[lv].append(res.timings)
            if on_image is not None:
                on_image(r, lv, res.image)
        traced.append(session.stats["shadow_passes"] - before)
    out: dict[str, Any] = {"repeats": repeats, "shadow_passes_per_edit": traced}
    if warmup:
        out["first_edit"] = first
    for lv in levels:
        w = walls[lv]
        out[f"level{lv}"] = {
            "median_ms": 1e3 * statistics.median(w), "max_ms": 1e3 * max(w),
            "min_ms": 1e3 * min(w),
            "cumulative_median_ms": 1e3 * statistics.median(cums[lv]),
            **{f"{k[:-2]}_median_ms": 1e3 * statistics.median(p[k] for p in parts[lv])
               for k in parts[lv][0]}}
    return out


def _edit_lights(session: Any, names: list[str]) -> Callable[[int], None]:
    """An edit over ``names``: even ``r`` changes colour and energy, odd ``r`` restores."""
    import numpy as np

    orig = {n: session.light(n) for n in names}

    def edit(r: int) -> None:
        for n in names:
            lt = orig[n]
            if r % 2 == 0:
                tint = np.array([1.0, 0.8, 0.65]) * (0.9 + 0.05 * (r % 4))
                session.set_light(n, energy=lt.energy * 0.6,
                                  color=tuple(float(x) for x in np.asarray(lt.color) * tint))
            else:
                session.set_light(n, energy=lt.energy, color=tuple(lt.color))

    return edit


def parse_edit_kinds(text: str | None) -> list[str]:
    """``--edit-kinds`` (comma list of :data:`EDIT_KINDS`, or ``all``) -> kinds, in order."""
    if text is None or not text.strip():
        return ["color_energy"]
    out: list[str] = []
    for part in text.split(","):
        kind = part.strip().replace("-", "_")
        if kind == "all":
            out += list(EDIT_KINDS)
        elif kind in EDIT_KINDS:
            out.append(kind)
        elif kind:
            raise CommandError(f"--edit-kinds {text!r}: unknown kind '{kind}' (kinds: "
                               f"{', '.join(EDIT_KINDS)}, all)")
    if not out:
        raise CommandError(f"--edit-kinds {text!r}: no kinds")
    return [k for k in EDIT_KINDS if k in out]


def kind_edit(session: Any, kind: str, key: str
              ) -> tuple[str | None, Callable[[int], None] | None, str]:
    """``(light, edit, note)`` for one :data:`EDIT_KINDS` kind; ``(None, None, why)`` when
    the scene has no light of the type it edits.

    As :func:`_edit_lights`: even ``r`` changes the light (two values alternating, so
    consecutive changes differ), odd ``r`` restores the scene's value.
    """
    import numpy as np

    from lightspeed.compiler.bake import shade

    if kind == "color_energy":
        return key, _edit_lights(session, [key]), EDIT_KINDS[kind]
    want = _KIND_TYPES.get(kind)
    light = key
    if want is not None:
        light = next((n for n in session.lights if n != shade.WORLD_LIGHT
                      and session.light(n).type == want), None)
        if light is None:
            return None, None, f"the scene has no {want.lower()} light"
    orig = session.light(light)

    def changed(r: int) -> dict[str, Any]:
        step = 1.0 + 0.5 * (r % 4)  # 1 or 2: r is even
        if kind == "specular":
            base = orig.specular_factor if orig.specular_factor > 0 else 1.0
            return {"specular_factor": base * (0.3 + 0.2 * step)}
        if kind == "spot_blend":  # blend is in [0, 1]: widen a sharp one, sharpen a soft one
            b = orig.spot_blend
            return {"spot_blend": b * (1.0 + 0.5 * step) + 0.05 if b < 0.5
                    else b * (1.0 - 0.2 * step)}
        if kind == "size_area":
            return {"size": orig.size * (1.0 + 0.2 * step) if orig.size > 0 else 0.1 * step}
        return {"location": tuple(float(v) for v in
                                  orig.location + np.asarray(MOVE_OFFSET) * step)}

    restore = {"specular": {"specular_factor": orig.specular_factor},
               "spot_blend": {"spot_blend": orig.spot_blend},
               "size_area": {"size": orig.size}}.get(
        kind, {"location": tuple(float(v) for v in orig.location)})

    def edit(r: int) -> None:
        session.set_light(light, **(changed(r) if r % 2 == 0 else restore))

    return light, edit, EDIT_KINDS[kind]


@dataclass
class BakeRun:
    """One bake with its session inputs: what the sweep varies."""

    label: str
    spp: int
    shading_rate: float
    half: bool
    light_samples: int | None
    shadow_mode: str | None = None
    shadow_device: str = "auto"  # --shadow-device: where shadow rays are traced


def _session_kwargs(run: BakeRun) -> dict[str, Any]:
    kw: dict[str, Any] = {"light_samples": run.light_samples,
                          "shadow_device": run.shadow_device}
    if run.shadow_mode is not None:
        kw["shadow_mode"] = run.shadow_mode
    return kw


def shadow_modes_supported() -> bool:
    """Whether this runtime's Session takes ``shadow_mode`` (shadow maps)."""
    from lightspeed.runtime.session import Session

    return "shadow_mode" in inspect.signature(Session).parameters


def _bake(snap: Any, run: BakeRun, res: tuple[int, int] | None, ctx: Any, cache: Path,
          progress: Progress) -> tuple[Any, dict[str, Any]]:
    from lightspeed.compiler.bake.baker import BakeError, BakeOptions, OptionError, bake
    from lightspeed.compiler.bake.cache_io import write_bake
    from lightspeed.compiler.bake.needs import scene_report

    try:
        opts = BakeOptions(spp=run.spp, shading_rate=run.shading_rate, resolution=res,
                           half_channels=run.half)
    except OptionError as exc:  # a --sweep value outside the schema's range
        raise CommandError(f"bake {run.label}: {exc}") from exc
    t0 = time.perf_counter()
    try:
        result = bake(snap, opts, ctx=ctx, progress=progress.bake_callback(
            f"bake {run.label}"))
    except BakeError as exc:
        raise CommandError(str(exc)) from exc
    bake_s = time.perf_counter() - t0
    if cache.exists():
        shutil.rmtree(cache)
    t1 = time.perf_counter()
    write_bake(result, str(cache))
    st = result.stats()
    info = {"bake_s": bake_s, "write_s": time.perf_counter() - t1,
            "timings": result.timings, "cache_bytes": dir_bytes(cache),
            "resolution": st["resolution"], "subpixel_samples": st["subpixel_samples"],
            "shading_samples": st["shading_samples_kept"], "ifb_entries": st["ifb_entries"],
            "diagnostics": result.diagnostics,
            # Per pass, channel, shader variant and sample set: needed, why, cost.
            "pays_for": scene_report(result)}
    progress(f"bake {run.label}: {bake_s:.2f} s, {st['shading_samples_kept']} shading "
             f"samples, {st['ifb_entries']} IFB entries, cache "
             f"{info['cache_bytes'] / 2**20:.2f} MiB")
    return result, info


def _open_session(cache: Path, backend: str, ctx: Any, run: BakeRun) -> Any:
    from lightspeed.runtime.session import Session, SessionError

    from lightspeed.compiler.bake.cache import CacheError

    try:
        return Session(str(cache), backend=backend, ctx=ctx if backend == "gl" else None,
                       **_session_kwargs(run))
    except (CacheError, SessionError) as exc:
        raise CommandError(f"{cache}: cannot open a session: {exc}") from exc


def _first_render(session: Any, levels: list[int]) -> float:
    t0 = time.perf_counter()
    for lv in levels:
        session.render(lv)
    return time.perf_counter() - t0


def _edit_names(session: Any) -> tuple[str, list[str]]:
    from lightspeed.compiler.bake import shade

    names = [n for n in session.lights if n != shade.WORLD_LIGHT]
    if not names:
        raise CommandError("the scene has no lights to edit (only the world)")
    return ("Key" if "Key" in names else names[0]), names


def measure_edits(session: Any, levels: list[int], edits: int, converged: np.ndarray,
                  reference: Callable[[], np.ndarray] | None, out_dir: Path | None,
                  progress: Progress, kinds: tuple[str, ...] = ("one_light", "all_lights"),
                  edit_kinds: tuple[str, ...] = ()) -> dict[str, Any]:
    """Time one-light and all-lights edits per level; errors vs Cycles and the reference.

    ``2 * edits`` timed edits per kind (change, restore, ...) after one warm-up; the
    errors are those of the last restoring edit's images, whose lights are the scene's.
    ``edit_kinds`` (:data:`EDIT_KINDS`) are measured the same way into ``kinds``
    (``color_energy`` is the ``one_light`` measurement itself when that is made);
    a kind the scene has no light for is in ``kinds_skipped`` with the reason.
    """
    from lightspeed.compiler.imageio import write_image

    key, names = _edit_names(session)
    out: dict[str, Any] = {"light": key, "lights": names}
    # (store, name, progress label, edit)
    plan: list[tuple[dict[str, Any], str, str, Callable[[int], None]]] = []
    for kind in kinds:
        targets = [key] if kind == "one_light" else names
        what = ", ".join(targets) if kind == "one_light" else "every light"
        plan.append((out, kind, f"{kind} edit ({what})", _edit_lights(session, targets)))
    measured: dict[str, Any] = {}
    skipped: dict[str, str] = {}
    for kind in edit_kinds:
        if kind == "color_energy" and "one_light" in kinds:
            continue
        light, edit, note = kind_edit(session, kind, key)
        if edit is None:
            skipped[kind] = note
            progress(f"{kind} edit: skipped: {note}")
            continue
        plan.append((measured, kind, f"{kind} edit ({light}: {note})", edit))
        measured.setdefault("_lights", {})[kind] = light
    ref_img = None
    for store, name, label, edit in plan:
        images: dict[int, np.ndarray] = {}

        def keep(r: int, lv: int, img: np.ndarray) -> None:
            if r % 2 == 1:
                images[lv] = img

        t = time_levels(session, edit, levels, 2 * edits, True, keep)
        if reference is not None and ref_img is None:
            progress("reference: full shading of the same samples ...")
            t0 = time.perf_counter()
            ref_img = reference()
            out["reference_s"] = time.perf_counter() - t0
            out["reference_vs_cycles"] = _metrics(ref_img, converged)
            if out_dir is not None:
                write_image(str(out_dir / "reference.exr"), ref_img)
        for lv in levels:
            rec = t[f"level{lv}"]
            rec["vs_cycles"] = _metrics(images[lv], converged)
            if ref_img is not None:
                rec["vs_reference"] = _metrics(images[lv], ref_img)
            if out_dir is not None:
                write_image(str(out_dir / f"{name}_L{lv}.exr"), images[lv])
        store[name] = t
        progress(f"{label}: " + ", ".join(f"L{lv} {t[f'level{lv}']['median_ms']:.1f} ms"
                                          for lv in levels))
    if edit_kinds:
        lights = measured.pop("_lights", {})
        out["kinds"] = {}
        for kind in edit_kinds:
            if kind == "color_energy" and "one_light" in out:
                out["kinds"][kind] = {"light": key, "edit": EDIT_KINDS[kind],
                                      "same_as": "one_light"}
            elif kind in measured:
                out["kinds"][kind] = {"light": lights[kind], "edit": EDIT_KINDS[kind],
                                      **measured[kind]}
        out["kinds_skipped"] = skipped
    return out


def kind_record(edits: dict[str, Any], kind: str) -> dict[str, Any] | None:
    """The measurement of one edit kind (``color_energy`` points at ``one_light``)."""
    rec = edits.get("kinds", {}).get(kind)
    if rec is not None and rec.get("same_as"):
        return edits[rec["same_as"]]
    return rec


def add_speed_ratios(rec: dict[str, Any], levels: list[int], series: list[dict],
                     metric: str) -> None:
    """Speed ratios at equal error for each level of one edit measurement, in place."""
    for lv in levels:
        r = rec[f"level{lv}"]
        r["speed_ratio"] = ratio_at(series, r["vs_cycles"][metric], metric,
                                    r["median_ms"] / 1e3)
        r["speed_ratio_cumulative"] = ratio_at(series, r["vs_cycles"][metric], metric,
                                               r["cumulative_median_ms"] / 1e3)
        r["speed_ratio_by_metric"] = {
            m: ratio_at(series, r["vs_cycles"][m], m, r["median_ms"] / 1e3) for m in METRICS}


def edit_kind_summary(report: dict[str, Any]) -> list[str]:
    """One line per ``--edit-kinds`` kind: its speed ratio at equal error, full level."""
    e = report["lightspeed"]["edits"]
    full = max(report["levels"])
    out = []
    for kind in report["settings"].get("edit_kinds", []):
        rec = kind_record(e, kind)
        if rec is None:
            why = e.get("kinds_skipped", {}).get(kind, "not measured")
            out.append(f"speed ratio at equal error, {kind} at full refinement: skipped ({why})")
            continue
        r = rec[f"level{full}"]
        out.append(f"speed ratio at equal error, {kind} at full refinement: "
                   f"{r['speed_ratio']['text']}x ({r['median_ms']:.2f} ms, {report['metric']} "
                   f"{r['vs_cycles'][report['metric']]:.4g})")
    return out


def _reference_fn(result: Any, session: Any, ctx: Any) -> Callable[[], np.ndarray]:
    """The in-house reference of the session's current state (``demo_reference``: one
    ``compiler.reference.render_reference`` call), on the session's shadow device."""
    from .demo import demo_reference

    return lambda: demo_reference(result, session, ctx, "auto")


# --------------------------------------------------------------------------- sweep


def parse_sweep(specs: list[str] | None, no_sweep: bool, preset: dict[str, str]
                ) -> dict[str, list[str]]:
    """``--sweep KNOB[=V1,V2]`` (repeatable; ``all``) -> {knob: [values]} in KNOBS order."""
    if no_sweep:
        return {}
    if not specs:
        specs = list(preset)
    out: dict[str, list[str]] = {}
    for spec in specs:
        for part in ([spec] if "=" in spec else spec.split(",")):
            knob, _, vals = part.partition("=")
            knob = knob.strip().replace("_", "-")
            if knob == "all":
                out.update({k: preset[k].split(",") for k in KNOBS})
                continue
            if knob not in KNOBS:
                raise CommandError(f"--sweep {spec!r}: unknown knob '{knob}' (knobs: "
                                   f"{', '.join(KNOBS)}, all)")
            values = [v.strip() for v in (vals or preset[knob]).split(",") if v.strip()]
            if not values:
                raise CommandError(f"--sweep {spec!r}: no values")
            out[knob] = values
    return {k: out[k] for k in KNOBS if k in out}


def _variant(base: BakeRun, knob: str, value: str) -> BakeRun | None:
    """The base run with one knob changed (None: the value is the base's own)."""
    v = copy.copy(base)
    try:
        if knob == "shading-rate":
            v.shading_rate = float(value)
        elif knob == "spp":
            v.spp = int(value)
        elif knob == "light-samples":
            v.light_samples = int(value)
        elif knob == "half":
            v.half = value.lower() in ("1", "true", "yes", "half", "on")
        elif knob == "shadow-mode":
            v.shadow_mode = None if value == "rays" else value
    except ValueError:
        raise CommandError(f"--sweep {knob}={value}: not a valid value") from None
    if (knob == "shading-rate" and v.shading_rate < 0) or (knob == "spp" and v.spp < 1) or \
            (knob == "light-samples" and v.light_samples < 1):
        raise CommandError(f"--sweep {knob}={value}: out of range")
    same = (v.spp, v.shading_rate, v.half, v.light_samples, v.shadow_mode) == \
           (base.spp, base.shading_rate, base.half, base.light_samples, base.shadow_mode)
    if knob == "light-samples" and base.light_samples is None:
        same = False  # the default (1, area lights 16) differs from any single count
    v.label = f"{knob}={value}"
    return None if same else v


def run_sweep(knobs: dict[str, list[str]], base: BakeRun, base_info: dict[str, Any],
              snap: Any, res: tuple[int, int] | None, ctx: Any, backend: str,
              base_cache: Path, work: Path, levels_full: int, edits: int,
              converged: np.ndarray, series: list[dict], metric: str,
              progress: Progress) -> list[dict[str, Any]]:
    """Each knob value from the base settings: bake, cache bytes, full-level time, error."""
    rows: list[dict[str, Any]] = []
    maps_ok = shadow_modes_supported()
    for knob, values in knobs.items():
        for value in values:
            v = _variant(base, knob, value)
            if v is None:
                continue
            row: dict[str, Any] = {"knob": knob, "value": value, "label": v.label,
                                   "available": True}
            if knob == "shadow-mode" and v.shadow_mode is not None and not maps_ok:
                row.update(available=False, note="not available: this runtime's Session has "
                           "no shadow_mode parameter (shadow maps not built yet)")
                rows.append(row)
                progress(f"sweep {v.label}: {row['note']}")
                continue
            rebake = knob in ("shading-rate", "spp", "half")
            cache = base_cache
            if rebake:
                cache = work / v.label.replace("=", "_")
                _, info = _bake(snap, v, res, ctx, cache, progress)
                row.update({k: info[k] for k in ("bake_s", "cache_bytes", "shading_samples",
                                                 "ifb_entries", "subpixel_samples")})
            else:
                row.update({k: base_info[k] for k in ("bake_s", "cache_bytes",
                                                      "shading_samples", "ifb_entries",
                                                      "subpixel_samples")})
                row["bake_reused"] = True
            session = None
            try:
                session = _open_session(cache, backend, ctx, v)
                row["first_render_s"] = _first_render(session, [levels_full])
                meas = measure_edits(session, [levels_full], edits, converged, None, None,
                                     progress, kinds=("one_light",))
            except Exception as exc:  # a knob value the runtime refuses: report it
                from lightspeed.runtime.session import NeedsRebake, SessionError

                # ImportError: a runtime part still being built (e.g. shadow maps)
                if not isinstance(exc, (SessionError, NeedsRebake, CommandError, TypeError,
                                        ValueError, ImportError, NotImplementedError)):
                    raise
                row.update(available=False, note=f"not available: {type(exc).__name__}: "
                                                 f"{exc}")
                progress(f"sweep {v.label}: {row['note']}")
                rows.append(row)
                continue
            finally:
                if session is not None:
                    session.release()
                if rebake:
                    shutil.rmtree(cache, ignore_errors=True)
            lv = meas["one_light"][f"level{levels_full}"]
            row["full_level_ms"] = lv["median_ms"]
            row["vs_cycles"] = lv["vs_cycles"]
            row["speed_ratio"] = ratio_at(series, lv["vs_cycles"][metric], metric,
                                          lv["median_ms"] / 1e3)
            row["speed_ratio_by_metric"] = {
                m: ratio_at(series, lv["vs_cycles"][m], m, lv["median_ms"] / 1e3)
                for m in METRICS}
            rows.append(row)
            progress(f"sweep {v.label}: full level {lv['median_ms']:.1f} ms, "
                     f"{metric} {lv['vs_cycles'][metric]:.4g}, speed ratio "
                     f"{row['speed_ratio']['text']}")
    return rows


# --------------------------------------------------------------------------- report


def pareto_front(points: list[dict[str, Any]], metric: str) -> list[int]:
    """Indices of the points no other point beats in both time and error (by time)."""
    idx = sorted((i for i, p in enumerate(points) if p["time_s"] > 0 and p[metric] > 0),
                 key=lambda i: (points[i]["time_s"], points[i][metric]))
    front, best = [], math.inf
    for i in idx:
        if points[i][metric] < best:
            front.append(i)
            best = points[i][metric]
    return front


def plot_points(report: dict[str, Any]) -> list[dict[str, Any]]:
    """Every (time, error) point of the run: Cycles, Lightspeed levels, sweep, reference."""
    pts: list[dict[str, Any]] = []
    for c in report["cycles"]["series"]:
        pts.append({"group": "cycles", "label": f"{c['spp']} spp", "time_s": c["render_s"],
                    **{m: c[m] for m in METRICS}})
    ls = report["lightspeed"]
    for kind in ("one_light", "all_lights"):
        for lv in report["levels"]:
            rec = ls["edits"][kind][f"level{lv}"]
            pts.append({"group": kind, "label": f"L{lv}", "time_s": rec["median_ms"] / 1e3,
                        **{m: rec["vs_cycles"][m] for m in METRICS}})
    for row in report.get("sweep", []):
        if row.get("available") and "vs_cycles" in row:
            pts.append({"group": "sweep", "label": row["label"],
                        "time_s": row["full_level_ms"] / 1e3,
                        **{m: row["vs_cycles"][m] for m in METRICS}})
    if "reference_s" in ls["edits"]:
        e = ls["edits"]
        pts.append({"group": "reference", "label": "reference", "time_s": e["reference_s"],
                    **{m: e["reference_vs_cycles"][m] for m in METRICS}})
    return pts


def write_plot(report: dict[str, Any], path: Path) -> str | None:
    """The log-log plot of time against error; returns a note when it cannot be drawn."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return "matplotlib is not installed (pip install 'lightspeed[bench]'): no plot"
    metric = report["metric"]
    pts = report["points"]
    front = set(report["pareto_front"])
    style = {"cycles": ("C0", "o", "Cycles (spp)"), "one_light": ("C3", "s", "one-light edit"),
             "all_lights": ("C1", "^", "all-lights edit"), "sweep": ("C2", "D", "sweep (full)"),
             "reference": ("C7", "x", "in-house reference")}
    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=110)
    for group, (col, mk, name) in style.items():
        g = [p for p in pts if p["group"] == group and p["time_s"] > 0 and p[metric] > 0]
        if not g:
            continue
        ax.plot([p["time_s"] for p in g], [p[metric] for p in g], marker=mk, color=col,
                linestyle="-" if group in ("cycles", "one_light", "all_lights") else "none",
                label=name, alpha=0.85)
        for p in g:
            ax.annotate(p["label"], (p["time_s"], p[metric]), fontsize=7,
                        xytext=(4, 3), textcoords="offset points")
    fp = [pts[i] for i in report["pareto_front"]]
    if fp:
        xs = [p["time_s"] for p in fp]
        ys = [p[metric] for p in fp]
        ax.step(xs, ys, where="post", color="k", linestyle="--", linewidth=1,
                label="Pareto front")
        ax.scatter(xs, ys, s=140, facecolors="none", edgecolors="k", linewidths=1.2)
    full = report["headline"]
    if full.get("ratio"):
        t_ls, e = full["time_s"], full["error"]
        t_c = full["cycles_time_s"]
        ax.annotate("", xy=(t_ls, e), xytext=(t_c, e),
                    arrowprops={"arrowstyle": "<->", "color": "C3", "lw": 1})
        ax.text(math.sqrt(t_ls * t_c), e * 0.94, f"{full['text']}x at equal error",
                color="C3", ha="center", va="top", fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("time (s): Cycles render / Lightspeed edit-to-image")
    ax.set_ylabel(f"{metric} vs converged Cycles")
    ax.set_title(f"{report['scene']['name']} {report['resolution'][0]}x"
                 f"{report['resolution'][1]}: time against error ({len(front)} on the front)",
                 fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, format="png")
    plt.close(fig)
    os.replace(tmp, path)
    return None


def _f(x: Any, fmt: str = ".3g") -> str:
    return "-" if x is None else format(x, fmt)


def _edit_head(metric: str, other: str) -> list[str]:
    """The header of a Markdown table of edit rows (:func:`_edit_row`)."""
    return ["| edit | level | ms | cumulative ms | rmse | mean_8bit_pct | p99_8bit_pct | "
            f"max_rel vs reference | Cycles s at equal {metric} | Cycles spp | "
            f"speed ratio ({metric}) | speed ratio ({other}) |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
            "| ---: |"]


def _edit_row(name: str, lv: int, rec: dict[str, Any], other: str) -> str:
    """One Markdown row of an edit measurement at one level."""
    sr = rec["speed_ratio"]
    vr = rec.get("vs_reference", {})
    return (f"| {name} | {lv} | {rec['median_ms']:.2f} | "
            f"{rec['cumulative_median_ms']:.2f} | {rec['vs_cycles']['rmse']:.4g} | "
            f"{rec['vs_cycles']['mean_8bit_pct']:.3g} | "
            f"{rec['vs_cycles']['p99_8bit_pct']:.3g} | {_f(vr.get('max_rel'))} | "
            f"{_f(sr['time_s'])} | {_f(sr['spp'], '.0f')} | {sr['text']} | "
            f"{rec['speed_ratio_by_metric'][other]['text']} |")


def markdown(report: dict[str, Any]) -> str:
    """The bench's tables (what ``bench.md`` holds and the command prints)."""
    metric = report["metric"]
    res = report["resolution"]
    sc = report["scene"]
    mach = report["machine"]
    cyc = report["cycles"]
    ls = report["lightspeed"]
    conv = cyc["converged"]
    limit = f", time limit {conv['time_limit_s']:g} s" if conv["time_limit_s"] else ""
    reps = ls["edits"]["one_light"]["repeats"]
    other = next(m for m in METRICS if m != metric)
    lines = [f"# lightspeed bench: {sc['name']} at {res[0]}x{res[1]}", "",
             f"Machine: {mach['cpus']} CPUs, GL {mach['gl_renderer']}, backend "
             f"{report['backend']}, shadow rays on the "
             f"{str(report.get('shadow_device', 'gpu')).upper()}; load average "
             f"{_f(mach['load_before'][0], '.2f')} before, "
             f"{_f(mach['load_after'][0], '.2f')} after; run {report['total_s']:.1f} s.  "
             f"Error: against converged Cycles ({conv['spp']} spp{limit}, "
             f"{conv['render_s']:.1f} s); the speed ratios use `{metric}`.", "",
             "## Cycles (direct lighting, matched settings)", "",
             "| spp | render s | rmse | mean_8bit_pct | p99_8bit_pct |",
             "| ---: | ---: | ---: | ---: | ---: |"]
    for c in cyc["series"]:
        lines.append(f"| {c['spp']} | {c['render_s']:.3f} | {c['rmse']:.4g} | "
                     f"{c['mean_8bit_pct']:.3g} | {c['p99_8bit_pct']:.3g} |")
    b = ls["bake"]
    lines += ["", f"## Lightspeed (bake {ls['base']['spp']} spp, shading rate "
              f"{ls['base']['shading_rate']:g}, light samples "
              f"{ls['base']['light_samples'] or 'default'}; {reps} edits, median)", "",
              *_edit_head(metric, other)]
    for kind in ("one_light", "all_lights"):
        name = f"one light ({ls['edits']['light']})" if kind == "one_light" else "all lights"
        lines += [_edit_row(name, lv, ls["edits"][kind][f"level{lv}"], other)
                  for lv in report["levels"]]
    e = ls["edits"]
    if "reference_s" in e:
        rv = e["reference_vs_cycles"]
        lines.append(f"| reference (full shading) | - | {e['reference_s'] * 1e3:.0f} | - | "
                     f"{rv['rmse']:.4g} | {rv['mean_8bit_pct']:.3g} | {rv['p99_8bit_pct']:.3g}"
                     f" | 0 | - | - | - | - |")
    kinds = report["settings"].get("edit_kinds", [])
    if kinds:
        # color_energy is the one-light row above: not repeated.
        rows = [_edit_row(f"{kind} ({e['kinds'][kind]['light']})", lv,
                          e["kinds"][kind][f"level{lv}"], other)
                for kind in kinds if kind in e.get("kinds", {})
                and not e["kinds"][kind].get("same_as") for lv in report["levels"]]
        lines += ["", "## One-light edits by kind (`--edit-kinds`)", ""]
        lines += [*_edit_head(metric, other), *rows, ""] if rows else []
        lines += [f"* {line}" for line in report.get("edit_kind_summary", [])]
    bb = ls["bake_vs_cycles"]
    lines += ["", f"Bake: {b['bake_s']:.2f} s (+ {b['write_s']:.2f} s write; first render, "
              f"every light's shadows: {ls['first_render_s']:.2f} s), cache "
              f"{b['cache_bytes'] / 2**20:.2f} MiB, {b['shading_samples']} shading samples, "
              f"{b['ifb_entries']} IFB entries for {b['subpixel_samples']} subpixel samples.  "
              f"Cycles at the full level's error: {_f(bb['cycles_time_s'])} s "
              f"({bb['kind']}); bake / that = {_f(bb['ratio'])}."]
    if report.get("sweep"):
        lines += ["", "## Sweep (one knob at a time from the base settings; full level, "
                  "one-light edit)", "",
                  "| knob | bake s | cache MiB | shading samples | full-level ms | rmse | "
                  f"mean_8bit_pct | speed ratio ({metric}) | speed ratio ({other}) | note |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
        for row in report["sweep"]:
            if not row.get("available"):
                lines.append(f"| {row['label']} | - | - | - | - | - | - | - | - | "
                             f"{row.get('note', '')} |")
                continue
            vc = row["vs_cycles"]
            lines.append(f"| {row['label']} | {row['bake_s']:.2f}"
                         f"{' (base)' if row.get('bake_reused') else ''} | "
                         f"{row['cache_bytes'] / 2**20:.2f} | {row['shading_samples']} | "
                         f"{row['full_level_ms']:.2f} | {vc['rmse']:.4g} | "
                         f"{vc['mean_8bit_pct']:.3g} | {row['speed_ratio']['text']} | "
                         f"{row['speed_ratio_by_metric'][other]['text']} | |")
    pays = report.get("lightspeed", {}).get("bake", {}).get("pays_for")
    if pays:
        from lightspeed.compiler.bake.needs import format_report

        lines += ["", "## What the scene pays for (the base bake)", "", "```"]
        lines += format_report(pays) + ["```"]
    lines += ["", "## Bars (DESIGN.md section 5)", ""]
    lines += [f"* {v}" for v in report["verdicts"]]
    notes = report.get("notes") or []
    if notes:
        lines += [""] + [f"* note: {n}" for n in notes]
    return "\n".join(lines) + "\n"


def verdicts(report: dict[str, Any]) -> list[str]:
    """The bars this run measures, each with its figure and verdict."""
    h = report["headline"]
    out = []
    kind_word = {"interpolated": "interpolated", "lower_bound":
                 "a lower bound: Lightspeed's error is below every Cycles point but the "
                 "converged one", "upper_bound": "an upper bound: Lightspeed's error is above "
                 "Cycles' first point", "none": "no Cycles points"}[h["kind"]]
    if h["ratio"] is None:
        verdict = "not measured"
    elif h["ratio"] >= ONE_LIGHT_BAR:
        verdict = "met"
    elif h["kind"] == "lower_bound":
        verdict = "undetermined (the bound is below the bar; add Cycles sample counts)"
    else:
        verdict = "NOT met"
    est = f"; extrapolated estimate {h['estimate_ratio']:.3g}x" if h.get("estimate_ratio") \
        else ""
    out.append(f"speed ratio at equal error ({report['metric']}), one-light edit at full "
               f"refinement (level {h['level']}, {h['time_s'] * 1e3:.2f} ms, {report['metric']} "
               f"{h['error']:.4g}) vs Cycles: {h['text']}x ({kind_word}{est}); bar >= "
               f"{ONE_LIGHT_BAR:g}x: {verdict}")
    bb = report["lightspeed"]["bake_vs_cycles"]
    if bb["ratio"] is None:
        bv = "not measured"
    elif bb["kind"] == "lower_bound":
        bv = "met" if bb["ratio"] <= 1 else "undetermined (Cycles needs more than its last " \
                                            "point)"
    elif bb["kind"] == "upper_bound":
        bv = "NOT met" if bb["ratio"] > 1 else "undetermined"
    else:
        bv = "met" if bb["ratio"] <= 1 else "NOT met"
    out.append(f"bake time {report['lightspeed']['bake']['bake_s']:.2f} s vs one Cycles render "
               f"at the full level's error ({_f(bb['cycles_time_s'])} s, {bb['kind']}): ratio "
               f"{_f(bb['ratio'])}; bar <= 1: {bv}")
    rv = report["lightspeed"]["edits"]["one_light"][f"level{h['level']}"].get("vs_reference")
    if rv:
        ok = rv["max_rel"] <= 1e-4
        out.append(f"preview vs in-house reference, same settings: max_abs {rv['max_abs']:.3g} "
                   f"= {rv['max_rel']:.3g} x image max; bar <= 1e-4: "
                   f"{'met' if ok else 'NOT met'}")
    vc = report["lightspeed"]["edits"]["one_light"][f"level{h['level']}"]["vs_cycles"]
    ok = vc["mean_8bit_pct"] <= 0.5 and vc["p99_8bit_pct"] <= 3
    out.append(f"preview vs converged Cycles: mean_8bit_pct {vc['mean_8bit_pct']:.3g} (<= 0.5),"
               f" p99_8bit_pct {vc['p99_8bit_pct']:.3g} (<= 3): {'met' if ok else 'NOT met'}")
    return out


# --------------------------------------------------------------------------- command


def _int_list(text: str, flag: str) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CommandError(f"{flag} {text!r}: expected comma-separated integers") from None
    if not vals:
        raise CommandError(f"{flag} {text!r}: empty")
    return vals


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    """The run's sizes: the preset (``--quick`` or full) overridden by explicit flags."""
    p = PRESETS["quick" if args.quick else "full"]
    s = {k: getattr(args, k) if getattr(args, k) is not None else p[k]
         for k in ("res", "cycles_spp", "converged_spp", "converged_time_limit", "spp",
                   "edits")}
    s["res"] = parse_res(s["res"])
    s["cycles_spp"] = sorted(set(_int_list(str(s["cycles_spp"]), "--cycles-spp")))
    s["levels"] = sorted(set(_int_list(args.levels, "--levels")))
    if any(not 0 <= lv <= 3 for lv in s["levels"]):
        raise CommandError(f"--levels {args.levels!r}: levels are 0..3")
    if min(s["cycles_spp"]) < 1 or s["converged_spp"] < 1 or s["spp"] < 1 or s["edits"] < 1:
        raise CommandError("--cycles-spp, --converged-spp, --spp and --edits must be >= 1")
    if args.shading_rate < 0:
        raise CommandError("--shading-rate must not be negative")
    if args.light_samples is not None and args.light_samples < 1:
        raise CommandError("--light-samples must be at least 1")
    s["sweep"] = parse_sweep(args.sweep, args.no_sweep, p["sweep"])
    s["edit_kinds"] = parse_edit_kinds(getattr(args, "edit_kinds", None))
    return s


def run_bench(args: argparse.Namespace, progress: Progress) -> dict[str, Any]:
    """The whole benchmark (see the module docstring); returns the report."""
    from lightspeed.compiler.gl_context import GLError, create_context
    from lightspeed.compiler.blendfile import load_scene
    from lightspeed.compiler.imageio import write_image
    from lightspeed.compiler.metrics import heatmap

    st = _settings(args)
    spec_name = Path(args.scene).stem if Path(args.scene).suffix else args.scene
    out_dir = Path(args.output or Path("out") / "bench" / spec_name)
    out_dir.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    name, scene_path, cycles_path = resolve_scene(args.scene, out_dir, args.cycles_scene)
    progress(f"scene {name}: {scene_path}")
    snap = load_scene(str(scene_path))
    notes: list[str] = []
    # None: the scene's own resolution, for Cycles and the bake alike (checked below).
    converged, conv, series = cycles_series(
        cycles_path, st["cycles_spp"], st["res"], out_dir / "cycles", st["converged_spp"],
        st["converged_time_limit"], progress)
    res = (converged.shape[1], converged.shape[0])
    try:
        ctx = create_context()
    except GLError as exc:
        raise CommandError(f"{exc}: the bake needs OpenGL 4.3 (Mesa llvmpipe through EGL "
                           f"works)") from exc
    gl_renderer = ctx.info.get("GL_RENDERER")
    metric = args.metric
    levels = st["levels"]
    full = max(levels)
    base = BakeRun("base", st["spp"], args.shading_rate, args.half, args.light_samples,
                   shadow_device=getattr(args, "shadow_device", "auto"))
    images = out_dir / "images"
    images.mkdir(exist_ok=True)
    session = None
    try:
        result, binfo = _bake(snap, base, res, ctx, out_dir / "cache", progress)
        if (result.width, result.height) != res:
            raise CommandError(f"the bake is {result.width}x{result.height} but Cycles "
                               f"rendered {res[0]}x{res[1]}: pass --res WxH")
        session = _open_session(out_dir / "cache", args.backend, ctx, base)
        shadow_device, shadow_note = session.shadow_device, session.backend_note
        first_s = _first_render(session, levels)
        progress(f"session ({args.backend}, shadow rays on the {shadow_device.upper()}): "
                 f"first render of every level {first_s:.2f} s (traces every light's shadows)")
        edits = measure_edits(session, levels, st["edits"], converged,
                              _reference_fn(result, session, ctx), images, progress,
                              edit_kinds=tuple(st["edit_kinds"]))
        session.release()
        session = None
        del result
        for rec in [edits[k] for k in ("one_light", "all_lights")] + [
                r for r in edits.get("kinds", {}).values() if not r.get("same_as")]:
            add_speed_ratios(rec, levels, series, metric)
        notes += [f"edit kind {k}: skipped: {why}"
                  for k, why in edits.get("kinds_skipped", {}).items()]
        top = edits["one_light"][f"level{full}"]
        at = cycles_time_at(series, top["vs_cycles"][metric], metric)
        bake_vs = {**at, "cycles_time_s": at["time_s"],
                   "ratio": binfo["bake_s"] / at["time_s"] if at["time_s"] else None,
                   "with_first_render_ratio": (binfo["bake_s"] + first_s) / at["time_s"]
                   if at["time_s"] else None}
        from lightspeed.compiler.imageio import read_image

        write_image(str(images / f"heatmap_one_light_L{full}_vs_cycles.png"),
                    heatmap(read_image(str(images / f"one_light_L{full}.exr")), converged))
        sweep = run_sweep(st["sweep"], base, binfo, snap, res, ctx, args.backend,
                          out_dir / "cache", out_dir / "sweep", full, st["edits"], converged,
                          series, metric, progress) if st["sweep"] else []
    finally:
        if session is not None:
            session.release()
        ctx.release()
    shutil.rmtree(out_dir / "sweep", ignore_errors=True)
    if not shadow_modes_supported() and "shadow-mode" in st["sweep"]:
        notes.append("shadow maps: Session has no shadow_mode yet; only ray-traced shadows "
                     "were measured")
    sr = top["speed_ratio"]
    headline = {"level": full, "time_s": top["median_ms"] / 1e3,
                "error": top["vs_cycles"][metric], "kind": sr["kind"], "ratio": sr["ratio"],
                "text": sr["text"], "cycles_time_s": sr["time_s"],
                "cycles_spp": sr["spp"], "estimate_ratio": sr.get("estimate_ratio")}
    report: dict[str, Any] = {
        "command": "bench", "output": str(out_dir),
        "scene": {"name": name, "path": str(scene_path), "cycles_scene": str(cycles_path),
                  "summary": snap.summary()},
        "resolution": list(res), "metric": metric, "levels": levels, "backend": args.backend,
        "shadow_device": shadow_device, "backend_note": shadow_note,
        "quick": bool(args.quick), "settings": {k: (list(v) if isinstance(v, tuple) else v)
                                                 for k, v in st.items()},
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "gl_renderer": gl_renderer, "load_before": list(load_before),
                    "load_after": list(os.getloadavg())},
        "cycles": {"converged": conv, "series": series},
        "lightspeed": {"base": {"spp": base.spp, "shading_rate": base.shading_rate,
                                "half": base.half, "light_samples": base.light_samples},
                       "bake": binfo, "first_render_s": first_s, "edits": edits,
                       "bake_vs_cycles": bake_vs},
        "sweep": sweep, "headline": headline, "notes": notes,
        "total_s": progress.elapsed()}
    report["points"] = plot_points(report)
    report["pareto_front"] = pareto_front(report["points"], metric)
    report["pareto_labels"] = [f"{report['points'][i]['group']}:{report['points'][i]['label']}"
                               for i in report["pareto_front"]]
    report["verdicts"] = verdicts(report)
    report["edit_kind_summary"] = edit_kind_summary(report)
    return report


def write_outputs(report: dict[str, Any], out_dir: Path) -> str:
    """bench.json, bench.md and bench.png in ``out_dir``; returns the Markdown."""
    _write_json(report, out_dir)  # first: the figures survive a failing plot
    plot = out_dir / "bench.png"
    note = write_plot(report, plot)
    if note:
        report["notes"].append(note)
    else:
        report["plot"] = str(plot)
    text = markdown(report)
    (out_dir / "bench.md").write_text(text)
    _write_json(report, out_dir)
    return text


def _write_json(report: dict[str, Any], out_dir: Path) -> None:
    tmp = out_dir / "bench.json.tmp"
    tmp.write_text(json.dumps(report, indent=1, default=str))
    os.replace(tmp, out_dir / "bench.json")


def cmd_bench(args: argparse.Namespace) -> int:
    """``lightspeed bench SCENE``: run time against error (module docstring)."""
    progress = Progress(quiet=args.quiet)
    report = run_bench(args, progress)
    report["total_s"] = progress.elapsed()
    out_dir = Path(report["output"])
    text = write_outputs(report, out_dir)
    progress(f"wrote {out_dir / 'bench.json'}, {out_dir / 'bench.md'}"
             + (f", {report['plot']}" if report.get("plot") else ""))
    summary = "".join(f"\n{line}" for line in report.get("edit_kind_summary", []))
    emit(args, report, text + f"\n{report['verdicts'][0]}{summary}\n"
                               f"run time {report['total_s']:.1f} s")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``lightspeed bench`` flags (every size is a flag; ``--quick`` presets them)."""
    full, quick = PRESETS["full"], PRESETS["quick"]
    p.add_argument("scene", help=".blend, USD, .lssnap, or a bundled scene name (demo, basic,"
                                 " ...)")
    p.add_argument("-o", "--output", help="output directory (default out/bench/<scene>)")
    p.add_argument("--quick", action="store_true",
                   help=f"a run that fits in about a minute: --res {quick['res']}, "
                        f"--cycles-spp {quick['cycles_spp']}, --converged-spp "
                        f"{quick['converged_spp']}, --spp {quick['spp']}, --edits "
                        f"{quick['edits']}, a small sweep (explicit flags win)")
    # The bake's flags from the schema (the preset fills in what is left None).
    add_bake_arguments(p, only=("resolution", "spp", "shading_rate", "half_channels"),
                       defaults={"spp": None},
                       shown={"spp": f"{full['spp']}, --quick {quick['spp']}",
                              "resolution": f"the scene's, --quick {quick['res']}"})
    p.add_argument("--cycles-spp", default=None,
                   help=f"Cycles sample counts (default {full['cycles_spp']})")
    p.add_argument("--converged-spp", type=int, default=None,
                   help=f"samples of the converged Cycles render (default "
                        f"{full['converged_spp']})")
    p.add_argument("--converged-time-limit", type=float, default=None,
                   help=f"seconds: stop the converged render early (default "
                        f"{full['converged_time_limit']:g}; 0: none)")
    p.add_argument("--light-samples", type=int, default=None,
                   help="samples over each light's shape (default: 1, area lights 16)")
    p.add_argument("--edits", type=int, default=None,
                   help=f"timed edit pairs (change, restore) per measurement, median "
                        f"(default {full['edits']})")
    p.add_argument("--levels", default="0,1,2,3", help="refinement levels, in order")
    p.add_argument("--sweep", action="append", default=None, metavar="KNOB[=V1,V2]",
                   help=f"knobs to sweep, one at a time (repeatable; {', '.join(KNOBS)}, all;"
                        f" default: all, with the preset's values)")
    p.add_argument("--no-sweep", action="store_true", help="no sweep")
    p.add_argument("--edit-kinds", default=None, metavar="KIND[,KIND]",
                   help=f"one-light edit kinds to time per level, each with its speed ratio "
                        f"at equal error ({', '.join(EDIT_KINDS)}, all; default "
                        f"color_energy, the one-light row)")
    p.add_argument("--metric", choices=METRICS, default="mean_8bit_pct",
                   help="error for the plot and the headline speed ratios (both are in the "
                        "JSON and the table); default mean_8bit_pct: rmse is dominated by "
                        "the few over-range highlight pixels")
    p.add_argument("--backend", choices=("gl", "numpy"), default="gl",
                   help="relighting backend")
    add_shadow_device_argument(p)
    p.add_argument("--cycles-scene", default=None,
                   help="the .blend/USD Cycles renders (needed for a .lssnap SCENE)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed bench``."""
    s = sub.add_parser("bench", parents=parents, help="run time against error")
    add_arguments(s)
    s.set_defaults(func=cmd_bench)
