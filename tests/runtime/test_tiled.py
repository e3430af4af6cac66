"""Tile streaming (paper 5.1): a cache over its memory budget relights unit by unit
through one arena buffer, equal to the resident GL backend and to numpy."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from lightspeed.compiler.bake import shade as bshade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import load_bake, write_bake
from lightspeed.compiler.bake.ifb import LEVELS
from lightspeed.compiler.bake.tiles import Tile, resolve_tiled, tile_ifb
from lightspeed.compiler.imageio import write_image
from lightspeed.runtime import gl_backend
from lightspeed.runtime.gl_backend import GLBackend
from lightspeed.runtime.session import Session
from lightspeed.runtime.tiled import TiledGLBackend, aligned

from tests.support.synthetic import scene as _scene

RES = (96, 64)
BUDGET_MB = 0.3  # the 96x64 synthetic cache: 12 tiles of 24x24, one per full-level unit
DYNAMIC = "Box.Principled BSDF.Roughness"
TOL = 1e-5  # max_abs, as a fraction of the image max
LIGHT_RECORDS = 4096  # bytes: the light records of one shade call (two lights here)


def _released(obj) -> bool:
    return type(obj.mglo).__name__ == "InvalidObject"


class _Recording:
    """A moderngl context that remembers every buffer and program made through it, and
    the most buffer bytes alive at once (measured when each buffer is made)."""

    def __init__(self, ctx) -> None:
        self._ctx = ctx
        self.made: list = []
        self._buffers: list = []
        self.peak_bytes = 0

    def buffer(self, *args, **kwargs):
        obj = self._ctx.buffer(*args, **kwargs)
        self.made.append(obj)
        self._buffers = [b for b in self._buffers if not _released(b)] + [obj]
        self.peak_bytes = max(self.peak_bytes, sum(b.size for b in self._buffers))
        return obj

    def compute_shader(self, *args, **kwargs):
        obj = self._ctx.compute_shader(*args, **kwargs)
        self.made.append(obj)
        return obj

    def __getattr__(self, name: str):
        return getattr(self._ctx, name)

    def live(self) -> int:
        """GL objects made here and not released."""
        return sum(not _released(o) for o in self.made)


@pytest.fixture(scope="module")
def cache(tmp_path_factory, gl_ctx):
    """The tiled cache (path, loaded bake) and the same bake written untiled (path)."""
    root = tmp_path_factory.mktemp("tiled")
    result = bake(_scene(), BakeOptions(spp=4, resolution=RES, memory_budget_mb=BUDGET_MB,
                                        dynamic=(DYNAMIC,)), ctx=gl_ctx)
    write_bake(result, str(root / "tiled"))
    whole = Tile(0, 0, result.width, result.height, np.arange(len(result.sample_triangle)),
                 result.ifb.entries)
    write_bake(dataclasses.replace(result, tiles=[whole]), str(root / "untiled"))
    return str(root / "tiled"), load_bake(str(root / "tiled")), str(root / "untiled")


@pytest.fixture(scope="module")
def transparent(gl_ctx):
    sc = _scene(alpha=0.5)
    sc.render.film_transparent = True
    return bake(sc, BakeOptions(spp=4, resolution=RES, memory_budget_mb=BUDGET_MB), ctx=gl_ctx)


def _check(new: np.ndarray, ref: np.ndarray, what: str, where: Path, tol: float = TOL) -> None:
    """max_abs(new - ref) <= tol x max|ref|; writes new/reference/diff EXRs otherwise."""
    err = float(np.abs(new.astype(np.float64) - ref).max())
    bound = tol * max(float(np.abs(ref).max()), 1e-12)
    if not err <= bound:
        where.mkdir(parents=True, exist_ok=True)
        write_image(str(where / f"{what}_new.exr"), new.astype(np.float32))
        write_image(str(where / f"{what}_reference.exr"), ref.astype(np.float32))
        write_image(str(where / f"{what}_diff.exr"),
                    np.abs(new.astype(np.float64) - ref).astype(np.float32))
    assert err <= bound, f"{what}: max_abs {err:.3g} > {bound:.3g} (images in {where})"


def _gather_bytes(sub, samples: int) -> int:
    """Arena bytes a unit of the full level needs, counted from its IFB (the bound)."""
    p = sub.width * sub.height
    return (aligned((p + 1) * 4) + aligned(max(sub.entries * 4, 4))
            + aligned(max(sub.weight.nbytes, 4)) + aligned(max(sub.background.nbytes, 4))
            + aligned(max(samples * 12, 4)) + aligned(p * 16))


def _bound(result) -> int:
    """The stated bound on streamed GPU bytes: the budget, or the largest tile's gather
    data where a tile at the planner's minimum size exceeds it."""
    return max(int(BUDGET_MB * 2 ** 20),
               max(_gather_bytes(tile_ifb(result.ifb, t), len(t.samples))
                   for t in result.tiles))


