"""Differential tests: ``dynamic(static(x), p) == full(x, p)`` on random IR graphs.

Hypothesis builds random material programs over the whole op set (closures, library ops
from ``nodelib.load_all()`` when any are registered, textures, casts, vectors, ints and
bools) and picks which material inputs are editable.  The unspecialized lowered program
shaded with numpy is the reference; the specialized pair (static program -> float32
channel cache -> dynamic program) must agree with it to rtol 1e-5.  Domains are guarded
(``sqrt(|x|)``, ``log(|x| + 0.5)``, bounded exponents...) so every value stays finite,
and the tests assert it for graphs without library ops (whose domains are their own;
there NaNs must match, ``equal_nan``).  The generator is
``tests/support/random_graphs.py``, shared with ``tests/compiler/test_glsl_backend.py``.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lightspeed.compiler import ir, lights, nodelib
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.ir import COLOR
from lightspeed.compiler.program import compile_material
from tests.support.random_graphs import MATERIAL, Case, Chooser, build_case, inputs, reference


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), seed=st.integers(0, 2**31 - 1))
def test_split_matches_full_shader(data, seed) -> None:
    case = build_case(Chooser(data))
    cm = compile_material(case.program, case.dynamic)
    values = {k: v for k, v in case.values.items() if k in cm.dynamic_params}
    n = 48
    geom, images = inputs(n, seed)
    full = reference(case, geom, images, values)
    if "lib" not in case.ops:  # library ops have their own domains (e.g. Voronoi exponent 0)
        assert np.all(np.isfinite(full)), "guarded domains must keep every value finite"
    # Bake: static program -> float32 channel cache (round trip through the packing).
    static = cm.bake(nb.Env(n=n, geom=geom, images=images))
    assert set(static) == set(cm.layout.names) | set(cm.bake_outputs)
    cache = cm.layout.pack(static, n)
    assert cache.dtype == np.float32 and cache.shape == (n, cm.layout.scalars)
    channels = cm.layout.unpack(cache)
    split = cm.shade(channels, n, case.lights, values,
                     normals=np.asarray(geom["N"], np.float32))
    scale = max(float(np.abs(full).max()), 1e-3)
    np.testing.assert_allclose(split, full, rtol=1e-5, atol=1e-6 * scale, equal_nan=True)
    # The dynamic program reads exactly the channels, never geometry or textures.
    assert set(cm.dynamic.channels()) == set(cm.layout.names)
    assert not {n.op for n in cm.dynamic.nodes} & ({"geom", "tex2d"} | ir.CLOSURE_OPS)
    assert set(cm.dynamic.params()) <= cm.dynamic_params


def test_generator_covers_the_op_table() -> None:
    """Over a fixed batch of cases the generator reaches every non-leaf op."""
    seen: set[str] = set()
    rng = np.random.default_rng(1)
    for _ in range(120):
        case = build_case(Chooser(rng=rng))
        cm = compile_material(case.program, case.dynamic)
        seen |= {n.op for n in cm.lowered.nodes} | {n.op for n in case.program.nodes}
    expected = {n for n, s in ir.OPS.items() if not s.leaf} - {"closure_none", "background"}
    if not nodelib.LIBRARY:
        expected -= {"lib", "extract"}
    assert expected - seen == set()


def test_demoted_inputs_still_match(monkeypatch) -> None:
    """A texture read at an editable coordinate is cache-required: the input is demoted
    and the preview equals the full shader at the input's value."""
    uvp = ir.param(f"{MATERIAL}.Map.Scale", ir.FLOAT, 1.5)
    rgba = ir.tex2d(ir.geom("uv:") * uvp, "rnd.png")
    col = ir.cast(ir.swizzle(rgba, "xyz"), COLOR)
    gain = ir.param(f"{MATERIAL}.Gain.In", ir.FLOAT, 0.5)
    prog = ir.surface_program(MATERIAL, ir.bsdf_diffuse(col * gain, ir.geom("N")))
    cm = compile_material(prog, [f"{MATERIAL}.Map.Scale", f"{MATERIAL}.Gain.In"])
    assert cm.dynamic_params == {f"{MATERIAL}.Gain.In"} and cm.warnings
    geom, images = inputs(16, 3)
    light = [nb.LightInstance(lights.point_light(), {"location": (0.0, 0.0, 4.0)})]
    case = Case(prog, [], {}, light)
    values = {f"{MATERIAL}.Gain.In": 0.8}
    full = reference(case, geom, images, values)
    chans = cm.layout.unpack(cm.layout.pack(cm.bake(nb.Env(16, geom, images=images)), 16))
    np.testing.assert_allclose(cm.shade(chans, 16, light, values,
                                        normals=np.asarray(geom["N"], np.float32)),
                               full, rtol=1e-6)
    assert math.isfinite(float(full.sum()))
