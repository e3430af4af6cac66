"""One bake of the bench and the session over its cache: what the sweep varies."""

from __future__ import annotations

import inspect
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from ..common import CommandError
from .progress import Progress

if TYPE_CHECKING:  # numpy is imported where it is used: building the CLI parser stays light
    import numpy as np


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
    shadow_sampling: str = "adaptive"  # --shadow-sampling: compiler.bake.shadow_sampling


def dir_bytes(path: Path) -> int:
    """Bytes of every file under ``path``."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def session_kwargs(run: BakeRun) -> dict[str, Any]:
    """The :class:`lightspeed.runtime.session.Session` keywords of a run."""
    kw: dict[str, Any] = {"light_samples": run.light_samples,
                          "shadow_device": run.shadow_device,
                          "adaptive_shadows": run.shadow_sampling == "adaptive"}
    if run.shadow_mode is not None:
        kw["shadow_mode"] = run.shadow_mode
    return kw


def shadow_modes_supported() -> bool:
    """Whether this runtime's Session takes ``shadow_mode`` (shadow maps)."""
    from lightspeed.runtime.session import Session

    return "shadow_mode" in inspect.signature(Session).parameters


def bake_run(snap: Any, run: BakeRun, res: tuple[int, int] | None, ctx: Any, cache: Path,
             progress: Progress) -> tuple[Any, dict[str, Any]]:
    """Bake ``snap`` with ``run``'s settings into ``cache``; ``(result, info)`` with the
    bake and write times, cache bytes, sample counts, diagnostics and what the scene pays
    for."""
    from lightspeed.compiler.bake.baker import BakeError, BakeOptions, OptionError, bake
    from lightspeed.compiler.bake.cache_io import write_bake
    from lightspeed.compiler.bake.needs import scene_report

    from .edits import scattering_scale_inputs

    try:
        opts = BakeOptions(spp=run.spp, shading_rate=run.shading_rate, resolution=res,
                           half_channels=run.half, dynamic=scattering_scale_inputs(snap))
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


def open_session(cache: Path, backend: str, ctx: Any, run: BakeRun) -> Any:
    """A session over ``cache`` with ``run``'s inputs (a clear error when it cannot)."""
    from lightspeed.runtime.session import Session, SessionError

    from lightspeed.compiler.bake.cache import CacheError

    try:
        return Session(str(cache), backend=backend, ctx=ctx if backend == "gl" else None,
                       **session_kwargs(run))
    except (CacheError, SessionError) as exc:
        raise CommandError(f"{cache}: cannot open a session: {exc}") from exc


def first_render(session: Any, levels: list[int]) -> float:
    """Seconds to render every level once (the first render traces every light's
    shadows)."""
    t0 = time.perf_counter()
    for lv in levels:
        session.render(lv)
    return time.perf_counter() - t0


def reference_fn(result: Any, session: Any, ctx: Any) -> Callable[[], np.ndarray]:
    """The in-house reference of the session's current state (``demo_reference``: one
    ``compiler.reference.render_reference`` call), on the session's shadow device."""
    from ..demo import demo_reference

    return lambda: demo_reference(result, session, ctx, "auto")