def test_the_cache_streams_in_units_that_fit_the_budget(cache, gl_ctx) -> None:
    result = cache[1]
    assert len(result.tiles) > 1
    tb = TiledGLBackend(result, gl_ctx)
    try:
        assert tb.budget == int(BUDGET_MB * 2 ** 20) and tb.capacity <= _bound(result)
        # The full level streams tile by tile; the coarse ones fit in one unit.
        assert [(u.x0, u.y0, u.x1, u.y1) for u in tb.units[3]] == \
            [(t.x0, t.y0, t.x1, t.y1) for t in result.tiles]
        assert [len(tb.units[k]) for k in range(3)] == [1, 1, 1]
        for units in tb.units:  # each partition covers every pixel exactly once
            cover = np.zeros((result.height, result.width), int)
            for u in units:
                cover[u.y0:u.y1, u.x0:u.x1] += 1
                assert u.nbytes <= tb.capacity
            assert (cover == 1).all()
    finally:
        tb.release()


def _bands(result) -> list[Tile]:
    """The rows of tiles as tiles spanning the width (samples: the union of the row's)."""
    rows: dict[tuple[int, int], list[Tile]] = {}
    for t in result.tiles:
        rows.setdefault((t.y0, t.y1), []).append(t)
    return [Tile(0, y0, result.width, y1, np.unique(np.concatenate([t.samples for t in ts])),
                 sum(t.entries for t in ts)) for (y0, y1), ts in sorted(rows.items())]


def _band_budget(result) -> int:
    """A budget the full level's bands fit in (counted with their tiles' sample lists,
    as the backend bounds them), and the whole image does not."""
    rows: dict[tuple[int, int], int] = {}
    for t in result.tiles:
        rows[(t.y0, t.y1)] = rows.get((t.y0, t.y1), 0) + len(t.samples)
    return max(_gather_bytes(tile_ifb(result.ifb, b), rows[(b.y0, b.y1)])
               for b in _bands(result))


@pytest.mark.parametrize("budget", ["baked", "16KiB", "bands", "1GiB"])
@pytest.mark.parametrize("which", ["opaque", "transparent"])
def test_shade_and_gather_equal_the_resident_backend_and_numpy(cache, transparent, gl_ctx,
                                                              budget, which,
                                                              tmp_path) -> None:
    result = cache[1] if which == "opaque" else transparent
    assert len(result.tiles) > 1
    nbytes = {"baked": None, "16KiB": 16 << 10, "1GiB": 1 << 30,
              "bands": _band_budget(result)}[budget]
    gb = GLBackend(result, gl_ctx)
    tb = TiledGLBackend(result, gl_ctx, budget_bytes=nbytes)
    try:
        if budget == "1GiB":
            assert all(len(u) == 1 for u in tb.units)
        if budget == "16KiB":  # smaller than a tile: tiles at every level, many chunks
            assert all(len(u) == len(result.tiles) for u in tb.units)
        if budget == "bands":
            assert [(u.x0, u.y0, u.x1, u.y1) for u in tb.units[3]] == \
                [(b.x0, b.y0, b.x1, b.y1) for b in _bands(result)]
        rng = np.random.default_rng(7)
        # A world too (it reads the rows' light normals, streamed with the chunks).
        lights = bshade.scene_lights(result.scene, 4, (0.2, 0.3, 0.4), 16)
        assert lights[-1].name == bshade.WORLD_LIGHT
        gb.light_normals = tb.light_normals = bshade.light_normals(result)
        vis = [rng.random((tb.n, li.samples)).astype(np.float32) for li in lights]
        vis[0] = None  # a light without shadows beside shadowed ones
        params = {DYNAMIC: 0.8} if which == "opaque" else {}
        transparent_film = result.scene.render.film_transparent
        for level in range(LEVELS):
            for lt, vv in ((lights, vis), (lights[:1], vis[:1]), ([], [])):
                a = tb.shade(level, lt, vv, params, emission=True)
                b = gb.shade(level, lt, vv, params, emission=True)
                assert np.array_equal(a, b), f"level {level}: shading differs"
            a = tb.shade(level, lights, vis, params, True, materials={0})
            assert np.array_equal(a, gb.shade(level, lights, vis, params, True, materials={0}))
            colors = rng.random((tb.n, 3)).astype(np.float32)
            img = tb.gather(colors, level, result.background, transparent_film)
            # The same shaders over the same entries in the same order: bit-equal.
            assert np.array_equal(img, gb.gather(colors, level, result.background,
                                                 transparent_film)), f"level {level}"
            c64 = colors.astype(np.float64)
            _check(img[..., :3], resolve_tiled(result.ifb, result.tiles, c64,
                                               np.asarray(result.background), level),
                   f"{which}_resolve_tiled_level{level}", tmp_path)
            _check(img, bshade.gather(result, c64, level), f"{which}_gather_level{level}",
                   tmp_path)
    finally:
        tb.release()
        gb.release()


