"""A relighting session over a bake cache: edits in, refinement levels out.

``Session(cache_dir, backend="gl"|"numpy")`` loads a cache and relights it.  Edits
(``set_light``, ``add_light``, ``remove_light``, ``set_material_input``) only record
what changed; :meth:`Session.render` then runs exactly what the edit invalidated, level
by level:

* a light whose position or shape changed gets new visibility (shadow rays through the
  bake's BVH); one whose colour or energy changed keeps it;
* the last light edited is *unfrozen*: it is shaded every frame, while the light cache
  (``light_cache.LightCache``) holds the sum of all the others per level and is patched
  (subtract old, add new) only when one of them changes;
* a material-input edit reshades that material with every light;
* the gather through the indirect framebuffer makes the image of the level.

Edits the cache cannot serve (geometry, camera, a non-editable material input) raise
:class:`NeedsRebake` rather than show something wrong.  The numpy backend is the
definition; the GL backend (compute shaders through moderngl) must equal it.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake import shade as bshade
from lightspeed.compiler.bake.cache_io import load_bake
from lightspeed.compiler.bake.ifb import LEVELS
from lightspeed.compiler.lights import light_instance
from lightspeed.compiler.scene import AREA_SHAPES, LIGHT_TYPES, Light

from .light_cache import LightCache

#: Light properties an edit may set, in Blender's names and units.
LIGHT_PROPS = ("color", "energy", "exposure", "location", "rotation", "matrix_world",
               "radius", "spot_size", "spot_blend", "size", "size_y", "shape", "angle",
               "cast_shadow", "use_soft_falloff", "diffuse_factor", "specular_factor",
               "normalize")
#: Properties that move or reshape a light (its shadows must be traced again).
SHAPE_PROPS = ("location", "rotation", "matrix_world", "radius", "size", "size_y", "shape",
               "angle", "use_soft_falloff", "cast_shadow")


class NeedsRebake(RuntimeError):
    """The edit changes something the cache was baked for; bake again to see it."""


class SessionError(ValueError):
    """A bad edit (unknown light, property or value); the message says which."""


@dataclass
class RenderResult:
    """One refinement level: RGBA float32 image (row 0 at the top) and timings (s)."""

    image: np.ndarray
    level: int
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class _LightState:
    light: Light
    instance: nb.LightInstance
    version: int = 0  # bumps on every edit
    shape_version: int = 0  # bumps when the light moves or changes shape


def _euler_to_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = (math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry),
                              math.cos(rz), math.sin(rz))
    rxm = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rym = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rzm = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rzm @ rym @ rxm  # Blender's XYZ Euler


def _as_vec(value: Any, n: int, what: str) -> tuple[float, ...]:
    v = tuple(float(x) for x in (value if isinstance(value, (list, tuple, np.ndarray))
                                 else str(value).split(",")))
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise SessionError(f"{what}: expected {n} finite numbers, got {value!r}")
    return v


def _as_float(value: Any, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise SessionError(f"{what}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise SessionError(f"{what}: {v} is not finite")
    return v


def apply_light_props(light: Light, props: dict[str, Any]) -> bool:
    """Set Blender light properties on a snapshot light; returns whether it moved/reshaped."""
    moved = False
    for key, value in props.items():
        what = f"light '{light.name}'.{key}"
        if key not in LIGHT_PROPS:
            raise SessionError(f"{what}: unknown light property (known: "
                               f"{', '.join(LIGHT_PROPS)})")
        if key == "color":
            light.color = _as_vec(value, 3, what)
        elif key == "location":
            m = np.array(light.matrix_world, dtype=np.float64)
            m[:3, 3] = _as_vec(value, 3, what)
            light.matrix_world = m
        elif key == "rotation":
            m = np.array(light.matrix_world, dtype=np.float64)
            scale = np.linalg.norm(m[:3, :3], axis=0)
            m[:3, :3] = _euler_to_matrix(*_as_vec(value, 3, what)) * scale
            light.matrix_world = m
        elif key == "matrix_world":
            m = np.asarray(value, dtype=np.float64).reshape(4, 4)
            if not np.all(np.isfinite(m)):
                raise SessionError(f"{what}: not finite")
            light.matrix_world = m
        elif key == "shape":
            if value not in AREA_SHAPES:
                raise SessionError(f"{what}: expected one of {AREA_SHAPES}")
            light.shape = str(value)
        elif key in ("cast_shadow", "use_soft_falloff", "normalize"):
            setattr(light, key, str(value).lower() in ("1", "true", "yes", "on")
                    if isinstance(value, str) else bool(value))
        else:
            v = _as_float(value, what)
            if key in ("energy", "radius", "size", "size_y", "angle", "spot_blend") and v < 0:
                raise SessionError(f"{what}: must not be negative")
            setattr(light, key, v)
        moved |= key in SHAPE_PROPS
    return moved


class _Visibility:
    """One light shape's shadow visibility, traced level by level as it is needed.

    A coarse level traces only the samples its prefix uses (a moved light shows its
    4x4 level without waiting for every shadow ray); the full level traces all samples
    once and then serves every level.  Arrays are never changed after they are handed
    out (the GL backend keeps GPU copies keyed by array).
    """

    def __init__(self, light: Light, instance: nb.LightInstance,
                 receive: np.ndarray | None) -> None:
        self.light = light
        self.instance = instance
        self.receive = receive
        self.full: np.ndarray | None = None
        self.partial: dict[int, np.ndarray | None] = {}
        self.done_full = False

    def get(self, session: "Session", level: int) -> np.ndarray | None:
        if self.done_full:
            return self.full
        if level >= LEVELS - 1:
            self.full = session._trace(self, None)
            self.done_full = True
            self.partial.clear()
            return self.full
        if level not in self.partial:
            idx = np.nonzero(session._prefix_mask[level])[0]
            self.partial[level] = session._trace(self, idx)
        return self.partial[level]


class Session:
    """Relights a bake cache; see the module docstring."""

    def __init__(self, cache_dir: str, backend: str = "gl", ctx: Any = None,
                 light_samples: int | None = None, world_samples: int = 16) -> None:
        if backend not in ("gl", "numpy"):
            raise SessionError(f"backend must be 'gl' or 'numpy', not {backend!r}")
        self.bake = load_bake(cache_dir)
        self.cache_dir = cache_dir
        self.light_samples = light_samples
        self.world_samples = world_samples
        self.scene = self.bake.scene
        self.n = len(self.bake.sample_triangle)
        self._lights: dict[str, _LightState] = {}
        for li in bshade.scene_lights(self.scene, light_samples, self.bake.background,
                                      world_samples):
            lt = self.scene.light(li.name) if li.name != bshade.WORLD_LIGHT else \
                Light(bshade.WORLD_LIGHT, type="SUN")
            self._lights[li.name] = _LightState(copy.deepcopy(lt), li)
        self._order: list[str] = list(self._lights)
        self.material_params: dict[str, Any] = {}
        self._editable = {p for m in self.bake.materials for p in m.dynamic_params}
        self._material_version = 0
        self.unfrozen: str | None = None
        self._points = bshade.shading_points(self.bake)
        self._shadow_ctx = None
        self._vis: dict[tuple[str, int], _Visibility] = {}
        # (light, key) -> the light instance and visibility that configuration had: the
        # light cache reshades old configurations to subtract them (paper 5.3).
        self._configs: dict[tuple[str, Any], tuple[nb.LightInstance, Any]] = {}
        self._prefix_mask = self._level_masks()
        self.backend = backend
        self._gl = None
        if backend == "gl":
            from .gl_backend import GLBackend

            self._gl = GLBackend(self.bake, ctx)
        self.light_cache = LightCache(LEVELS, self.n, self._contribution, self._emission)
        self.stats: dict[str, Any] = {"shadow_passes": 0, "shading_passes": 0,
                                      "cache_updates": 0, "rebases": 0}

    # ------------------------------------------------------------------ edits

    @property
    def lights(self) -> list[str]:
        """Names of the session's lights, in order."""
        return list(self._order)

    def light(self, name: str) -> Light:
        """A copy of a light's current state."""
        return copy.deepcopy(self._state(name).light)

    def _state(self, name: str) -> _LightState:
        try:
            return self._lights[name]
        except KeyError:
            raise SessionError(f"no light named '{name}' (lights: {', '.join(self._order)})"
                               ) from None

    def set_light(self, name: str, **props: Any) -> None:
        """Change light ``name`` (Blender property names: energy, color, location, ...)."""
        st = self._state(name)
        if name == bshade.WORLD_LIGHT:
            raise NeedsRebake("the world's colour is baked into the background; bake again")
        moved = apply_light_props(st.light, props)
        st.instance = self._instance_for(st.light, st.instance.samples)
        st.version += 1
        if moved:
            st.shape_version += 1
        self.unfrozen = name

    def add_light(self, light: Light) -> None:
        """Add a light of any type (its name must be new)."""
        if light.name in self._lights:
            raise SessionError(f"a light named '{light.name}' exists already")
        if light.type not in LIGHT_TYPES:
            raise SessionError(f"light '{light.name}': unknown type '{light.type}'")
        lt = copy.deepcopy(light)
        self._lights[lt.name] = _LightState(lt, self._instance_for(lt, None))
        self._order.append(lt.name)
        self.unfrozen = lt.name

    def remove_light(self, name: str) -> None:
        """Remove a light."""
        self._state(name)
        del self._lights[name]
        self._order.remove(name)
        if self.unfrozen == name:
            self.unfrozen = None

    def set_material_input(self, name: str, value: Any) -> None:
        """Change an editable material input ("Material.Node.Input")."""
        if name not in self._editable:
            raise NeedsRebake(f"'{name}' was not marked editable when the scene was baked "
                              f"(editable: {', '.join(sorted(self._editable)) or 'none'}); "
                              f"bake again with --dynamic \"{name}\"")
        self.material_params[name] = value
        self._material_version += 1
        self.light_cache.invalidate()
        self._configs.clear()

    def require_same(self, what: str) -> None:
        """Refuse an edit the cache cannot serve (geometry, camera...)."""
        raise NeedsRebake(f"{what} changed: the cache was baked for the old one; bake again")

    def _instance_for(self, light: Light, samples: int | None) -> nb.LightInstance:
        from lightspeed.compiler.frontends.blender_nodes import lower_light_tree

        li = light_instance(light, samples if samples is not None else self.light_samples)
        prog, extra, _ = lower_light_tree(self.scene, light)
        if extra or prog is not li.program:
            li = nb.LightInstance(prog, {**li.params, **extra}, li.samples, li.name)
        return li

    # ------------------------------------------------------------------ passes

    def _level_masks(self) -> list[np.ndarray]:
        masks = []
        for level in range(LEVELS):
            m = np.zeros(self.n, dtype=bool)
            for mb in self.bake.materials:
                k = mb.prefix[level] if level < LEVELS - 1 else mb.count
                m[mb.start:mb.start + k] = True
            masks.append(m)
        return masks

    def _visibility(self, name: str, level: int = LEVELS - 1) -> np.ndarray | None:
        """Visibility of a light's current shape, traced only as far as ``level`` needs."""
        st = self._lights[name]
        key = (name, st.shape_version)
        if key not in self._vis:
            recv = bshade.receiver_mask(self.scene, st.light, self.bake.instances,
                                        self.bake.sample_instance)
            self._vis[key] = _Visibility(copy.deepcopy(st.light), st.instance, recv)
        return self._vis[key].get(self, level)

    def _trace(self, vis: "_Visibility", idx: np.ndarray | None) -> np.ndarray | None:
        """Trace one light's shadow rays at the samples ``idx`` (None: all)."""
        light = vis.light
        if not light.cast_shadow and vis.receive is None:
            return None
        if self._shadow_ctx is None:
            self._shadow_ctx = bshade.shadow_context(self.scene, self.bake, world=True)
        t0 = time.perf_counter()
        pts = self._points if idx is None else {k: v[idx] for k, v in self._points.items()}
        recv = vis.receive if idx is None or vis.receive is None else vis.receive[idx]
        st = _LightState(light, vis.instance)
        if self._gl is not None and light.cast_shadow:
            part = self._gl.visibility(st, pts, self._shadow_ctx, recv, subset=idx is not None)
        else:
            part = bshade.light_visibility(self._shadow_ctx, self.scene, light, vis.instance,
                                           pts["P"].astype(np.float64),
                                           pts["Ng"].astype(np.float64), recv)
        self.stats["shadow_passes"] += 1
        self.stats["shadow_s"] = self.stats.get("shadow_s", 0.0) + time.perf_counter() - t0
        if idx is None or part is None:
            return part
        full = np.ones((self.n, vis.instance.samples), dtype=np.float32)
        full[idx] = part
        return full

    def _key(self, name: str) -> tuple:
        """The current configuration of a light (registered for later subtraction)."""
        st = self._lights[name]
        key = (st.version, st.shape_version, self._material_version)
        if (name, key) not in self._configs:
            self._visibility(name, 0)  # make sure the shape's record exists
            self._configs[(name, key)] = (st.instance, self._vis[(name, st.shape_version)])
        return key

    def _contribution(self, level: int, name: str, key: Any) -> np.ndarray:
        """Colours of one light configuration at one level (for the light cache)."""
        inst, vis = self._configs[(name, key)]
        return self._shade_with(level, [inst], [vis.get(self, level)])

    def _emission(self, level: int) -> np.ndarray:
        return self._shade_with(level, [], [], emission=True)

    def _prune(self) -> None:
        live = {(n, k) for lc in self.light_cache.levels for n, k in lc.keys.items()}
        if self.unfrozen is not None and self.unfrozen in self._lights:
            live.add((self.unfrozen, self._key(self.unfrozen)))
        for ck in [ck for ck in self._configs if ck not in live]:
            del self._configs[ck]
        current = {(n, st.shape_version) for n, st in self._lights.items()}
        for vk in [vk for vk in self._vis if vk not in current]:
            del self._vis[vk]

    def _shade(self, level: int, names: list[str], emission: bool = False) -> np.ndarray:
        return self._shade_with(level, [self._lights[n].instance for n in names],
                                [self._visibility(n, level) for n in names], emission)

    def _shade_with(self, level: int, lights: list[nb.LightInstance],
                    vis: list[np.ndarray | None], emission: bool = False) -> np.ndarray:
        self.stats["shading_passes"] += 1
        if self._gl is not None:
            return self._gl.shade(level, lights, vis, self.material_params, emission)
        out = np.zeros((self.n, 3), dtype=np.float32)
        for mb in self.bake.materials:
            k = mb.prefix[level] if level < LEVELS - 1 else mb.count
            if k == 0:
                continue
            chans = mb.layout.unpack(mb.channels[:k].astype(np.float32))
            env = nb.Env(n=k, channels=chans, params=self.material_params)
            v = [None if x is None else x[mb.start:mb.start + k] for x in vis]
            out[mb.start:mb.start + k] = nb.shade(mb.dynamic, env, lights, v,
                                                  include_emission=emission)
        return out

    # ------------------------------------------------------------------ render

    def render(self, level: int = LEVELS - 1) -> RenderResult:
        """The image at refinement ``level`` (0: 4x4 blocks ... 3: full) after the edits."""
        if not 0 <= level < LEVELS:
            raise SessionError(f"level must be 0..{LEVELS - 1}, not {level}")
        t0 = time.perf_counter()
        frozen = {n: self._key(n) for n in self._order if n != self.unfrozen}
        work = self.light_cache.sync(level, frozen)
        self.stats["cache_updates"] += work["subtracted"] + work["added"]
        self.stats["rebases"] += work["rebased"]
        t1 = time.perf_counter()
        colors = self.light_cache.colors(level)
        if self.unfrozen is not None:
            colors = colors + self._shade(level, [self.unfrozen])
        t2 = time.perf_counter()
        if self._gl is not None:
            img = self._gl.gather(colors, level, self.bake.background,
                                  self.scene.render.film_transparent)
        else:
            img = bshade.gather(self.bake, colors.astype(np.float64), level)
        t3 = time.perf_counter()
        self._prune()
        bad = ~np.isfinite(img)
        if bad.any():  # never show NaN/Inf: report it
            img = np.where(bad, 0.0, img).astype(np.float32)
            self.stats["nonfinite_pixels"] = int(bad.any(axis=2).sum())
        return RenderResult(img, level, {"cache_s": t1 - t0, "shade_s": t2 - t1,
                                         "gather_s": t3 - t2, "total_s": t3 - t0})

    def refine(self, levels: tuple[int, ...] = (0, 1, 2, 3)) -> Iterator[RenderResult]:
        """Render the levels in order; stop early by not asking for the next one."""
        for level in levels:
            yield self.render(level)

    def release(self) -> None:
        """Release GL resources (the session cannot render afterwards)."""
        if self._gl is not None:
            self._gl.release()
            self._gl = None
