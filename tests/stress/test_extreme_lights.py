"""Extreme light parameters through a relighting session, both backends.

Energy 1e-6 to 1e9 W, radius 0 to 1e3 m, spot size 1 to 180 degrees, area size 0 to
1e3 m, sun angle 0 to 180 degrees, lights at grazing angles over the floor, inside the
closed box, touching the box or the floor, or exactly at a shading sample.  Each edit is
rendered by a numpy and a GL session of one bake and checked against the in-house
reference with the same lights:

* finite output, and no pixel zeroed by the session's NaN guard;
* preview vs reference: max |error| <= 1e-4 x image max (DESIGN.md's bar: specialisation,
  caching and the light cache lose nothing, whatever the light); on GL, all pixels but
  those one shading sample reaches (an isolated shadow-ray tie between the GPU's and
  numpy's rays, see ``_gl_error``);
* the cache still loads and its checksums verify.

The edited light is put back afterwards, so the next example patches the light cache
again (subtract the extreme configuration, add the old one).
"""

from __future__ import annotations

import itertools
import math
import os

import numpy as np
import pytest
from hypothesis import given, note
from hypothesis import strategies as st

from lightspeed.compiler.scene import Light
from lightspeed.runtime.session import Session

from tests.support import stresslib as sl

BOUND = sl.REFERENCE_BAR  # preview vs reference, relative to the image max
TIE_SAMPLES = 1  # GL only: shading samples a shadow-ray tie may change (see _gl_error)
worst: dict[str, float] = {}
_serial = itertools.count()


@pytest.fixture(scope="module")
def rig(tmp_path_factory, gl_ctx):
    """One bake of the four-light scene, a numpy and a GL session, and its reference."""
    path = str(tmp_path_factory.mktemp("lights") / "cache")
    result = sl.bake_cache(sl.stress_scene(), path, gl_ctx)
    sessions = {"numpy": Session(path, backend="numpy"),
                "gl": Session(path, backend="gl", ctx=gl_ctx)}
    ref = sl.Reference(result)
    yield sl.Rig(path=path, result=result, sessions=sessions, ref=ref, gl_ctx=gl_ctx)
    for s in sessions.values():
        s.release()
    print(f"\nworst preview vs reference over extreme lights: {worst}")


def _log(lo: float, hi: float):
    """Log-uniform floats in [10**lo, 10**hi], the end points included often."""
    return st.one_of(st.sampled_from([10.0 ** lo, 10.0 ** hi]),
                     st.floats(lo, hi).map(lambda e: 10.0 ** e))


def _direction(kind: str, draw) -> np.ndarray:
    if kind == "grazing":  # almost parallel to the floor
        a = draw(st.floats(0, 2 * math.pi))
        return np.array([math.cos(a), math.sin(a), -draw(_log(-6, -2))])
    v = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    v[2] -= 0.5  # mostly downwards, but any direction can come
    return v if np.linalg.norm(v) > 1e-3 else np.array([0.0, 0.0, -1.0])


@st.composite
def light_edits(draw, points: np.ndarray):
    """(light name or a new light's type, properties to set) with extreme values."""
    target = draw(st.sampled_from(["Key", "Spot", "Panel", "Sun", "POINT", "SPOT", "AREA",
                                   "SUN"]))
    ltype = {"Key": "POINT", "Spot": "SPOT", "Panel": "AREA", "Sun": "SUN"}.get(target,
                                                                               target)
    place = draw(st.sampled_from(["free", "grazing", "inside", "touching_box",
                                  "touching_floor", "at_sample"]))
    if place == "free":
        loc = [draw(st.floats(-3, 3)), draw(st.floats(-3, 3)), draw(st.floats(0.05, 5))]
    elif place == "grazing":  # just above the floor plane, off its edge
        a = draw(st.floats(0, 2 * math.pi))
        r = draw(st.floats(2.2, 6))
        loc = [r * math.cos(a), r * math.sin(a), draw(_log(-6, -1))]
    elif place == "inside":  # inside the closed box (-0.5..0.5, -0.5..0.5, 0..1)
        loc = [draw(st.floats(-0.45, 0.45)), draw(st.floats(-0.45, 0.45)),
               draw(st.floats(0.05, 0.95))]
    elif place == "touching_box":  # on one of its faces
        loc = [draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.5, 0.5)), 1.0]
        axis = draw(st.integers(0, 2))
        loc[axis] = 1.0 if axis == 2 else draw(st.sampled_from([-0.5, 0.5]))
    elif place == "touching_floor":
        loc = [draw(st.floats(-2, 2)), draw(st.floats(-2, 2)), 0.0]
    else:  # exactly at a shading sample: distance 0
        loc = [float(x) for x in points[draw(st.integers(0, len(points) - 1))]]
    props = {"energy": draw(_log(-6, 9)), "color": tuple(draw(st.floats(0, 1))
                                                         for _ in range(3))}
    d = _direction("grazing" if place == "grazing" and draw(st.booleans()) else "any", draw)
    m = sl.look_at(loc, np.asarray(loc) + d)
    props["matrix_world"] = m
    if ltype in ("POINT", "SPOT"):
        props["radius"] = draw(st.one_of(st.just(0.0), _log(-6, 3)))
        props["use_soft_falloff"] = draw(st.booleans())
    if ltype == "SPOT":
        props["spot_size"] = math.radians(draw(st.one_of(st.sampled_from([1.0, 180.0]),
                                                         st.floats(1.0, 180.0))))
        props["spot_blend"] = draw(st.floats(0, 1))
    if ltype == "AREA":
        props["shape"] = draw(st.sampled_from(["SQUARE", "RECTANGLE", "DISK", "ELLIPSE"]))
        props["size"] = draw(st.one_of(st.just(0.0), _log(-6, 3)))
        props["size_y"] = draw(st.one_of(st.just(0.0), _log(-6, 3)))
    if ltype == "SUN":
        props["angle"] = math.radians(draw(st.one_of(st.sampled_from([0.0, 180.0]),
                                                     st.floats(0.0, 180.0))))
    props["cast_shadow"] = draw(st.booleans()) if draw(st.integers(0, 3)) == 0 else True
    return target, ltype, place, props


