"""Shared pieces of the stress suite: small scenes, bakes into caches, the reference of
a session's current lights, and the checks every stress test makes (finite output,
preview within its bound of the reference, the cache still loads and verifies).

Scenes are SceneSnapshots built in Python (no bpy): a floor grid, a closed box and up to
four lights of every type, at 32x24 pixels, so a bake takes a fraction of a second.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from typing import Any, Iterable

import numpy as np

from lightspeed.compiler.bake import shade
from lightspeed.compiler.bake.baker import BakeOptions, BakeResult, bake
from lightspeed.compiler.bake.cache_io import load_bake, write_bake
from lightspeed.compiler.reference import CpuTracer, reference_visibility
from lightspeed.compiler.scene import (Camera, Instance, Light, Material, Mesh, Node,
                                       NodeTree, RenderSettings, SceneSnapshot, Socket, World,
                                       Link)
from lightspeed.runtime.session import Session

from .synthetic import grid

#: The bar of DESIGN.md section 5: preview vs in-house reference, same settings.
REFERENCE_BAR = 1e-4


def principled(name: str, color=(0.6, 0.6, 0.6), roughness: float = 0.5,
               metallic: float = 0.0, ior: float = 1.5, alpha: float = 1.0,
               emission: tuple[float, float, float] | None = None,
               emission_strength: float = 0.0) -> Material:
    """A material with one Principled BSDF whose main inputs are set."""
    inputs = [Socket("Base Color", "Base Color", "RGBA", (*color, 1.0)),
              Socket("Roughness", "Roughness", "VALUE", float(roughness)),
              Socket("Metallic", "Metallic", "VALUE", float(metallic)),
              Socket("IOR", "IOR", "VALUE", float(ior)),
              Socket("Alpha", "Alpha", "VALUE", float(alpha))]
    if emission is not None:
        inputs += [Socket("Emission Color", "Emission Color", "RGBA", (*emission, 1.0)),
                   Socket("Emission Strength", "Emission Strength", "VALUE",
                          float(emission_strength))]
    bsdf = Node("Principled BSDF", "ShaderNodeBsdfPrincipled", inputs=inputs,
                outputs=[Socket("BSDF", "BSDF", "SHADER")])
    out = Node("Material Output", "ShaderNodeOutputMaterial",
               inputs=[Socket("Surface", "Surface", "SHADER", linked=True)])
    return Material(name, NodeTree(name, [bsdf, out],
                                   [Link("Principled BSDF", "BSDF", "Material Output",
                                         "Surface")]))


def box_mesh(name: str = "box") -> Mesh:
    """A closed unit cube (-1..1), flat-shaded, 12 outward-facing triangles."""
    p = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], np.float32)
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2),
             (1, 3, 7, 5)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], np.int32)
    e1 = p[tris[:, 1]] - p[tris[:, 0]]
    e2 = p[tris[:, 2]] - p[tris[:, 0]]
    n = np.cross(e1, e2)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    normals = np.repeat(n[:, None, :], 3, axis=1).astype(np.float32)
    return Mesh(name, p, tris, normals, np.zeros(len(tris), np.int32))


def translation(x: float, y: float, z: float, scale: float = 1.0) -> np.ndarray:
    """A 4x4 transform: uniform scale, then translation."""
    m = np.eye(4)
    m[:3, :3] *= scale
    m[:3, 3] = (x, y, z)
    return m


def look_at(eye, target) -> np.ndarray:
    """A camera/light matrix at ``eye`` whose local -Z points at ``target`` (+Z up)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    f = target - eye
    f /= np.linalg.norm(f)
    up = np.array([0.0, 0.0, 1.0]) if abs(f[2]) < 0.999 else np.array([0.0, 1.0, 0.0])
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, -f, eye
    return m


def default_lights() -> list[Light]:
    """One light of each type, all casting shadows."""
    return [
        Light("Key", type="POINT", energy=300.0, radius=0.2,
              matrix_world=translation(1.5, -1.0, 3.0)),
        Light("Spot", type="SPOT", energy=400.0, radius=0.1, spot_size=math.radians(50),
              spot_blend=0.2, matrix_world=look_at((-2.0, -2.0, 3.0), (0.0, 0.0, 0.0))),
        Light("Panel", type="AREA", energy=150.0, size=0.8, size_y=0.5, shape="RECTANGLE",
              matrix_world=look_at((0.13, 2.07, 2.46), (0.0, 0.0, 0.3))),
        Light("Sun", type="SUN", energy=2.0, angle=math.radians(3),
              matrix_world=look_at((1.0, 1.0, 2.0), (0.0, 0.0, 0.0))),
    ]


