"""The light cache (paper 5.3): the summed contribution of the lights not being edited.

One cache per refinement level, in shading-sample space (float32, as on the GPU), with
the table of parameters each light was cached with.  A level is valid for a light when
its cached parameters match the light's current ones; otherwise the light's old
contribution is subtracted and the new one added (unfreezing subtracts, freezing adds).

fp32 subtract/add round-off accumulates.  Each update adds at most
``u * (|cache| + |contribution|)`` of error per value (``u`` the unit round-off); the cache keeps that bound
(``drift_bound``) and re-bases -- re-sums every cached light from scratch -- before the
bound passes ``rebase_threshold`` relative to the cache's magnitude, so drift never
becomes visible (default: half the 1e-5 bar).  The sums are computed by callbacks, so the same class serves the
numpy and the GL backends.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Hashable

import numpy as np

EPS32 = float(np.finfo(np.float32).eps)
U32 = EPS32 / 2  # unit round-off: fl(a + b) = (a + b)(1 + d), |d| <= U32

# contribution(level, light name, key) -> (S, 3) float32 colours of that light in that
# configuration (zeros outside the level's prefix)
Contribution = Callable[[int, str, Hashable], np.ndarray]


@dataclass
class LevelCache:
    """The cache of one refinement level."""

    colors: np.ndarray | None = None  # (S, 3) float32
    keys: dict[str, Hashable] = field(default_factory=dict)  # light -> cached params key
    base: bool = False  # emission (light-independent) included
    drift: float = 0.0  # accumulated round-off bound, absolute
    updates: int = 0
    rebases: int = 0


class LightCache:
    """Per-level sums of frozen lights, updated by subtract/add, re-based on drift."""

    def __init__(self, levels: int, n: int, contribution: Contribution,
                 emission: Callable[[int], np.ndarray],
                 rebase_threshold: float = 5e-6) -> None:
        self.levels = [LevelCache() for _ in range(levels)]
        self.n = n
        self.contribution = contribution
        self.emission = emission
        self.rebase_threshold = rebase_threshold

    def drift_bound(self, level: int) -> float:
        """Relative bound of the accumulated round-off of ``level``."""
        lc = self.levels[level]
        if lc.colors is None:
            return 0.0
        scale = float(np.abs(lc.colors).max()) if lc.colors.size else 0.0
        return lc.drift / scale if scale > 0 else lc.drift

    def invalidate(self) -> None:
        """Drop every level (after an edit that changes every light's shading)."""
        for k in range(len(self.levels)):
            self.levels[k] = LevelCache(rebases=self.levels[k].rebases)

    def sync(self, level: int, wanted: dict[str, Hashable]) -> dict[str, int]:
        """Make ``level`` hold exactly the lights ``wanted`` (name -> params key).

        Returns counts of the work done: ``{"subtracted", "added", "rebased"}``.
        """
        lc = self.levels[level]
        done = {"subtracted": 0, "added": 0, "rebased": 0}
        if lc.colors is None:
            self._rebuild(level, wanted)
            done["added"] = len(wanted)
            return done
        stale = [n for n, k in lc.keys.items() if wanted.get(n, _MISSING) != k]
        fresh = [n for n, k in wanted.items() if lc.keys.get(n, _MISSING) != k]
        if len(stale) + len(fresh) >= max(len(wanted), 1):
            # Cheaper (and exact) to sum again than to patch most of the lights.
            self._rebuild(level, wanted)
            done["added"] = len(wanted)
            return done
        for name in stale:
            old = self.contribution(level, name, lc.keys.pop(name))
            self._accumulate(lc, old, -1.0)
            done["subtracted"] += 1
        for name in fresh:
            new = self.contribution(level, name, wanted[name])
            self._accumulate(lc, new, 1.0)
            lc.keys[name] = wanted[name]
            done["added"] += 1
        # Drift only grows with an update (and the bound's max is a pass over the cache).
        if (stale or fresh) and self.drift_bound(level) > self.rebase_threshold:
            self._rebuild(level, wanted)
            lc = self.levels[level]
            lc.rebases += 1
            done["rebased"] = 1
        return done

    def patch(self, level: int, ranges: list[tuple[int, int]], values: np.ndarray) -> None:
        """Replace the sample ranges ``(start, count)`` of ``level`` with ``values``
        (freshly summed over the lights the level holds, e.g. after a material edit).

        Exact sums replace drifted ones, so the drift bound stays valid.
        """
        lc = self.levels[level]
        if lc.colors is None:
            return
        colors = lc.colors.copy()  # arrays handed out are never changed in place
        vals = np.asarray(values, dtype=np.float32)
        for a, n in ranges:
            colors[a:a + n] = vals[a:a + n]
        lc.colors = colors
        lc.updates += 1

    def colors(self, level: int) -> np.ndarray:
        """The cached sum of ``level`` (call :meth:`sync` first)."""
        lc = self.levels[level]
        if lc.colors is None:
            raise RuntimeError(f"light cache level {level} is empty; sync it first")
        return lc.colors

    def _accumulate(self, lc: LevelCache, c: np.ndarray, sign: float) -> None:
        c = np.asarray(c, dtype=np.float32)
        # Round-off bound of this update: |cache| + |c| per value, largest value.
        lc.drift += U32 * (float(np.abs(lc.colors).max(initial=0.0))
                           + float(np.abs(c).max(initial=0.0)))
        lc.colors = (lc.colors + np.float32(sign) * c).astype(np.float32)
        lc.updates += 1

    def _rebuild(self, level: int, wanted: dict[str, Hashable]) -> None:
        rebases = self.levels[level].rebases
        acc = np.asarray(self.emission(level), dtype=np.float64).copy()
        for name, key in wanted.items():
            acc += self.contribution(level, name, key)
        self.levels[level] = LevelCache(colors=acc.astype(np.float32), keys=dict(wanted),
                                        base=True, drift=U32 * float(np.abs(acc).max(
                                            initial=0.0)), rebases=rebases)


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


_MISSING = _Missing()