def _gl_error(img: np.ndarray, ref: np.ndarray, ifb) -> float:
    """The GL preview's error, ignoring an isolated shadow-ray tie.

    The GPU shadow tracer equals the numpy one given the same ray, but a light sample's
    direction can differ by an ulp between GLSL and numpy, and a ray that grazes an
    edge shared by two triangles (or ends within rounding of a face: a light touching
    the box) is blocked by one and slips through the other (Moller-Trumbore is not
    watertight).  Such a tie flips one light sample at one shading sample, rarely (seen
    once in ~150 extreme examples), and changes every pixel that sample's footprint
    reaches: up to 16 here (it was 4 pixels until a 1e9 W light touching the box put
    one flipped ray at its brightest sample: 10 pixels off, the visibility arrays
    differing in exactly that one entry).  So GL is held to the bar outside the
    footprints of the ``TIE_SAMPLES`` shading samples that explain the worst pixels
    (``ifb``: the bake's indirect framebuffer); numpy, the definition, shares the
    reference's tracer and is held to it everywhere.
    """
    d = np.abs(img[..., :3].astype(np.float64) - ref[..., :3]).max(axis=2).reshape(-1)
    d = d / max(float(np.abs(ref[..., :3]).max()), 1e-300)
    offsets = np.asarray(ifb.offsets, np.int64)
    pixel = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    sample = np.asarray(ifb.sample, np.int64)
    for _ in range(TIE_SAMPLES):
        worst = int(np.argmax(d))
        if d[worst] <= BOUND:
            break
        # Of the samples in the worst pixel, the one whose footprint leaves the least.
        best = None
        for smp in np.unique(sample[offsets[worst]:offsets[worst + 1]]):
            rest = d.copy()
            rest[pixel[sample == smp]] = 0.0
            if best is None or rest.max() < best.max():
                best = rest
        if best is None:
            break
        d = best
    return float(d.max())


def _fresh(path: str, session: Session, backend: str, gl_ctx) -> np.ndarray:
    """Level 3 of a new session given ``session``'s current lights."""
    s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
    try:
        for name in session.lights:
            if name not in s.lights:
                s.add_light(session.light(name))
        for name in list(s.lights):
            if name not in session.lights:
                s.remove_light(name)
            elif name != "World":
                lt = session.light(name)
                _restore(s, name, lt)
        return s.render(3).image
    finally:
        s.release()


def _restore(s: Session, name: str, old: Light) -> None:
    s.set_light(name, color=old.color, energy=old.energy, matrix_world=old.matrix_world,
                radius=old.radius, spot_size=old.spot_size, spot_blend=old.spot_blend,
                size=old.size, size_y=old.size_y, shape=old.shape, angle=old.angle,
                cast_shadow=old.cast_shadow, use_soft_falloff=old.use_soft_falloff)


@sl.stress_settings(max_examples=50)
@given(data=st.data())
def test_extreme_lights_stay_finite_and_match_the_reference(rig, data) -> None:
    path, result, sessions, ref = rig.path, rig.result, rig.sessions, rig.ref
    target, ltype, place, props = data.draw(light_edits(ref.points["P"]))
    note(f"{target} ({ltype}) {place}: {props}")
    if os.environ.get("LIGHTSPEED_STRESS_TRACE"):  # every example, to replay a sequence
        print(f"EDIT {target!r}, {ltype!r}, {place!r}, "
              f"{ {**props, 'matrix_world': props['matrix_world'].tolist()}!r}")
    added = target not in sessions["numpy"].lights
    # A fresh name each time: re-adding a just-removed name is a known session bug
    # (test_a_light_re_added_under_its_old_name_gets_new_shadows).
    name = f"New{ltype}{next(_serial)}" if added else target
    olds = {be: None if added else s.light(name) for be, s in sessions.items()}
    try:
        for s in sessions.values():
            if added:
                s.add_light(Light(name, type=ltype))
            s.set_light(name, **props)
        reference = ref.image(sessions["numpy"])
        assert np.all(np.isfinite(reference)), "the reference itself is not finite"
        for be, s in sessions.items():
            img = sl.render_checked(s, 3)
            sl.render_checked(s, 0)  # the coarse level goes through the same path
            err = sl.rel_error(img, reference)
            if be == "gl":
                worst["gl-all-pixels"] = max(worst.get("gl-all-pixels", 0.0), err)
                err = _gl_error(img, reference, rig.result.ifb)
            if not err <= BOUND:  # tell a stale session apart from a wrong light
                fresh = _fresh(path, s, be, rig.gl_ctx)
                sl.assert_close_to_reference(
                    img, reference, BOUND, f"lights-{be}",
                    [f"{target} {place}", f"a fresh session with the same lights is off "
                     f"by {sl.rel_error(fresh, reference):.3g}"])
            worst[be] = max(worst.get(be, 0.0), err)
    finally:  # the next example starts from the scene's lights again
        for be, s in sessions.items():
            if added and name in s.lights:
                s.remove_light(name)
            elif not added:
                _restore(s, name, olds[be])
    sl.assert_cache_intact(path, result.scene.content_hash())