def stress_scene(*, floor: Material | None = None, box: Material | None = None,
                 lights: list[Light] | None = None, world: float | None = 0.05,
                 offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 resolution: tuple[int, int] = (32, 24)) -> SceneSnapshot:
    """Floor + closed box + lights, seen from above at an angle; everything moved by
    ``offset`` (the large-coordinates tests); ``world`` a grey world strength or None."""
    off = np.asarray(offset, dtype=np.float64)

    def moved(m: np.ndarray) -> np.ndarray:
        m = np.array(m, dtype=np.float64)
        m[:3, 3] += off
        return m

    mats = {"Floor": floor or principled("Floor", (0.6, 0.6, 0.6), 0.5),
            "Box": box or principled("Box", (0.8, 0.25, 0.1), 0.3)}
    mats = {k: dataclasses.replace(v, name=k, node_tree=dataclasses.replace(
        v.node_tree, name=k)) for k, v in mats.items()}
    lts = [copy.deepcopy(lt) for lt in (default_lights() if lights is None else lights)]
    for lt in lts:
        lt.matrix_world = moved(lt.matrix_world)
    cam = Camera(matrix_world=moved(look_at((0.0, -4.5, 3.5), (0.0, 0.0, 0.3))))
    return SceneSnapshot(
        render=RenderSettings(resolution_x=resolution[0], resolution_y=resolution[1]),
        camera=cam, meshes={"grid": grid(6, size=2.0), "box": box_mesh()},
        materials=mats,
        instances=[Instance("Floor", "Floor", "grid", 1, matrix_world=moved(np.eye(4)),
                            materials=["Floor"]),
                   Instance("Box", "Box", "box", 2,
                            matrix_world=moved(translation(0.0, 0.0, 0.5, 0.5)),
                            materials=["Box"])],
        lights=lts, world=None if world is None else World(color=(1.0, 1.0, 1.0),
                                                           strength=world))


def bake_cache(scene: SceneSnapshot, path: str, ctx: Any, **options: Any) -> BakeResult:
    """Bake ``scene`` (spp 4 unless given) and write its cache directory at ``path``."""
    options.setdefault("spp", 4)
    result = bake(scene, BakeOptions(**options), ctx=ctx)
    write_bake(result, path)
    return result


def assert_cache_intact(path: str, scene_hash: str | None = None) -> BakeResult:
    """The cache at ``path`` loads, every checksum verifies, and (when given) it is the
    bake of ``scene_hash``: what "no loss of the cache" means here."""
    back = load_bake(path, scene_hash=scene_hash)
    assert back.manifest["files"], f"{path}: a cache without checksummed files"
    return back


class Reference:
    """The in-house reference of a bake, for whatever lights a session has now.

    Full, unspecialized shading of every shading sample (each material's lowered
    program, geometry inputs recomputed) with shadows ray-traced by the numpy tracer,
    gathered through the same IFB: the preview must equal it to floating-point
    precision.  Shading is linear in the lights, so each light configuration's colours
    are computed once and summed (the shadow geometry and geometry inputs are built once).
    """

    def __init__(self, result: BakeResult) -> None:
        from lightspeed.compiler.bake.baker import _geom_names
        from lightspeed.compiler.bake.geometry import geometry_inputs

        self.result = result
        self.tracer = CpuTracer.for_bake(result)
        self.points = shade.shading_points(result)
        self.geom = {}
        for mb in result.materials:
            a, b = mb.start, mb.start + mb.count
            self.geom[mb.name] = geometry_inputs(
                result.scene, result.instances, result.sample_instance[a:b],
                result.sample_triangle[a:b], result.sample_bary[a:b],
                _geom_names(mb.lowered))
        self._memo: dict[Any, np.ndarray] = {}

    def _colors(self, lights, vis, params, emission: bool) -> np.ndarray:
        from lightspeed.compiler.backends import numpy_backend as nb

        out = np.zeros((len(self.result.sample_triangle), 3))
        for mb in self.result.materials:
            a, b = mb.start, mb.start + mb.count
            if b > a:
                env = nb.Env(n=b - a, geom=self.geom[mb.name], params=params,
                             sample_index=np.arange(a, b))
                out[a:b] = nb.shade(mb.lowered, env, lights,
                                    [None if v is None else v[a:b] for v in vis],
                                    include_emission=emission,
                                    normals=self.points["Ng"][a:b])
        return out

    def image(self, session: Session) -> np.ndarray:
        """RGBA float32 reference image of ``session``'s current lights and inputs."""
        res = copy.copy(self.result)
        res.scene = dataclasses.replace(self.result.scene, lights=[
            session.light(n) for n in session.lights if n != shade.WORLD_LIGHT])
        params = dict(session.material_params)
        pkey = repr(sorted(params.items()))
        lights = shade.scene_lights(res.scene, session.light_samples, res.background,
                                    session.world_samples)
        by_name = {lt.name: lt for lt in res.scene.lights}
        total = self._memo.get(("emission", pkey))
        if total is None:
            total = self._memo[("emission", pkey)] = self._colors([], [], params, True)
        total = total.copy()
        for li in lights:
            lt = by_name.get(li.name)
            key = (li.name, repr(sorted(li.params.items())), li.samples, pkey,
                   None if lt is None else (lt.cast_shadow, repr(lt.receivers),
                                            repr(lt.blockers)))
            if key not in self._memo:
                vis = reference_visibility(res, [li], self.tracer, self.points)
                self._memo[key] = self._colors([li], vis, params, False)
            total += self._memo[key]
        return shade.gather(res, total)


