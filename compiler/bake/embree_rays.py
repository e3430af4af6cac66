"""Shadow rays on the CPU through Embree (Intel's kernels, the ones Cycles uses on CPUs).

:class:`EmbreeRays` answers the same two questions as the numpy BVH of
:mod:`lightspeed.compiler.bake.bvh`, over the same shadow geometry (in BVH order, so a
triangle index means the same thing to both):

* :meth:`EmbreeRays.occluded`: does a ray hit any caster with ``0 < t < tmax``;
* :meth:`EmbreeRays.transmittance`: the fraction of light passing along a ray: 0 behind
  an opaque caster, else the product of the transparency at every transparent hit
  (Cycles' transparent shadows). Opaque casters are one Embree scene queried with
  ``OCCLUDED``; transparent ones another, walked hit by hit with ``INTERSECT`` queries
  from just past the last hit (not cut off at a fixed depth).

Shadow linking (a light whose blockers are a subset of the casters) gets a scene of its
own per distinct blocker set, built once and kept. Rays are split across a thread pool
sized to the cores (Embree releases the GIL in a query; queries on a committed scene are
thread-safe). Embree's ``tnear`` is 0 here: the rays come with their origins lifted off
the surface and moved along themselves already (:func:`lightspeed.compiler.bake.shade.
shadow_rays`), exactly as every other tracer gets them.

Embree (``embreex``) is optional: :func:`embree_available` says whether it can be used,
and callers fall back to the numpy BVH with :data:`EMBREE_MISSING_NOTE`.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

import numpy as np

from .bvh import ShadowGeometry

#: Rays per query below which splitting across threads costs more than it saves.
MIN_RAYS_PER_THREAD = 16384
#: Transparent layers walked per ray before the rest of the segment counts as clear; a
#: guard against degenerate stacks of coincident faces, far above any real scene.
MAX_TRANSPARENT_HITS = 256
EMBREE_MISSING_NOTE = ("the embreex package is not installed: shadow rays on the CPU use "
                       "the numpy BVH (much slower); pip install embreex")

TransparencyFn = Callable[[np.ndarray, np.ndarray], np.ndarray]

_embree: Any = None
_embree_error: str | None = None


def _load() -> Any:
    """The embreex modules (cached), or None when they cannot be imported."""
    global _embree, _embree_error
    if _embree is None and _embree_error is None:
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            _embree = (rtcore_scene, TriangleMesh)
        except Exception as exc:  # noqa: BLE001 - any import failure means "no Embree"
            _embree_error = f"{type(exc).__name__}: {exc}"
    return _embree


def embree_available() -> bool:
    """Whether Embree can trace rays here (the ``embreex`` package imports)."""
    return _load() is not None


def default_threads() -> int:
    """Threads for ray queries: the cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class _Scene:
    """One committed Embree scene over a subset of the triangles, with its id map."""

    def __init__(self, geometry: ShadowGeometry, select: np.ndarray) -> None:
        rtcs, TriangleMesh = _load()
        self.triangles = np.nonzero(select)[0].astype(np.int64)  # primID -> triangle
        self.scene = None
        if len(self.triangles) == 0:
            return
        v0 = geometry.v0[self.triangles].astype(np.float32)
        # The vertices as the numpy tracer sees them (v0, v0 + e1, v0 + e2 in float32).
        verts = np.stack([v0, v0 + geometry.e1[self.triangles],
                          v0 + geometry.e2[self.triangles]], axis=1)
        self.scene = rtcs.EmbreeScene()
        TriangleMesh(self.scene, np.ascontiguousarray(verts, dtype=np.float32))
        # Embree commits on the first query; do it here, once, before any thread asks.
        one = np.zeros((1, 3), np.float32)
        self.scene.run(one, np.array([[0, 0, 1]], np.float32),
                       dists=np.zeros(1, np.float32), query="OCCLUDED")

    def occluded(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """Any-hit per ray (bool)."""
        if self.scene is None or len(o) == 0:
            return np.zeros(len(o), dtype=bool)
        res = self.scene.run(o, d, dists=np.array(tmax, np.float32, copy=True),
                             query="OCCLUDED")
        return np.asarray(res) == 0

    def intersect(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Closest hit per ray: (triangle or -1, t, u, v)."""
        n = len(o)
        if self.scene is None or n == 0:
            return (np.full(n, -1, np.int64), np.zeros(n, np.float32),
                    np.zeros(n, np.float32), np.zeros(n, np.float32))
        res = self.scene.run(o, d, dists=np.array(tmax, np.float32, copy=True),
                             query="INTERSECT", output=1)
        prim = np.asarray(res["primID"])
        tri = np.where(prim >= 0, self.triangles[np.maximum(prim, 0)], -1)
        return tri, np.asarray(res["tfar"]), np.asarray(res["u"]), np.asarray(res["v"])


class EmbreeRays:
    """Embree scenes over one bake's shadow geometry (see the module docstring).

    ``geometry`` is the BVH-order geometry (``bvh.geometry``), so triangle indices, the
    ``transparent`` flags and the ``transparency`` callback mean what they mean to the
    numpy tracer. Call :meth:`release` when done (it stops the thread pool).
    """

    def __init__(self, geometry: ShadowGeometry, threads: int | None = None) -> None:
        if _load() is None:
            raise RuntimeError(f"Embree is not available ({_embree_error}); "
                               f"{EMBREE_MISSING_NOTE}")
        self.geometry = geometry
        self.threads = max(1, int(threads or default_threads()))
        self._scenes: dict[tuple[bytes, bytes, bool], _Scene] = {}
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None
        self.stats = {"rays": 0, "scenes": 0, "transparent_hits": 0}

    # ------------------------------------------------------------------ scenes

    def _scene(self, blocker_mask: np.ndarray | None, transparent: np.ndarray | None,
               see_through: bool) -> _Scene:
        """The scene of the casters ``blocker_mask`` allows that are (or are not, by
        ``see_through``) transparent; built on first use and kept."""
        key = (b"" if blocker_mask is None else np.asarray(blocker_mask, bool).tobytes(),
               b"" if transparent is None else np.asarray(transparent, bool).tobytes(),
               see_through)
        with self._lock:
            sc = self._scenes.get(key)
            if sc is None:
                g = self.geometry
                select = np.ones(g.triangle_count, dtype=bool)
                if blocker_mask is not None:
                    select &= np.asarray(blocker_mask, bool)[g.object_id]
                if transparent is not None:
                    t = np.asarray(transparent, bool)
                    select &= t if see_through else ~t
                elif see_through:
                    select[:] = False
                sc = self._scenes[key] = _Scene(g, select)
                self.stats["scenes"] += 1
        return sc

    # ------------------------------------------------------------------ threads

    def _map(self, fn: Callable[[slice], Any], n: int) -> list[Any]:
        """``fn`` over contiguous slices of ``n`` rays, on the pool when it pays."""
        parts = min(self.threads, max(1, n // MIN_RAYS_PER_THREAD))
        if parts <= 1:
            return [fn(slice(0, n))]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="embree")
        edges = np.linspace(0, n, parts + 1).astype(np.int64)
        return list(self._pool.map(fn, [slice(int(a), int(b))
                                        for a, b in zip(edges[:-1], edges[1:])]))

    # ------------------------------------------------------------------ queries

    def occluded(self, origin: np.ndarray, direction: np.ndarray, tmax: Any,
                 blocker_mask: np.ndarray | None = None) -> np.ndarray:
        """Whether each ray hits a caster with ``0 < t < tmax`` (any hit).

        ``blocker_mask``: bool per object id, the objects that may block (one light's
        shadow linking); None: every caster.
        """
        o, d, tm = _rays(origin, direction, tmax)
        self.stats["rays"] += len(o)
        sc = self._scene(blocker_mask, None, False)
        return np.concatenate(self._map(lambda s: sc.occluded(o[s], d[s], tm[s]), len(o))
                              or [np.zeros(0, bool)])

    def transmittance(self, origin: np.ndarray, direction: np.ndarray, tmax: Any,
                      blocker_mask: np.ndarray | None = None,
                      transparent: np.ndarray | None = None,
                      transparency: TransparencyFn | None = None) -> np.ndarray:
        """Fraction of light passing along each ray (0: blocked, 1: clear).

        ``transparent`` marks triangles whose material lets light through and
        ``transparency(triangles, bary)`` gives their transparency at the hits; any
        other hit blocks. Without them this is ``1 - occluded``.
        """
        o, d, tm = _rays(origin, direction, tmax)
        n = len(o)
        self.stats["rays"] += n
        if transparent is None or transparency is None or not np.any(transparent):
            opaque = self._scene(blocker_mask, None, False)
            blocked = np.concatenate(self._map(
                lambda s: opaque.occluded(o[s], d[s], tm[s]), n) or [np.zeros(0, bool)])
            return (~blocked).astype(np.float64)
        opaque = self._scene(blocker_mask, transparent, False)
        glass = self._scene(blocker_mask, transparent, True)
        blocked = np.concatenate(self._map(
            lambda s: opaque.occluded(o[s], d[s], tm[s]), n) or [np.zeros(0, bool)])
        out = (~blocked).astype(np.float64)
        live = np.nonzero(~blocked)[0]
        rays, tris, uvs = self._walk(glass, o[live], d[live], tm[live])
        if len(rays):
            rays = live[rays]
            self.stats["transparent_hits"] += len(rays)
            t = np.clip(np.asarray(transparency(tris, uvs), dtype=np.float64), 0.0, 1.0)
            acc = np.bincount(rays, weights=np.log(np.maximum(t, 1e-30)), minlength=n)
            out *= np.exp(acc)
            out[rays[t <= 0.0]] = 0.0
        return out

    def _walk(self, glass: _Scene, o: np.ndarray, d: np.ndarray, tmax: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every transparent hit along each segment: (ray, triangle, (u, v)) arrays.

        Each round asks for the closest hit, then restarts just past it (Embree's tnear
        is 0, so the origin moves, by the same float32-proportional lift the shadow-ray
        origins get) with the remaining distance.
        """
        rays_out, tris_out, uv_out = [], [], []
        idx = np.arange(len(o))
        o, tmax = o.copy(), tmax.copy()
        for _ in range(MAX_TRANSPARENT_HITS):
            if len(idx) == 0:
                break
            parts = self._map(lambda s: glass.intersect(o[s], d[s], tmax[s]), len(idx))
            tri = np.concatenate([p[0] for p in parts])
            th = np.concatenate([p[1] for p in parts])
            u = np.concatenate([p[2] for p in parts])
            v = np.concatenate([p[3] for p in parts])
            hit = tri >= 0
            if not hit.any():
                break
            rays_out.append(idx[hit])
            tris_out.append(tri[hit])
            uv_out.append(np.stack([u[hit], v[hit]], axis=1))
            p = o[hit] + d[hit] * th[hit, None]
            lift = np.maximum(1e-5, 1e-6 * np.abs(p).max(axis=1)).astype(np.float32)
            o = (p + d[hit] * lift[:, None]).astype(np.float32)
            tmax = (tmax[hit] - th[hit] - lift).astype(np.float32)
            d = d[hit]
            idx = idx[hit]
            keep = tmax > 0
            o, d, tmax, idx = o[keep], d[keep], tmax[keep], idx[keep]
        if not rays_out:
            return (np.zeros(0, np.int64), np.zeros(0, np.int64),
                    np.zeros((0, 2), np.float32))
        return (np.concatenate(rays_out), np.concatenate(tris_out),
                np.concatenate(uv_out))

    def release(self) -> None:
        """Stop the thread pool and drop the scenes."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._scenes.clear()


def _rays(origin: np.ndarray, direction: np.ndarray, tmax: Any
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contiguous float32 rays; a scalar ``tmax`` broadcasts; NaN/negative tmax: no ray."""
    o = np.ascontiguousarray(origin, dtype=np.float32).reshape(-1, 3)
    d = np.ascontiguousarray(direction, dtype=np.float32).reshape(-1, 3)
    tm = np.broadcast_to(np.asarray(tmax, np.float32), (len(o),))
    tm = np.where(np.isfinite(tm) | (tm > 0), np.maximum(tm, 0.0), 0.0)
    return o, d, np.ascontiguousarray(tm, dtype=np.float32)
