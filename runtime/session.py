"""A relighting session over a bake cache: edits in, refinement levels out.

``Session(cache_dir, backend="auto"|"gl"|"numpy")`` loads a cache and relights it.  The
cache's computation graph (``runtime.graph``) is instantiated here; edits
(``set_light``, ``add_light``, ``remove_light``, ``set_material_input``) only record the
new values and mark the graph nodes they reach, and :meth:`Session.render` runs exactly
the stale nodes the level needs:

* ``shadow:<light>`` when the light moved or changed shape (a colour or energy edit does
  not reach it), traced level by level (a coarse level traces only its prefix);
* ``shade:<material>`` for the materials the edited light reaches (light linking prunes
  the rest), or whose editable input changed;
* ``light_cache``: the last light edited is *unfrozen* (shaded on every change) while
  the light cache (``light_cache.LightCache``) holds the sum of all the others per level,
  patched (subtract old, add new) only when one of them changes, and refreshed only over
  the samples of a material whose input changed;
* the unfrozen light's contribution is linear in colour x energy x 2^exposure and, per
  lobe class, in its diffuse and specular factors: it is shaded at unit colour and
  energy, and an edit of only those properties recombines what was shaded
  (:func:`factor_terms`) instead of shading again;
* ``gather`` through the indirect framebuffer makes the image of the level; ``display``
  keeps it, so asking again for a current level costs nothing.

What each level holds for the unfrozen light (its colours, unit contributions, gathered
images) is one :class:`~lightspeed.runtime.contributions.LevelContributions` whose
entries are keyed by the graph's node versions: an edit only marks the graph, and
nothing is reset by hand.  Shadows and the light cache's configurations are keyed by the
light node's versions too, so a light removed and added again is a new light.

The refinement scheduler (:meth:`Session.next_level`, :meth:`Session.refine`) is the
display's validity: after an edit, level 0 (4x4 blocks) first, then 2x2, one entry per
pixel and full, until a new edit arrives.  Edits the cache cannot serve (geometry,
camera, a non-editable material input) raise :class:`NeedsRebake` rather than show
something wrong.  The numpy backend is the definition; the GL backend (compute shaders
through moderngl) must equal it, and ``backend="auto"`` falls back to numpy when no
OpenGL 4.3 context can be made.

Shadow rays go to the *shadow device* (``shadow_device="auto"|"cpu"|"gpu"``): the GL
backend traces them with its GLSL tracer ("gpu") or hands them to the CPU tracer of
``compiler.bake.shade`` (Embree, else the numpy BVH; "cpu") and uploads the visibility;
"auto" is the CPU on a software GL device when the CPU tracer is Embree
(``runtime.gl_device``).  The numpy backend always traces on the CPU.  The resolved
device is :attr:`Session.shadow_device`, and :attr:`Session.backend_note` says which and
why.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake import graphgen
from lightspeed.compiler.bake import shade as bshade
from lightspeed.compiler.bake.cache_io import load_bake
from lightspeed.compiler.bake.ifb import LEVELS
from lightspeed.compiler.bake.shadow_sampling import (DEFAULT_RULE, FULL_RULE, PixelNeighbours,
                                                      adaptable, adaptive_visibility)
from lightspeed.compiler.closures import factor_inputs
from lightspeed.compiler.lights import emitted_color, light_instance
from lightspeed.compiler.scene import LIGHT_TYPES, Light

from .contributions import (RESCALE_ASPECT, SHADING_ASPECT, UNFREEZE_ASPECT,
                            LevelContributions, Scaled, UnitContribution, factor_terms,
                            next_basis)
from .gl_device import SHADOW_DEVICES, cpu_tracer_is_fast, cpu_tracer_name
from .graph import ALL, Graph, GraphDesc, GraphError, NodeDesc
from .light_cache import LightCache
from .light_edits import (FACTOR_PROPS, LIGHT_PROPS, SCALE_PROPS, SHAPE_PROPS,  # noqa: F401
                          SessionError, _as_float, _as_vec, apply_light_props)
from .visibility import LevelVisibility, coarse_shading_samples, coarse_shadow_samples

BACKENDS = ("auto", "gl", "numpy")
SHADOW_MODES = ("rays", "maps")

class NeedsRebake(RuntimeError):
    """The edit changes something the cache was baked for; bake again to see it."""


@dataclass
class RenderResult:
    """One refinement level: RGBA float32 image (row 0 at the top) and timings (s)."""

    image: np.ndarray
    level: int
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class _LightState:
    # Its versions are its graph node's (LevelContributions.shape_key, config_key).
    light: Light
    instance: nb.LightInstance


class Session:
    """Relights a bake cache; see the module docstring."""

    def __init__(self, cache_dir: str, backend: str = "auto", ctx: Any = None,
                 light_samples: int | None = None, world_samples: int = bshade.WORLD_SAMPLES,
                 shadow_mode: str = "rays", shadow_device: str = "auto",
                 adaptive_shadows: bool = True) -> None:
        if backend not in BACKENDS:
            raise SessionError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
        if shadow_mode not in SHADOW_MODES:
            raise SessionError(f"shadow_mode must be one of {', '.join(SHADOW_MODES)}, "
                               f"not {shadow_mode!r}")
        if shadow_device not in SHADOW_DEVICES:
            raise SessionError(f"shadow_device must be one of {', '.join(SHADOW_DEVICES)}, "
                               f"not {shadow_device!r}")
        if backend == "numpy" and shadow_device == "gpu":
            raise SessionError("shadow_device='gpu' needs the GL backend (the numpy backend "
                               "traces shadow rays on the CPU)")
        self.bake = load_bake(cache_dir)
        self.cache_dir = cache_dir
        self.light_samples = light_samples
        self.world_samples = world_samples
        self.shadow_mode = shadow_mode
        # Full level: every light sample only where the shadow is uncertain
        # (compiler.bake.shadow_sampling; False: everywhere, the unbiased check).
        self.shadow_rule = DEFAULT_RULE if adaptive_shadows else FULL_RULE
        self._neighbours: PixelNeighbours | None = None
        self.scene = self.bake.scene
        self.n = len(self.bake.sample_triangle)
        try:
            self.graph = Graph(GraphDesc.from_json(getattr(self.bake, "graph", None) or {}),
                               LEVELS)
        except GraphError as exc:
            raise SessionError(f"{cache_dir}: {exc}") from None
        self._lights: dict[str, _LightState] = {}
        for li in bshade.scene_lights(self.scene, light_samples, self.bake.background,
                                      world_samples):
            lt = self.scene.light(li.name) if li.name != bshade.WORLD_LIGHT else \
                Light(bshade.WORLD_LIGHT, type="SUN")
            self._lights[li.name] = _LightState(copy.deepcopy(lt), li)
        self._order: list[str] = list(self._lights)
        stray = [d.name for d in self.graph.desc.of_kind("light") + self.graph.desc.of_kind(
            "shadow") if d.attr("light") not in self._lights]
        if stray:  # e.g. a world the session samples with no light
            self.graph.replace(self.graph.desc.without(stray))
        self.material_params: dict[str, Any] = {}
        self._param_material = {p: k for k, m in enumerate(self.bake.materials)
                                for p in m.dynamic_params}
        self._editable = set(self._param_material)
        # Per material, the light factors its shading reads: a factor no material a
        # light reaches reads (no glossy lobe, say) is a component that is identically
        # zero, never shaded nor gathered.
        self._factor_inputs = [factor_inputs(mb.dynamic) for mb in self.bake.materials]
        self.unfrozen: str | None = None
        self._points = bshade.shading_points(self.bake)
        self._shadow_ctx = None
        # Shape key (contributions.shape_key) -> that shape's shadow visibility.
        self._vis: dict[tuple[str, int], LevelVisibility] = {}
        # (light, config key) -> the light instance and visibility that configuration
        # had: the light cache reshades old configurations to subtract them (paper 5.3).
        self._configs: dict[tuple[str, int], tuple[nb.LightInstance, Any]] = {}
        self._prefix_mask = self._level_masks()
        self._prefix_idx: dict[int | tuple[int, int], np.ndarray] = {}
        self._subset_points: dict[int, tuple[np.ndarray, dict[str, np.ndarray]]] = {}
        # Per level: the unfrozen light's colours and unit contributions, the gathered
        # images, the display's image; keyed by the graph's versions.
        self.contributions = LevelContributions(self.graph, LEVELS, self.n)
        # Cumulative counters; shadow_rays / shadow_points: rays traced and the shading
        # points they left from, shadow_uncertain: points that needed more than the
        # first light samples (adaptive sampling); rows_reused: shading samples a level
        # took from the level below instead of shading them again.
        self.stats: dict[str, Any] = {"shadow_passes": 0, "shading_passes": 0,
                                      "cache_updates": 0, "rebases": 0, "nonfinite_pixels": 0,
                                      "shadow_rays": 0, "shadow_points": 0,
                                      "shadow_uncertain": 0, "rows_reused": 0}
        self._gl = None
        self._maps = None
        self.backend = backend
        self.backend_note = ""
        if backend in ("gl", "auto"):
            try:
                from . import gl_backend
                from .tiled import TiledGLBackend

                # A cache cut into tiles (over its memory budget) streams tile by tile.
                backend_cls = (TiledGLBackend if len(self.bake.tiles) > 1
                               else gl_backend.GLBackend)
                self._gl = backend_cls(self.bake, ctx)
                self._gl.light_normals = self._points["Ng"]
                self.backend = "gl"
            except Exception as exc:  # no GL 4.3 context: numpy is the definition
                if backend == "gl":
                    raise
                self.backend = "numpy"
                self.backend_note = (f"no OpenGL 4.3 context ({type(exc).__name__}: {exc}); "
                                     f"relighting on the CPU with numpy")
        if shadow_mode == "maps" and self._gl is None:
            raise SessionError("shadow_mode='maps' needs the GL backend; use "
                               "shadow_mode='rays' with backend='numpy'")
        self.shadow_device = self._resolve_shadow_device(shadow_device)
        self._translucency = None  # the subsurface pass (runtime/translucency.py)
        if getattr(self.bake, "translucency", None) is not None:
            from .translucency import SessionTranslucency

            self._translucency = SessionTranslucency(
                self.bake, self._gl.ctx if self._gl is not None else None)
        self.light_cache = LightCache(LEVELS, self.n, self._contribution, self._emission)
        for name in self._order:
            if self.graph.desc.get(f"light:{name}") is None:
                self._add_light_nodes(self._lights[name].light)
        self._timings: dict[str, float] = {}
        self._executors = {
            "shadow_geometry": self._run_shadow_geometry, "light": self._run_nothing,
            "material": self._run_nothing, "shadow": self._run_shadows,
            # The pass runs inside each shade (per light, for the light cache).
            "translucency": self._run_nothing,
            "shade": self._run_shade, "light_cache": self._run_light_cache,
            "refine": self._run_nothing, "gather": self._run_gather,
            "display": self._run_nothing}

    def _resolve_shadow_device(self, choice: str) -> str:
        """Set the GL backend's shadow device for ``choice``; returns the resolved one
        ("cpu" or "gpu") and adds its line to :attr:`backend_note`."""
        if self._gl is not None:
            resolved = self._gl.set_shadow_device(choice)
            device, line = resolved.device, resolved.note
        else:
            tracer = cpu_tracer_name()
            device, line = "cpu", f"shadow rays on the CPU ({tracer})"
            if not cpu_tracer_is_fast(tracer):  # e.g. macOS arm64: no embreex wheel
                line += " without Embree (embreex does not import here), much slower"
            if choice == "gpu":  # the GL backend could not start
                line += ": no GL context for the GPU tracer"
        self._note(line)
        return device

    def _note(self, line: str) -> None:
        """Add a line to :attr:`backend_note` (lines are joined by "; ")."""
        self.backend_note = f"{self.backend_note}; {line}" if self.backend_note else line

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

    def _unfreeze(self, name: str | None) -> None:
        """Make ``name`` the unfrozen light (the previous one goes into the cache)."""
        if name == self.unfrozen:
            return
        for old in (self.unfrozen, name):
            if old is not None and self.graph.desc.get(f"light:{old}") is not None:
                self.graph.mark(f"light:{old}", UNFREEZE_ASPECT, "unfreeze")  # not shadows
        self.graph.mark("light_cache", ALL, "unfreeze")
        self.unfrozen = name

    def set_light(self, name: str, **props: Any) -> None:
        """Change light ``name`` (Blender property names: energy, color, location, ...)."""
        st = self._state(name)
        if name == bshade.WORLD_LIGHT:
            raise NeedsRebake("the world's colour is baked into the background; bake again")
        # A shallow copy: apply_light_props assigns fields (a new matrix, never one
        # written in place), and a deep copy was a sixth of a small scene's edit.
        trial = dataclasses.replace(st.light)
        moved = apply_light_props(trial, props)  # validate everything before changing
        if trial.cast_shadow != st.light.cast_shadow:
            # A light that starts or stops casting gains or loses its shadow node.
            self._replace_light_nodes(name, trial)
        st.light = trial
        # Samples re-derived: a light given a radius, size or angle becomes soft
        # (lights.default_light_samples; a change of extent is a shape edit).
        st.instance = self._instance_for(st.light, None)
        self._unfreeze(name)
        if moved:
            aspect = graphgen.SHAPE_ASPECT
        elif all(k in SCALE_PROPS + FACTOR_PROPS for k in props):
            aspect = RESCALE_ASPECT  # the unit contributions only recombine
        else:
            aspect = SHADING_ASPECT
        self.graph.mark(f"light:{name}", aspect, f"light:{name}")

    def add_light(self, light: Light) -> None:
        """Add a light of any type (its name must be new)."""
        if light.name in self._lights:
            raise SessionError(f"a light named '{light.name}' exists already")
        if light.type not in LIGHT_TYPES:
            raise SessionError(f"light '{light.name}': unknown type '{light.type}'")
        lt = copy.deepcopy(light)
        inst = self._instance_for(lt, None)
        self._add_light_nodes(lt)
        self._lights[lt.name] = _LightState(lt, inst)
        self._order.append(lt.name)
        self._unfreeze(lt.name)

    def remove_light(self, name: str) -> None:
        """Remove a light."""
        self._state(name)
        if name == bshade.WORLD_LIGHT:
            raise NeedsRebake("the world light is part of the bake's background; bake again")
        reached = self.graph.desc.successors(f"light:{name}")
        if self.unfrozen == name:
            self._unfreeze(None)
        self.graph.replace(self.graph.desc.without([f"light:{name}", f"shadow:{name}"]),
                           changed=[n for n in reached if not n.startswith("shadow:")]
                           + ["light_cache"])
        del self._lights[name]
        self._order.remove(name)

    def _add_light_nodes(self, light: Light) -> None:
        desc = self.graph.desc
        reached = [graphgen.material_node(self.bake.materials[k].name)
                   for k in graphgen.reached_materials(self.bake, light)]
        nodes, edges = graphgen.light_nodes(light.name, light.cast_shadow, reached)
        if light.cast_shadow and desc.get("shadow_geometry") is None:
            nodes.insert(0, {"name": "shadow_geometry", "kind": "shadow_geometry",
                             "inputs": {}, "outputs": {"bvh": "bvh"}})
        self.graph.replace(desc.with_added(nodes, edges), changed=["light_cache"])

    def _replace_light_nodes(self, name: str, light: Light) -> None:
        self.graph.replace(self.graph.desc.without([f"light:{name}", f"shadow:{name}"]))
        self._add_light_nodes(light)

    @property
    def editable_inputs(self) -> list[str]:
        """The material inputs :meth:`set_material_input` takes ("Material.Node.Input")."""
        return sorted(self._editable)

    def set_material_input(self, name: str, value: Any) -> None:
        """Change an editable material input ("Material.Node.Input")."""
        if name not in self._editable:
            raise NeedsRebake(f"'{name}' was not marked editable when the scene was baked "
                              f"(editable: {', '.join(sorted(self._editable)) or 'none'}); "
                              f"bake again with --dynamic \"{name}\"")
        k = self._param_material[name]
        self.material_params[name] = self._checked_input(k, name, value)
        mb = self.bake.materials[k]
        self.graph.mark(f"material:{mb.name or '(default)'}", ALL,
                        f"material:{mb.name or '(default)'}")

    def _checked_input(self, k: int, name: str, value: Any) -> Any:
        """``value`` as the editable input's type wants it (SessionError otherwise)."""
        mb = self.bake.materials[k]
        sss = (self.bake.translucency.programs.get(mb.name)
               if self.bake.translucency is not None else None)
        node = (mb.dynamic.params().get(name) or mb.lowered.params().get(name)
                or (sss.params().get(name) if sss is not None else None))
        typ = node.type if node is not None else "float"
        if typ in ("float", "int", "bool"):
            v = _as_float(value[0] if isinstance(value, (tuple, list)) and len(value) == 1
                          else value, f"material input '{name}'")
            return int(v) if typ == "int" else bool(v) if typ == "bool" else v
        n = {"vec2": 2, "vec3": 3, "vec4": 4, "color": 3}.get(typ)
        if n is None:
            raise SessionError(f"material input '{name}': a {typ} input cannot be edited")
        seq = list(value) if isinstance(value, (tuple, list, np.ndarray)) else \
            str(value).split(",")
        if typ == "color" and len(seq) == 4:
            seq = seq[:3]  # Blender's colours carry alpha; the shader's colour does not
        return _as_vec(seq, n, f"material input '{name}'")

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
                m[mb.start:mb.start + self._count(mb, level)] = True
            masks.append(m)
        return masks

    def _prefix_index(self, level: int) -> np.ndarray:
        """The shading samples a coarse level reads (made once per level)."""
        if level not in self._prefix_idx:
            self._prefix_idx[level] = np.nonzero(self._prefix_mask[level])[0]
        return self._prefix_idx[level]

    def _outside_index(self, level: int) -> np.ndarray:
        """The shading samples a coarse level does not read (made once per level)."""
        key = -1 - level
        if key not in self._prefix_idx:
            self._prefix_idx[key] = np.nonzero(~self._prefix_mask[level])[0]
        return self._prefix_idx[key]

    def _between_index(self, below: int, level: int) -> np.ndarray:
        """The shading samples coarse ``level`` reads and level ``below`` does not."""
        key = (below, level)
        if key not in self._prefix_idx:
            self._prefix_idx[key] = np.nonzero(self._prefix_mask[level]
                                               & ~self._prefix_mask[below])[0]
        return self._prefix_idx[key]

    def _points_at(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The shading points at ``idx`` (a coarse level's are kept: every move asks)."""
        key = id(idx)
        hit = self._subset_points.get(key)
        if hit is not None and hit[0] is idx:
            return hit[1]
        pts = {k: v[idx] for k, v in self._points.items()}
        if any(idx is p for p in self._prefix_idx.values()):
            self._subset_points[key] = (idx, pts)
        return pts

    @staticmethod
    def _count(mb: Any, level: int) -> int:
        return mb.prefix[level] if level < LEVELS - 1 else mb.count

    def _visibility(self, name: str, level: int = LEVELS - 1) -> np.ndarray | None:
        """Visibility of a light's current shape, traced only as far as ``level`` needs."""
        st = self._lights[name]
        key = self.contributions.shape_key(name)
        if key not in self._vis:
            recv = bshade.receiver_mask(self.scene, st.light, self.bake.instances,
                                        self.bake.sample_instance)
            self._vis[key] = LevelVisibility(copy.deepcopy(st.light), st.instance, recv)
        return self._vis[key].get(self, level)

    def _trace_full(self, vis: LevelVisibility) -> np.ndarray | None:
        """The full level's visibility of one light: every sample, by the adaptive rule
        (``shadow_sampling.adaptive_visibility``: every light sample only where the
        shadow is uncertain), which the reference applies too."""
        light = vis.light
        if not light.cast_shadow or self._maps_in_use():
            return self._trace(vis, None)
        total = vis.instance.samples
        if not adaptable(vis.instance, self.shadow_rule):
            # A coarse level that traced every light sample (a one-sample light's
            # refinement loop): its rows are reused, the rest traced.
            whole = self._traced_below(vis, LEVELS - 1, total)
            if whole is None:
                return self._trace(vis, None)
            return self._trace_rest(vis, whole, self._outside_index(whole), None)
        if self._neighbours is None:
            self._neighbours = PixelNeighbours(self.bake.ifb, self.n)
        first = self.shadow_rule.first(total)
        # A coarse level that traced the same first samples (the refinement loop's 2x2
        # and per-pixel levels): its rows are reused, the rest traced.
        reuse = self._traced_below(vis, LEVELS - 1, first)

        def trace(idx: np.ndarray | None, k: int, start: int = 0) -> np.ndarray | None:
            if idx is not None or k != first or reuse is None:
                return self._trace_part(vis, idx, k, start)
            done, rest = self._prefix_index(reuse), self._outside_index(reuse)
            head = np.empty((self.n, k), np.float32)
            head[done] = vis.partial[reuse][done, :k]
            if len(rest):
                head[rest] = self._trace_part(vis, rest, k)
            return head

        res = adaptive_visibility(trace, vis.instance, self._points["P"],
                                  self._points["Ng"], self._neighbours, self.shadow_rule)
        self.stats["shadow_uncertain"] += res.uncertain
        self.stats["shadow_points"] += self.n
        return res.visibility

    @staticmethod
    def _traced_below(vis: LevelVisibility, level: int, samples: int) -> int | None:
        """The highest coarse level below ``level`` that traced ``vis``'s first
        ``samples`` light samples (None: none did)."""
        total = vis.instance.samples
        return max((lv for lv, part in vis.partial.items() if lv < level and part is not None
                    and coarse_shadow_samples(lv, total) == samples), default=None)

    def _trace_rest(self, vis: LevelVisibility, below: int, rest: np.ndarray,
                    light_samples: int | None) -> np.ndarray:
        """Coarse level ``below``'s visibility with the rows ``rest`` traced too (a new
        array: handed-out arrays never change).  Only the rows in use are written: the
        rest of an (n, samples) array stays untouched zero pages, as :meth:`_trace`'s."""
        held = vis.partial[below]
        out = self._trace(vis, rest, light_samples) if len(rest) else None
        if out is None:
            out = np.zeros(held.shape, np.float32)
        done = self._prefix_index(below)
        out[done] = held[done]
        return out

    def _trace_prefix(self, vis: LevelVisibility, level: int) -> np.ndarray | None:
        """Visibility of coarse ``level``'s prefix over its first
        :func:`coarse_shadow_samples`: a lower level's rows of the same samples are
        reused, the rest traced (a level's prefix holds the prefixes below it)."""
        k = coarse_shadow_samples(level, vis.instance.samples)
        below = self._traced_below(vis, level, k)
        if below is None:
            return self._trace(vis, self._prefix_index(level), k)
        return self._trace_rest(vis, below, self._between_index(below, level), k)

    def _trace(self, vis: LevelVisibility, idx: np.ndarray | None,
               light_samples: int | None = None) -> np.ndarray | None:
        """Trace one light's shadow rays at the samples ``idx`` (None: all), over its
        first ``light_samples`` samples (None: all; the other columns get their mean)."""
        total = vis.instance.samples
        part = self._trace_part(vis, idx, light_samples)
        if part is not None and vis.light.cast_shadow:
            self.stats["shadow_points"] += len(part)
        if part is not None and part.shape[1] < total:
            part = np.ascontiguousarray(np.concatenate(
                [part, np.repeat(part.mean(axis=1, keepdims=True), total - part.shape[1], 1)],
                axis=1), dtype=np.float32)
        if idx is None or part is None:
            return part
        # Only the rows idx (a coarse level's prefix) are ever read: zeros cost nothing
        # until written, where ones would fill n x samples floats on every move.
        full = np.zeros((self.n, total), dtype=np.float32)
        full[idx] = part
        return full

    def _trace_part(self, vis: LevelVisibility, idx: np.ndarray | None,
                    light_samples: int | None = None, start: int = 0
                    ) -> np.ndarray | None:
        """Visibility ``(len(idx), light_samples - start)`` of one light's samples
        ``start .. light_samples - 1`` (None: to the last) at the shading samples
        ``idx`` (None: all), or None when the light reaches every sample unshadowed."""
        light = vis.light
        if not light.cast_shadow and vis.receive is None:
            return None
        self._shadow_context()
        t0 = time.perf_counter()
        pts = self._points if idx is None else self._points_at(idx)
        recv = vis.receive if idx is None or vis.receive is None else vis.receive[idx]
        total = vis.instance.samples
        inst = vis.instance
        if light_samples is not None and light_samples < total:
            inst = nb.LightInstance(inst.program, inst.params, light_samples, inst.name)
        st = _LightState(light, inst)
        if (self.shadow_mode == "maps" and light.cast_shadow
                and light.name != bshade.WORLD_LIGHT and self._shadow_maps() is not None):
            if start:  # the maps answer whole prefixes (adaptive rays never use them)
                raise ValueError("shadow maps trace light samples from the first")
            # Full arrays and the index: the maps keep the points resident, and the
            # sun's map is fitted to every receiver, not to one level's subset.
            part = self._shadow_maps().visibility(light, inst, self._points, vis.receive, idx)
        elif self._gl is not None and light.cast_shadow:
            part = self._gl.visibility(st, pts, self._shadow_ctx, recv,
                                       subset=idx is not None, index=idx,
                                       first_sample=start)
        else:
            part = bshade.light_visibility(self._shadow_ctx, self.scene, light, inst,
                                           pts["P"].astype(np.float64),
                                           pts["Ng"].astype(np.float64), recv, idx, start)
        self.stats["shadow_passes"] += 1
        if part is not None and light.cast_shadow:
            self.stats["shadow_rays"] += len(part) * (inst.samples - start)
        self.stats["shadow_s"] = self.stats.get("shadow_s", 0.0) + time.perf_counter() - t0
        return part

    def _maps_in_use(self) -> bool:
        """Whether shadows come from the maps (decided before a trace: a scene that
        needs rays falls back here, so its first light is traced as rays are)."""
        return self.shadow_mode == "maps" and self._shadow_maps() is not None

    def _shadow_context(self) -> Any:
        """The shadow rays' geometry (made on first use; None: nothing casts)."""
        if self._shadow_ctx is None:
            self._shadow_ctx = bshade.shadow_context(self.scene, self.bake, world=True)
        return self._shadow_ctx

    def _shadow_maps(self) -> Any:
        """The shadow maps (None, with a note, when the scene needs rays instead)."""
        if self._maps is None and self.shadow_mode == "maps":
            ctx = self._shadow_context()
            if ctx is not None and ctx.transparent is not None:
                self.shadow_mode = "rays"
                self._note("shadow maps hold no transparency: this scene casts "
                           "transparent shadows, so they are ray-traced")
                return None
            from .shadow_maps import ShadowMaps

            self._maps = ShadowMaps(self._gl.ctx, self._shadow_ctx)
        return self._maps

    def _key(self, name: str) -> int:
        """The current configuration of a light (registered for later subtraction).

        Material inputs are not part of it: a material edit re-sums that material's slice
        of the cache, so old configurations reshaded with the new inputs still cancel.
        """
        key = self.contributions.config_key(name)
        if (name, key) not in self._configs:
            self._visibility(name, 0)  # make sure the shape's record exists
            self._configs[(name, key)] = (self._lights[name].instance,
                                          self._vis[self.contributions.shape_key(name)])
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
        current = {self.contributions.shape_key(n) for n in self._lights}
        for vk in [vk for vk in self._vis if vk not in current]:
            del self._vis[vk]

    def _shade(self, level: int, names: list[str], emission: bool = False,
               materials: set[int] | None = None) -> np.ndarray:
        vis = [self._visibility(n, level) for n in names]
        coarse = all(not self._vis[self.contributions.shape_key(n)].done_full
                     for n in names) and level < LEVELS - 1
        return self._shade_with(level, [self._lights[n].instance for n in names], vis,
                                emission, materials, coarse)

    def _shade_with(self, level: int, lights: list[nb.LightInstance],
                    vis: list[np.ndarray | None], emission: bool = False,
                    materials: set[int] | None = None, coarse_vis: bool = False,
                    first_rows: dict[int, int] | None = None) -> np.ndarray:
        """Colours (n, 3) of ``lights`` over the level's samples of ``materials`` (None:
        all); zero elsewhere.  ``coarse_vis``: ``vis`` was traced for this level only;
        ``first_rows``: per material, the rows below it are left 0 (the caller has
        them; never a material the translucency pass reads)."""
        self.stats["shading_passes"] += 1
        out = self._shade_surfaces(level, lights, vis, emission, materials, coarse_vis,
                                   first_rows)
        if self._translucency is not None:  # issue #16: subsurface materials only
            extra = self._translucency.colors(
                level, lights, self.material_params, self._shadow_context(), materials,
                {n: st.light for n, st in self._lights.items()},
                self._point_visibility if self._gl is not None else None)
            if extra is not None:
                out = out + extra
        return out

    def _point_visibility(self, light: Light, inst: nb.LightInstance, P: np.ndarray,
                          Ng: np.ndarray, receive: np.ndarray | None, index: np.ndarray
                          ) -> np.ndarray | None:
        """Shadows at the translucency pass's irradiance points ``index``, traced as
        the surfaces' are (GL-made rays through the CPU tracer, or the GPU tracer)."""
        return self._gl.visibility(_LightState(light, inst), {"P": P, "Ng": Ng},
                                   self._shadow_ctx, receive, subset=True, index=index)

    def _shade_surfaces(self, level: int, lights: list[nb.LightInstance],
                        vis: list[np.ndarray | None], emission: bool,
                        materials: set[int] | None, coarse_vis: bool,
                        first_rows: dict[int, int] | None = None) -> np.ndarray:
        if self._gl is not None:
            return self._gl.shade(level, lights, vis, self.material_params, emission,
                                  materials, coarse_vis, first_rows)
        out = np.zeros((self.n, 3), dtype=np.float32)
        for k, mb in enumerate(self.bake.materials):
            n = self._count(mb, level)
            f = min(first_rows.get(k, 0), n) if first_rows else 0
            if n == f or (materials is not None and k not in materials):
                continue
            a, b = mb.start + f, mb.start + n
            chans = mb.layout.unpack(mb.channels[f:n].astype(np.float32))
            env = nb.Env(n=n - f, channels=chans, params=self.material_params,
                         sample_index=np.arange(a, b))
            v = [None if x is None else x[a:b] for x in vis]
            out[a:b] = nb.shade(mb.dynamic, env, lights, v, include_emission=emission,
                                normals=self._points["Ng"][a:b])
        return out

    # ------------------------------------------------------------------ graph executors

    def _tick(self, what: str, t0: float) -> None:
        self._timings[what] = self._timings.get(what, 0.0) + time.perf_counter() - t0

    def _run_nothing(self, nodes: list[NodeDesc], level: int) -> None:
        pass

    def _run_shadow_geometry(self, nodes: list[NodeDesc], level: int) -> None:
        if self._shadow_ctx is None:
            t0 = time.perf_counter()
            self._shadow_context()
            self._tick("shadow_s", t0)

    def _run_shadows(self, nodes: list[NodeDesc], level: int) -> None:
        t0 = time.perf_counter()
        for node in nodes:
            self._visibility(node.attr("light"), level)
        self._tick("shadow_s", t0)

    def _run_shade(self, nodes: list[NodeDesc], level: int) -> None:
        """The unfrozen light over the stale materials (frozen lights: the cache's job)."""
        t0 = time.perf_counter()
        u = self.unfrozen
        if u is None:  # every light is in the light cache
            self._tick("shade_s", t0)
            return
        own = {f"light:{u}", f"shadow:{u}", "unfreeze", "(initial)", "(added)"}
        mats = set()
        for node in nodes:
            why = self.graph.reasons(node.name, level)
            k = int(node.attr("index"))
            if why & own or any(r.startswith("material:") for r in why):
                mats.add(k)
        entry, made = self.contributions.unfrozen(level, u)
        if made:  # another light, or this one unfrozen again: all of it
            mats = set(range(len(self.bake.materials)))
        buf = entry.colors
        if mats:
            reached = {int(self.graph.desc.node(s).attr("index"))
                       for s in self.graph.desc.successors(f"light:{u}")
                       if self.graph.desc.node(s).kind == "shade"}
            lit = mats & reached
            entry.scaled = None
            if lit:
                c, scaled = self._unfrozen_colors_for(level, u, lit, reached)
                for k in lit:  # a level reads its prefix of each material only
                    mb = self.bake.materials[k]
                    m = self._count(mb, level)
                    buf[mb.start:mb.start + m] = c[mb.start:mb.start + m]
                # The full level's gather is the expensive one (every IFB entry); the
                # coarse levels' block gathers are cheaper than an image multiply-add.
                if lit == reached and level == LEVELS - 1:
                    entry.scaled = scaled
            for k in mats - reached:
                mb = self.bake.materials[k]
                buf[mb.start:mb.start + mb.count] = 0.0
        self._tick("shade_s", t0)

    def _unfrozen_colors_for(self, level: int, name: str, mats: set[int], reached: set[int]
                             ) -> tuple[np.ndarray, Scaled | None]:
        """The unfrozen light's colours over ``mats``, and (unit contributions,
        [(factors, weight)]) when they are a weighted sum of them.

        The contribution at unit colour and energy is shaded once per shape, shading
        parameters, material inputs and factor vector (:func:`next_basis`: the light's
        own factors, then, at the first factor edit, the factor that changed), then
        combined with weights colour x energy x 2^exposure x :func:`factor_terms`: the
        light is linear in each.  A factor that no material in ``reached`` reads counts
        as zero.  Lights with a node tree are shaded every time (their output need not
        be linear).
        """
        st = self._lights[name]
        scale = np.asarray(emitted_color(st.light), np.float32) * np.float32(
            st.light.energy * 2.0 ** getattr(st.light, "exposure", 0.0))
        plain = light_instance(st.light, st.instance.samples)  # params only: cheap
        if (st.instance.program is not plain.program
                or st.instance.params.keys() != plain.params.keys()
                or not np.all(np.isfinite(scale))):
            return self._shade(level, [name], materials=mats), None  # a light node tree
        read = frozenset().union(*(self._factor_inputs[k] for k in reached))
        f = tuple(float(getattr(st.light, p)) if p in read else 0.0 for p in FACTOR_PROPS)
        vis = self._visibility(name, level)
        # Coarse shadows (traced before the full trace) give other contributions.
        full = self._vis[self.contributions.shape_key(name)].done_full
        entry = self.contributions.units(level, name, full)
        bases = entry.bases
        terms = factor_terms(f, list(bases))
        if terms is None:
            bases[next_basis(f, list(bases))] = UnitContribution(
                np.zeros((self.n, 3), np.float32))
            terms = factor_terms(f, list(bases))
        shaded = False
        coarse = level < LEVELS - 1 and not full
        samples, shade_vis = plain.samples, vis
        if coarse:  # a moved light's coarse levels: its first light samples only
            samples = coarse_shading_samples(level, plain.samples)
            if vis is not None and vis.ndim == 2 and samples < vis.shape[1]:
                shade_vis = vis[:, :samples]  # a view: only the level's rows are read
        for basis, _ in terms:
            unit_c = bases[basis]
            todo = mats - unit_c.shaded
            if not todo:
                continue
            unit = nb.LightInstance(plain.program, {
                **plain.params, "color": (1.0, 1.0, 1.0), "energy": 1.0, "exposure": 0.0,
                "diffuse_factor": basis[0], "specular_factor": basis[1]},
                samples, plain.name)
            have = self._rows_from_below(level, name, basis, todo)
            c = self._shade_with(level, [unit], [shade_vis], False, todo, coarse,
                                 {k: rows for k, (rows, _) in have.items()})
            for k in todo:
                mb = self.bake.materials[k]
                m = self._count(mb, level)  # the rest is never read at this level
                unit_c.colors[mb.start:mb.start + m] = c[mb.start:mb.start + m]
                if k in have:
                    rows, held = have[k]
                    unit_c.colors[mb.start:mb.start + rows] = held[mb.start:mb.start + rows]
                    self.stats["rows_reused"] += rows
            unit_c.shaded.update(todo)
            shaded = True
        self.stats["rescaled"] = self.stats.get("rescaled", 0) + (not shaded)
        weights = [(basis, scale * np.float32(a)) for basis, a in terms]
        if not weights:  # zero factors, or none that a reached material reads
            return np.zeros((self.n, 3), np.float32), (entry, weights)
        if level == LEVELS - 1:
            out = bases[weights[0][0]].colors * weights[0][1]
            for basis, w in weights[1:]:
                out += bases[basis].colors * w
            return out, (entry, weights)
        out = np.zeros((self.n, 3), np.float32)  # a coarse level: its prefixes only
        for k in mats:
            mb = self.bake.materials[k]
            a, b = mb.start, mb.start + self._count(mb, level)
            for basis, w in weights:
                out[a:b] += bases[basis].colors[a:b] * w
        return out, (entry, weights)

    def _rows_from_below(self, level: int, name: str, basis: Any, mats: set[int]
                    ) -> dict[int, tuple[int, np.ndarray]]:
        """Per material of ``mats``, the rows the level below already shaded exactly as
        ``level`` shades them, and the colours holding them: ``{k: (rows, colours)}``.

        The refinement loop renders the levels in order, and a level's samples are a
        prefix of the next one's; for a light whose coarse levels traced and shaded every
        light sample (one-sample lights: those without extent), the level below's unit
        colours on its prefix are this level's, bit for bit (same kernel, light record,
        visibility and sample rotation).  Materials the translucency pass adds
        to are left out (its coarse levels shade point subsets).
        """
        below = level - 1
        entry = self.contributions.current_units(below, name) if below >= 0 else None
        unit = None if entry is None else entry.bases.get(basis)
        if unit is None:
            return {}
        samples = self._lights[name].instance.samples
        if not entry.key[-1] and (coarse_shading_samples(below, samples) != samples
                                  or coarse_shadow_samples(below, samples) != samples):
            return {}  # shaded with fewer light samples or coarse shadows
        skip = self._translucency.materials if self._translucency is not None else ()
        out = {}
        for k in mats & unit.shaded:
            rows = self.bake.materials[k].prefix[below]
            if k not in skip and rows:
                out[k] = (rows, unit.colors)
        return out

    def _run_light_cache(self, nodes: list[NodeDesc], level: int) -> None:
        t0 = time.perf_counter()
        lc = self.light_cache.levels[level]
        stale = self.contributions.edited_materials(level)
        if stale and lc.colors is not None:
            # Re-sum the edited materials' slice with the lights the level holds.
            names = list(lc.keys)
            c = self._shade_with(level, [self._configs[(n, lc.keys[n])][0] for n in names],
                                 [self._configs[(n, lc.keys[n])][1].get(self, level)
                                  for n in names], emission=True, materials=stale)
            self.light_cache.patch(level, [(self.bake.materials[k].start,
                                            self.bake.materials[k].count) for k in stale], c)
            self.stats["cache_updates"] += 1
        frozen = {n: self._key(n) for n in self._order if n != self.unfrozen}
        work = self.light_cache.sync(level, frozen)
        self.stats["cache_updates"] += work["subtracted"] + work["added"]
        self.stats["rebases"] += work["rebased"]
        self._tick("cache_s", t0)

    def _run_gather(self, nodes: list[NodeDesc], level: int) -> None:
        t0 = time.perf_counter()
        colors = self.light_cache.colors(level)
        contrib = self.contributions
        entry = contrib.current_unfrozen(level, self.unfrozen)
        if entry is not None and entry.scaled is not None:
            # image = gather(cache) + sum_b weight_b * gather(unit_b): a colour, energy
            # or factor edit of the unfrozen light costs image-sized multiply-adds.
            units, weights = entry.scaled
            img = contrib.cache_image(level, colors, lambda c: self._gather(
                c, level, self.bake.background)).copy()
            for basis, w in weights:
                img[..., :3] += contrib.unit_image(units.bases[basis], lambda c: self._gather(
                    c, level, (0.0, 0.0, 0.0)))[..., :3] * w
            contrib.images[level] = self._finite(img)
        else:
            if entry is not None and level == LEVELS - 1:
                colors = colors + entry.colors
            elif entry is not None:  # a coarse level reads its prefixes only
                summed = np.zeros_like(colors)
                for mb in self.bake.materials:
                    a, b = mb.start, mb.start + self._count(mb, level)
                    summed[a:b] = colors[a:b] + entry.colors[a:b]
                colors = summed
            contrib.images[level] = self._gather(colors, level, self.bake.background)
        self._tick("gather_s", t0)

    def _gather(self, colors: np.ndarray, level: int, background: Any) -> np.ndarray:
        if self._gl is not None:
            img = self._gl.gather(colors, level, background,
                                  self.scene.render.film_transparent)
        else:
            img = bshade.gather(self.bake, colors.astype(np.float64), level, background)
        return self._finite(img)

    def _finite(self, img: np.ndarray) -> np.ndarray:
        if np.isfinite(np.sum(img, dtype=np.float64)):  # one pass, nothing allocated
            return img
        bad = ~np.isfinite(img)
        if bad.any():  # never show NaN/Inf: report it
            img = np.where(bad, 0.0, img).astype(np.float32)
            self.stats["nonfinite_pixels"] += int(bad.any(axis=2).sum())
        return img

    # ------------------------------------------------------------------ render

    def render(self, level: int = LEVELS - 1) -> RenderResult:
        """The image at refinement ``level`` (0: 4x4 blocks ... 3: full) after the edits."""
        if not 0 <= level < LEVELS:
            raise SessionError(f"level must be 0..{LEVELS - 1}, not {level}")
        t0 = time.perf_counter()
        self._timings = {"cache_s": 0.0, "shade_s": 0.0, "gather_s": 0.0}
        ran = self.graph.run("display", level, self._executors)
        if ran:
            self._prune()
        timings = dict(self._timings)
        timings["total_s"] = time.perf_counter() - t0
        timings["nodes_run"] = float(len(ran))
        return RenderResult(self.contributions.images[level], level, timings)

    def next_level(self) -> int | None:
        """The refinement scheduler: the level to show next (None: the final one is)."""
        return self.graph.next_level()

    def refine(self, levels: tuple[int, ...] | None = None) -> Iterator[RenderResult]:
        """The refinement loop: each level after the last one shown, coarse first.

        Stop early by not asking for the next one (a new edit restarts at level 0).
        With ``levels`` given, exactly those levels in that order.
        """
        if levels is not None:
            for level in levels:
                yield self.render(level)
            return
        while (level := self.next_level()) is not None:
            yield self.render(level)

    def render_lights(self, names: list[str], level: int = LEVELS - 1) -> RenderResult:
        """The image of the lights ``names`` alone (no background, no emission): a light
        group's pass.  Uses no cache and changes no session state."""
        if not 0 <= level < LEVELS:
            raise SessionError(f"level must be 0..{LEVELS - 1}, not {level}")
        for n in names:
            self._state(n)
        t0 = time.perf_counter()
        colors = self._shade(level, list(names)) if names else \
            np.zeros((self.n, 3), np.float32)
        img = self._gather(colors, level, (0.0, 0.0, 0.0))
        return RenderResult(img, level, {"total_s": time.perf_counter() - t0})

    def release(self) -> None:
        """Release GL resources and the CPU tracer's threads (the session cannot render
        afterwards)."""
        if getattr(self, "_translucency", None) is not None:
            self._translucency.release()
            self._translucency = None
        if getattr(self, "_shadow_ctx", None) is not None:
            self._shadow_ctx.release()
        if self._maps is not None:
            self._maps.release()
            self._maps = None
        if self._gl is not None:
            self._gl.release()
            self._gl = None