def rel_error(img: np.ndarray, ref: np.ndarray) -> float:
    """max |img - ref| over RGB, relative to the reference's largest value."""
    scale = float(np.abs(ref[..., :3]).max())
    err = float(np.abs(img[..., :3].astype(np.float64) - ref[..., :3]).max())
    return err / scale if scale > 0 else err


def render_checked(session: Session, level: int = 3) -> np.ndarray:
    """Render ``level`` and check what every stress test checks: finite, and no pixel
    zeroed by the session's NaN/Inf guard (a zeroed pixel is still a bug)."""
    before = session.stats.get("nonfinite_pixels", 0)
    img = session.render(level).image
    assert session.stats.get("nonfinite_pixels", 0) == before == 0, \
        f"{session.stats.get('nonfinite_pixels')} pixels were NaN/Inf and zeroed"
    assert np.all(np.isfinite(img))
    return img


def write_failure_images(tag: str, **images: np.ndarray) -> str:
    """Write the images of a failing comparison (and their difference) as EXR files;
    returns the folder (under $LIGHTSPEED_TEST_OUT or /tmp)."""
    from lightspeed.compiler.imageio import write_image

    out = os.path.join(os.environ.get("LIGHTSPEED_TEST_OUT", "/tmp/lightspeed-stress"), tag)
    os.makedirs(out, exist_ok=True)
    names = list(images)
    for k, img in images.items():
        write_image(os.path.join(out, f"{k}.exr"), np.asarray(img, np.float32))
    if len(names) >= 2:
        a, b = images[names[0]], images[names[1]]
        write_image(os.path.join(out, "diff.exr"),
                    np.abs(np.asarray(a, np.float32) - np.asarray(b, np.float32)))
    return out


def assert_close_to_reference(img: np.ndarray, ref: np.ndarray, bound: float,
                              tag: str, what: Iterable[str] = ()) -> float:
    """Relative max error of ``img`` against ``ref`` within ``bound`` (images written
    on failure); returns the error."""
    err = rel_error(img, ref)
    if not err <= bound:
        where = write_failure_images(tag, new=img, reference=ref)
        raise AssertionError(f"{tag}: preview vs reference {err:.3g} > {bound:g} "
                             f"({', '.join(what)}); images in {where}")
    return err


def stress_settings(max_examples: int):
    """Hypothesis settings of the suite, seeded with this run's ``STRESS_SEED``: random
    per run (derandomize off), a fixed number of examples sized for CI, no deadline,
    the reproduction blob printed on failure (``@seed`` reproduces the whole run)."""
    from hypothesis import HealthCheck, Phase, seed, settings

    run_seed = int(os.environ.get("LIGHTSPEED_STRESS_SEED", "0"))
    # No shrinking: an example costs a render and a reference (~0.5 s), and shrinking a
    # failure would take minutes of CI; the failing example is printed (note) as drawn.
    conf = settings(max_examples=max_examples, derandomize=False, deadline=None,
                    print_blob=True, database=None,
                    phases=(Phase.explicit, Phase.reuse, Phase.generate),
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow, HealthCheck.data_too_large])

    def apply(test):
        return seed(run_seed)(conf(test))

    return apply


class Rig:
    """Fixture values handed to hypothesis tests, with a short ``repr``: hypothesis prints
    a failing example's arguments, and pretty-printing a bake (IR programs, arrays) takes
    minutes."""

    def __init__(self, **values: Any) -> None:
        self.__dict__.update(values)

    def __repr__(self) -> str:
        return f"Rig({', '.join(sorted(self.__dict__))})"
