"""A light shape's shadow visibility, level by level, and the light samples each level
uses (the session's shadow state; ``runtime.session`` drives it).

A coarse level traces only the shading samples its prefix reads, over the first
:func:`coarse_shadow_samples` light samples, and a moved light is shaded there with at
most :data:`COARSE_SHADING_SAMPLES`; the full level traces by the adaptive rule
(``compiler.bake.shadow_sampling``), reusing a coarse level's trace of the same first
samples.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake.ifb import LEVELS
from lightspeed.compiler.scene import Light


def coarse_shadow_samples(level: int, samples: int) -> int:
    """Light samples a coarse level traces: a quarter per level below the full one.

    Sample ``j``'s numbers do not depend on the count (``fract(0.5 + j R2)``), so the
    first ``k`` samples are a progressive subset of the light's shape and the final level
    converges to the reference (paper 5.2: shadows may be coarser at the first level).
    """
    if level >= LEVELS - 1:
        return samples
    return max(1, samples >> (2 * (LEVELS - 1 - level)))


#: Light samples a moved or reshaped light is shaded with at a coarse level (at most):
#: its 4x4 level's shading then costs a quarter of a 16-sample area light's, and a
#: coarse block already averages over many shading samples.
COARSE_SHADING_SAMPLES = 4


def coarse_shading_samples(level: int, samples: int) -> int:
    """Light samples the unfrozen light is shaded with at ``level`` before its full
    visibility exists: at least the traced ones (:func:`coarse_shadow_samples`), at most
    :data:`COARSE_SHADING_SAMPLES` more; every sample at the full level."""
    if level >= LEVELS - 1:
        return samples
    return min(samples, max(coarse_shadow_samples(level, samples), COARSE_SHADING_SAMPLES))


class LevelVisibility:
    """One light shape's shadow visibility, traced level by level as it is needed.

    A coarse level traces only the samples its prefix uses, and only the first
    :func:`coarse_shadow_samples` light samples (the other columns get their mean): a
    moved light shows its 4x4 level without waiting for every shadow ray.  The full
    level traces every ray once and then serves every level.  Arrays are never changed
    after they are handed out (the GL backend keeps GPU copies keyed by array).
    """

    def __init__(self, light: Light, instance: nb.LightInstance,
                 receive: np.ndarray | None) -> None:
        self.light = light
        self.instance = instance
        self.receive = receive
        self.full: np.ndarray | None = None
        self.partial: dict[int, np.ndarray | None] = {}
        self.done_full = False

    def get(self, session: Any, level: int) -> np.ndarray | None:
        if self.done_full:
            return self.full
        if level >= LEVELS - 1:
            self.full = session._trace_full(self)
            self.done_full = True
            self.partial.clear()
            return self.full
        if level not in self.partial:
            self.partial[level] = session._trace_prefix(self, level)
        return self.partial[level]