def test_a_light_exactly_at_a_shading_sample_is_finite(rig) -> None:
    """Distance 0 between a point light and a shading point, radius 0: the 1/d^2 falloff
    must not make NaN or Inf (Cycles clamps the distance; so must we)."""
    path, result, sessions, ref = rig.path, rig.result, rig.sessions, rig.ref
    p = [float(x) for x in ref.points["P"][len(ref.points["P"]) // 2]]
    for s in sessions.values():
        old = s.light("Key")
        s.set_light("Key", location=p, radius=0.0, energy=1e9)
        sl.render_checked(s, 3)
        _restore(s, "Key", old)


def test_an_edge_on_area_light_through_a_shading_sample_matches_the_reference(rig) -> None:
    """A 1000 m x 3 um rectangle whose plane holds a shading sample: the corners'
    cosines there are float32 noise of either sign, and the bilinear warp must not be
    steered by it (GL was 0.398 off the reference before ``WARP_COS_EPSILON``)."""
    m = np.array([[0.19982029, 0.88988148, -0.41010096, -1 / 3],  # as hypothesis drew it
                  [-0.97983256, 0.18147629, -0.08363316, -1 / 3],
                  [0.0, 0.41854188, 0.9081975, 1.0], [0.0, 0.0, 0.0, 1.0]])
    _check_added_light(rig, "AREA", "edge-on", energy=1115.9, color=(1.0, 0.114, 0.407),
                       matrix_world=m, shape="RECTANGLE", size=1000.0, size_y=2.8e-6)


def test_a_light_re_added_under_its_old_name_gets_new_shadows(rig) -> None:
    s = Session(rig.path, backend="numpy")  # its own: the bug leaves a session stale
    s.add_light(Light("Again", type="SUN", energy=2.0,
                      matrix_world=sl.look_at((1.0, 0.0, 0.3), (0.0, 0.0, 0.0))))
    try:
        sl.render_checked(s, 3)
        s.remove_light("Again")
        s.add_light(Light("Again", type="SUN", energy=2.0,
                          matrix_world=sl.look_at((0.0, 0.0, 1.0), (0.01, 0.0, 0.0))))
        img = sl.render_checked(s, 3)
        sl.assert_close_to_reference(img, rig.ref.image(s), BOUND, "lights-readded")
    finally:
        s.release()


def test_a_bright_light_touching_the_box_is_one_tie_at_most(rig) -> None:
    """A 1e9 W point light of radius 0.23 mm on the box's face (as hypothesis drew it,
    seed 752561400): GL and numpy rays differ at one light sample of one shading
    sample, whose footprint covers 10 pixels off by up to 0.42 % of the image max; outside
    it GL meets the bar, and numpy meets it everywhere."""
    m = np.array([[1.0, 0.0, 0.0, -0.5], [0.0, 1.0, 0.0, 0.48596611],
                  [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
    _check_added_light(rig, "POINT", "touching", energy=1e9, color=(0.3986, 0.0016, 0.9451),
                       matrix_world=m, radius=0.00023504740596339767, use_soft_falloff=False)


def _check_added_light(rig, ltype: str, tag: str, **props) -> None:
    """Add a light of ``ltype`` with ``props`` to both sessions, hold level 3 to the
    reference (GL outside one shadow-ray tie: :func:`_gl_error`), then remove it."""
    sessions, ref = rig.sessions, rig.ref
    name = f"New{ltype}{next(_serial)}"
    try:
        for s in sessions.values():
            s.add_light(Light(name, type=ltype))
            s.set_light(name, **props)
        reference = ref.image(sessions["numpy"])
        for be, s in sessions.items():
            img = sl.render_checked(s, 3)
            err = (_gl_error(img, reference, rig.result.ifb)
                   if be == "gl" else sl.rel_error(img, reference))
            if not err <= BOUND:
                sl.assert_close_to_reference(img, reference, BOUND, f"{tag}-{be}")
    finally:
        for s in sessions.values():
            s.remove_light(name)
