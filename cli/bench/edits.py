"""The edits the bench times: kinds of light edit, per-level timing, and their errors.

Edits alternate between a changed light and the scene's own values; timings are the
median over every edit, errors are those of the images rendered after the edits that
restore the scene's values (what Cycles rendered).  Around each timed edit the session's
shadow counters (``Session.stats``: ``shadow_rays``, ``shadow_points``,
``shadow_uncertain``) are read, giving each edit kind's rays per shading sample and
uncertain share (:func:`shadow_work`).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from ..common import CommandError
from .curves import METRICS, image_metrics, speed_ratio
from .progress import Progress

if TYPE_CHECKING:  # numpy is imported where it is used: building the CLI parser stays light
    import numpy as np

#: One-light edit kinds ``--edit-kinds`` measures (``color_energy`` is the one-light row).
EDIT_KINDS: dict[str, str] = {
    "color_energy": "colour and energy of the key light",
    "specular": "specular factor of the key light",
    "spot_blend": "blend of the first spot light",
    "move_point": "the first point light moved by a few centimetres",
    "move_area": "the first area light moved by a few centimetres",
    "size_area": "size of the first area light",
    "subsurface_scale": "Subsurface Scale of the first subsurface material",
}
#: Light type each kind edits (the others edit the key light).
_KIND_TYPES = {"spot_blend": "SPOT", "move_point": "POINT", "move_area": "AREA",
               "size_area": "AREA"}
#: The move of ``move_*`` (m), scaled by 1, 2 on alternate changes.
MOVE_OFFSET = (0.06, -0.04, 0.03)
#: ``Session.stats`` counters read around each timed edit: rays traced, shading points
#: whose shadows were evaluated, points adaptive sampling found uncertain.
SHADOW_COUNTERS = ("shadow_rays", "shadow_points", "shadow_uncertain")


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
    Per timed edit (the edit and every level): ``shadow_passes_per_edit`` and, for each
    of :data:`SHADOW_COUNTERS`, ``<counter>_per_edit`` (deltas; a counter the session
    lacks counts 0).
    """
    walls: dict[int, list[float]] = {lv: [] for lv in levels}
    cums: dict[int, list[float]] = {lv: [] for lv in levels}
    parts: dict[int, list[dict[str, float]]] = {lv: [] for lv in levels}
    traced = []
    counts: dict[str, list[int]] = {k: [] for k in SHADOW_COUNTERS}
    first: dict[str, float] = {}
    if warmup:
        edit(repeats)
        for lv in levels:
            t0 = time.perf_counter()
            session.render(lv)
            first[f"level{lv}_ms"] = 1e3 * (time.perf_counter() - t0)
    for r in range(repeats):
        start = {k: session.stats.get(k, 0) for k in SHADOW_COUNTERS}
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
        for k in SHADOW_COUNTERS:
            counts[k].append(int(session.stats.get(k, 0) - start[k]))
    out: dict[str, Any] = {"repeats": repeats, "shadow_passes_per_edit": traced,
                           **{f"{k}_per_edit": v for k, v in counts.items()}}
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


def shadow_work(timed: dict[str, Any], shading_samples: int | None) -> dict[str, Any]:
    """Rays per shading sample and uncertain share of one :func:`time_levels` result.

    ``rays_per_shading_sample``: the mean over the timed edits of the rays each traced
    (through every level) over the cache's shading samples (None without a count);
    ``uncertain_share``: uncertain points over the points whose shadows were evaluated,
    summed over the timed edits (None when no point was evaluated).
    """
    rays = timed.get("shadow_rays_per_edit", [])
    points = sum(timed.get("shadow_points_per_edit", []))
    uncertain = sum(timed.get("shadow_uncertain_per_edit", []))
    per_sample = (statistics.fmean(rays) / shading_samples
                  if rays and shading_samples else None)
    return {"shading_samples": shading_samples, "rays_per_shading_sample": per_sample,
            "uncertain_share": uncertain / points if points else None}


def edit_lights(session: Any, names: list[str]) -> Callable[[int], None]:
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


#: Inputs the bench bakes as editable so ``subsurface_scale`` can edit them: the scale
#: of every scattering node (only the translucency pass reads it).
SCATTERING_SCALE = {"ShaderNodeBsdfPrincipled": ("Subsurface Weight", "Subsurface Scale"),
                    "ShaderNodeSubsurfaceScattering": (None, "Scale")}


def scattering_scale_inputs(scene: Any) -> tuple[str, ...]:
    """``"Material.Node.Input"`` of the scale of every scattering node whose weight is
    linked or above 0 (Principled BSDF, Subsurface Scattering) and whose scale is not
    linked, in material order."""
    out = []
    for mat, m in scene.materials.items():
        tree = getattr(m, "node_tree", None)
        for node in getattr(tree, "nodes", ()):
            socks = SCATTERING_SCALE.get(node.type)
            if socks is None or node.mute:
                continue
            by_name = {sk.name: sk for sk in node.inputs}
            weight = by_name.get(socks[0]) if socks[0] else None
            scale = by_name.get(socks[1])
            if scale is None or scale.linked:
                continue
            if weight is not None and not weight.linked and not float(weight.default or 0):
                continue
            out.append(f"{mat}.{node.name}.{socks[1]}")
    return tuple(out)


