"""IR programs survive a JSON round trip structurally equal, and evaluate the same."""

from __future__ import annotations

import numpy as np

from lightspeed.compiler import ir, ir_json
from lightspeed.compiler.backends.numpy_backend import Env, evaluate
from lightspeed.compiler.lights import light_program_for
from lightspeed.compiler.program import compile_material


def _material() -> ir.Program:
    with ir.origin_scope("Mat", "Principled BSDF"):
        base = ir.param("Mat.Principled BSDF.Base Color", ir.COLOR, (0.8, 0.2, 0.1))
        n = ir.geom("N")
        spec = ir.bsdf_ggx(color=ir.color(1, 1, 1), N=n, alpha_x=ir.const(0.09),
                           fresnel="dielectric", ior=1.45)
        tint = ir.swizzle(ir.geom("uv:UVMap"), "xyx")
        surf = ir.closure_add(ir.bsdf_diffuse(color=base * ir.cast(tint, ir.COLOR), N=n), spec)
    return ir.surface_program("Mat", surface=surf)


def test_round_trip_is_structural_and_exact() -> None:
    cm = compile_material(_material(), dynamic=["Mat.Principled BSDF.Base Color"])
    for prog in (cm.lowered, cm.static, cm.dynamic, light_program_for("AREA")):
        back = ir_json.loads(ir_json.dumps(prog))
        assert back.output_names == prog.output_names
        assert all(a == b for (_, a), (_, b) in zip(back.outputs, prog.outputs))
        assert [n.origin for n in back.nodes] == [n.origin for n in prog.nodes]
    rng = np.random.default_rng(0)
    n = rng.normal(size=(8, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    env = Env(n=8, geom={"N": n, "I": n, "P": rng.random((8, 3)).astype(np.float32),
                         "uv:UVMap": rng.random((8, 3)).astype(np.float32)})
    a = evaluate(cm.static, env)
    b = evaluate(ir_json.loads(ir_json.dumps(cm.static)), env)
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))


def test_unknown_ops_are_refused() -> None:
    import pytest

    data = ir_json.program_to_json(light_program_for("SUN"))
    data["nodes"][0]["op"] = "os_system"
    with pytest.raises(ir.IRError, match="unknown op 'os_system'"):
        ir_json.program_from_json(data)