def _edits(sessions: list[Session]):
    """The edit sequence, as (name, edit) pairs applied to every session."""
    yield "initial", lambda s: None
    yield "key_color", lambda s: s.set_light("Key", energy=350.0, color=(1.0, 0.7, 0.5))
    yield "key_move", lambda s: s.set_light("Key", location=(-0.8, -1.2, 2.5))
    yield "sun", lambda s: s.set_light("Sun", energy=3.5)
    yield "material", lambda s: s.set_material_input(DYNAMIC, 0.75)
    yield "key_again", lambda s: s.set_light("Key", energy=120.0)


def _tiled_session(path: str, ctx, monkeypatch) -> Session:
    """A session over the tiled backend (what the session's switch will pick)."""
    monkeypatch.setattr(gl_backend, "GLBackend",
                        lambda bake, ctx=None: TiledGLBackend(bake, ctx))
    try:
        return Session(path, backend="gl", ctx=ctx, light_samples=4)
    finally:
        monkeypatch.undo()


def test_sessions_equal_untiled_and_numpy_deterministic_and_bounded(cache, gl_ctx,
                                                                   monkeypatch,
                                                                   tmp_path) -> None:
    path, result, untiled_path = cache
    rec = _Recording(gl_ctx)
    tiled = _tiled_session(path, rec, monkeypatch)
    again = _tiled_session(path, gl_ctx, monkeypatch)
    untiled = Session(untiled_path, backend="gl", ctx=gl_ctx, light_samples=4)
    ref = Session(untiled_path, backend="numpy", light_samples=4)
    sessions = [tiled, again, untiled, ref]
    try:
        assert isinstance(tiled._gl, TiledGLBackend) and isinstance(untiled._gl, GLBackend)
        for name, edit in _edits(sessions):
            for s in sessions:
                edit(s)
            for level in range(LEVELS):  # coarse first, as refine() does
                img = tiled.render(level).image
                assert np.array_equal(img, again.render(level).image), \
                    f"{name} level {level}: two tiled runs differ"
                _check(img, untiled.render(level).image, f"{name}_untiled_level{level}",
                       tmp_path)
                _check(img, ref.render(level).image.astype(np.float64),
                       f"{name}_numpy_level{level}", tmp_path)
        assert tiled.stats["shadow_passes"] >= 3  # Key traced again after its move
        gb = tiled._gl.gpu_bytes()
        bound = _bound(result) + LIGHT_RECORDS
        assert 0 < gb["peak"] <= bound
        # Measured on the context, shadow geometry aside (the scene's, not the cache's).
        assert 0 < rec.peak_bytes - gb["shadow_bvh"] - 4 <= bound
        assert rec.peak_bytes < untiled._gl.gpu_bytes()["total"]  # streaming holds less
    finally:
        for s in sessions:
            s.release()
    assert rec.made and rec.live() == 0, f"{rec.live()} GL objects not released"


def test_a_damaged_tile_plan_is_refused_by_name(cache, gl_ctx) -> None:
    import copy

    from lightspeed.compiler.bake.cache import CacheError

    result = cache[1]
    t0 = result.tiles[0]
    bad = copy.copy(result)
    bad.tiles = [Tile(t0.x0, t0.y0, t0.x1, t0.y1, t0.samples, t0.entries)] + result.tiles
    with pytest.raises(CacheError, match=r"cover pixel \(0, 0\) 2 times.*bake again"):
        TiledGLBackend(bad, gl_ctx)
    bad.tiles = [Tile(t0.x0, t0.y0, t0.x1, t0.y1, t0.samples[1:], t0.entries)] + \
        result.tiles[1:]
    with pytest.raises(CacheError, match=r"tile \[0, 24\) x \[0, 24\).*lacks"):
        TiledGLBackend(bad, gl_ctx)