def kind_edit(session: Any, kind: str, key: str
              ) -> tuple[str | None, Callable[[int], None] | None, str]:
    """``(light, edit, note)`` for one :data:`EDIT_KINDS` kind; ``(None, None, why)`` when
    the scene has no light of the type it edits.

    As :func:`edit_lights`: even ``r`` changes the light (two values alternating, so
    consecutive changes differ), odd ``r`` restores the scene's value.
    """
    import numpy as np

    from lightspeed.compiler.bake import shade

    if kind == "color_energy":
        return key, edit_lights(session, [key]), EDIT_KINDS[kind]
    if kind == "subsurface_scale":
        return _scale_edit(session)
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


def _scale_edit(session: Any) -> tuple[str | None, Callable[[int], None] | None, str]:
    tr = session.bake.translucency
    scales = {sock for _, sock in SCATTERING_SCALE.values()}
    inputs = [] if tr is None else [
        n for n in session.editable_inputs
        if n.split(".", 1)[0] in tr.programs and n.rsplit(".", 1)[-1] in scales]
    if not inputs:
        return None, None, "the scene has no subsurface material"
    name = inputs[0]
    baked = float(tr.programs[name.split(".", 1)[0]].params()[name].attr("default") or 0.0)

    def edit(r: int) -> None:  # even r: 0.75x or 1.5x the baked scale; odd r: restore
        step = 0.75 if r % 4 == 0 else 1.5
        session.set_material_input(
            name, (baked * step if baked > 0 else 0.05 * step) if r % 2 == 0 else baked)

    return name, edit, EDIT_KINDS["subsurface_scale"]


def edit_names(session: Any) -> tuple[str, list[str]]:
    """``(key light, every light but the world)`` of a session; the key light is the one
    named ``Key``, else the first."""
    from lightspeed.compiler.bake import shade

    names = [n for n in session.lights if n != shade.WORLD_LIGHT]
    if not names:
        raise CommandError("the scene has no lights to edit (only the world)")
    return ("Key" if "Key" in names else names[0]), names


def measure_edits(session: Any, levels: list[int], edits: int, converged: np.ndarray,
                  reference: Callable[[], np.ndarray] | None, out_dir: Path | None,
                  progress: Progress, kinds: tuple[str, ...] = ("one_light", "all_lights"),
                  edit_kinds: tuple[str, ...] = (),
                  shading_samples: int | None = None) -> dict[str, Any]:
    """Time one-light and all-lights edits per level; errors vs Cycles and the reference.

    ``2 * edits`` timed edits per kind (change, restore, ...) after one warm-up; the
    errors are those of the last restoring edit's images, whose lights are the scene's.
    ``edit_kinds`` (:data:`EDIT_KINDS`) are measured the same way into ``kinds``
    (``color_energy`` is the ``one_light`` measurement itself when that is made);
    a kind the scene has no light for is in ``kinds_skipped`` with the reason.  Every
    measurement has its :func:`shadow_work` over the cache's ``shading_samples``.
    """
    from lightspeed.compiler.imageio import write_image

    key, names = edit_names(session)
    out: dict[str, Any] = {"light": key, "lights": names}
    # (store, name, progress label, edit)
    plan: list[tuple[dict[str, Any], str, str, Callable[[int], None]]] = []
    for kind in kinds:
        targets = [key] if kind == "one_light" else names
        what = ", ".join(targets) if kind == "one_light" else "every light"
        plan.append((out, kind, f"{kind} edit ({what})", edit_lights(session, targets)))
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
        t.update(shadow_work(t, shading_samples))
        if reference is not None and ref_img is None:
            progress("reference: full shading of the same samples ...")
            t0 = time.perf_counter()
            ref_img = reference()
            out["reference_s"] = time.perf_counter() - t0
            out["reference_vs_cycles"] = image_metrics(ref_img, converged)
            if out_dir is not None:
                write_image(str(out_dir / "reference.exr"), ref_img)
        for lv in levels:
            rec = t[f"level{lv}"]
            rec["vs_cycles"] = image_metrics(images[lv], converged)
            if ref_img is not None:
                rec["vs_reference"] = image_metrics(images[lv], ref_img)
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


def add_speed_ratios(rec: dict[str, Any], levels: list[int], curves: dict[str, list[dict]],
                     metric: str) -> None:
    """Speed ratios at equal error (against the faster Cycles curve,
    :func:`lightspeed.cli.bench.curves.speed_ratio`) for each level of one edit
    measurement, in place."""
    for lv in levels:
        r = rec[f"level{lv}"]
        r["speed_ratio"] = speed_ratio(curves, r["vs_cycles"][metric], metric,
                                       r["median_ms"] / 1e3)
        r["speed_ratio_cumulative"] = speed_ratio(curves, r["vs_cycles"][metric], metric,
                                                  r["cumulative_median_ms"] / 1e3)
        r["speed_ratio_by_metric"] = {
            m: speed_ratio(curves, r["vs_cycles"][m], m, r["median_ms"] / 1e3)
            for m in METRICS}


def ratio_words(ratio: dict[str, Any]) -> str:
    """``vs <curve> Cycles; plain X, denoised Y`` for a :func:`speed_ratio` result."""
    each = ", ".join(f"{n} {r['text']}x" for n, r in ratio.get("by_curve", {}).items())
    return f"vs {ratio.get('curve') or 'no'} Cycles; {each}"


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
                   f"{r['vs_cycles'][report['metric']]:.4g}; {ratio_words(r['speed_ratio'])})")
    return out
