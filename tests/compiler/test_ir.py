"""The shader IR: types, immutability, structural identity, builders and the validator."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

from lightspeed.compiler import ir
from lightspeed.compiler.backends import numpy_backend as nb


def _x() -> ir.Node:
    return ir.param("M.N.x", ir.FLOAT, 0.5)


def test_nodes_are_immutable_and_structurally_hashed() -> None:
    a = _x() * 2.0 + 1.0
    b = _x() * 2.0 + 1.0
    assert a is not b and a == b and hash(a) == hash(b)
    assert {a: 1}[b] == 1  # so CSE is a dict lookup
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.op = "sub"  # type: ignore[misc]
    assert _x() * 2.0 != _x() * 3.0


def test_origin_is_carried_but_not_part_of_identity() -> None:
    with ir.origin_scope("Mat", "Mix", "Fac") as org:
        a = _x() + 1.0
    b = _x() + 1.0
    assert a.origin == org and org.label() == "Mat.Mix.Fac"
    assert b.origin is None and a == b
    assert "Mat.Mix.Fac" in ir.node_label(a)


def test_constants_are_float32_and_keep_signed_zero_and_nan_distinct() -> None:
    assert ir.const_value(ir.const(0.1)) == float(np.float32(0.1))
    assert ir.const(0.0) != ir.const(-0.0)
    assert ir.const(float("nan")) == ir.const(float("nan"))  # compared by bits
    assert ir.const((1, 2, 3)).type == ir.VEC3
    assert ir.const((1, 2, 3), ir.COLOR).type == ir.COLOR
    assert ir.const(3).type == ir.INT and ir.const(True).type == ir.BOOL


def test_digest_is_stable_across_processes() -> None:
    code = ("from lightspeed.compiler import ir;"
            "print(ir.digest(ir.sin(ir.param('M.N.x', ir.FLOAT, 0.5)) * ir.geom('uv:UV')))")
    outs = set()
    for seed in ("1", "2"):
        env = dict(os.environ, PYTHONHASHSEED=seed)
        outs.add(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                text=True, check=True).stdout.strip())
    x = ir.param("M.N.x", ir.FLOAT, 0.5)
    assert outs == {ir.digest(ir.sin(x) * ir.geom("uv:UV"))}


def test_type_rules() -> None:
    v = ir.geom("N")
    assert (v * 2.0).type == ir.VEC3  # float broadcasts over a vector
    assert ir.dot(v, v).type == ir.FLOAT
    assert ir.swizzle(v, "zy").type == ir.VEC2
    assert ir.swizzle(ir.const((1, 2, 3), ir.COLOR), "zyx").type == ir.COLOR
    assert ir.component(v, 2).type == ir.FLOAT
    assert ir.lt(_x(), 1.0).type == ir.BOOL
    assert ir.geom("color_attr:Col").type == ir.VEC4
    assert ir.tex2d(ir.geom("uv:"), "img.png").type == ir.VEC4
    n = ir.cast(_x(), ir.INT)
    assert (n + 1).type == ir.INT  # an int constant next to an int node
    with pytest.raises(ir.IRTypeError):
        _ = v + ir.const((1, 2, 3), ir.COLOR)  # vec3 and color need a cast
    with pytest.raises(ir.IRTypeError):
        _ = n + 1.5  # int and float need a cast
    with pytest.raises(ir.IRTypeError):
        ir.sin(n)  # float-only op
    with pytest.raises(ir.IRTypeError):
        ir.cross(ir.geom("uv:") * 1.0, ir.const((1, 2)))
    with pytest.raises(ir.IRTypeError):
        ir.geom("nonsense")
    with pytest.raises(ir.IRTypeError):
        ir.cast(v, ir.FLOAT)
    with pytest.raises(ir.IRTypeError):
        ir.op("add", _x())  # arity


def test_closure_builders_check_signatures() -> None:
    n = ir.geom("N")
    g = ir.bsdf_ggx(color=ir.color(1, 1, 1), N=n, alpha_x=0.1, fresnel="f82_tint",
                    f0=ir.color(0.9, 0.6, 0.3), f82_tint=ir.color(1, 1, 1))
    assert g.type == ir.CLOSURE and g.attr("fresnel") == "f82_tint"
    aniso = ir.bsdf_ggx(ir.color(1, 1, 1), n, 0.1, ir.geom("tangent:UV"), 0.3, aniso=True)
    assert len(aniso.args) == 5
    with pytest.raises(ir.IRTypeError):
        ir.bsdf_ggx(color=ir.color(1, 1, 1), N=n, alpha_x=0.1, fresnel="dielectric")
    with pytest.raises(ir.IRTypeError):
        ir.bsdf_diffuse(color=ir.color(1, 1, 1), N=n, roughness=0.5)
    with pytest.raises(ir.IRTypeError):
        ir.bsdf_ggx(color=ir.color(1, 1, 1), N=n, alpha_x=0.1, fresnel="magic")
    mixed = ir.closure_mix(ir.bsdf_diffuse(ir.color(1, 0, 0), n), ir.holdout(), 0.5)
    assert ir.closure_scale(mixed, ir.color(1, 2, 3)).type == ir.CLOSURE


def test_programs_and_outputs() -> None:
    n = ir.geom("N")
    p = ir.surface_program("M", ir.bsdf_diffuse(ir.color(1, 1, 1), n), alpha=_x())
    assert p.output_names == ("surface", "alpha")
    assert set(p.params()) == {"M.N.x"}
    assert p.op_count() == 1  # the closure; leaves and constants are not ops
    with pytest.raises(ir.IRTypeError):
        ir.surface_program("M", _x())
    with pytest.raises(ir.IRError):
        ir.Program("M", (("a", _x()), ("a", _x())))
    text = ir.format_program(p)
    assert "bsdf_diffuse" in text and "out alpha" in text


def test_validator_accepts_built_programs_and_reports_every_problem() -> None:
    good = ir.Program("g", (("out", ir.sin(_x()) + ir.length(ir.geom("P"))),))
    ir.validate(good)
    x = _x()
    bad_type = ir.Node("add", ir.VEC3, (x, x))  # stored type disagrees with the rule
    bad_arity = ir.Node("sin", ir.FLOAT, (x, x))
    unknown = ir.Node("frobnicate", ir.FLOAT, (x,))
    clash = ir.param("M.N.x", ir.FLOAT, 0.25)  # same name, other default
    prog = ir.Program("b", (("a", bad_type), ("b", bad_arity), ("c", unknown), ("d", clash)))
    with pytest.raises(ir.ValidationError) as err:
        ir.validate(prog)
    text = "\n".join(err.value.problems)
    assert len(err.value.problems) == 4
    assert "stored type vec3" in text and "takes 1 arguments" in text
    assert "unknown op 'frobnicate'" in text and "defined twice" in text


def test_validator_checks_allowed_ops_and_lib_tuples() -> None:
    prog = ir.Program("d", (("x", ir.geom("P")),), ir.DYNAMIC)
    with pytest.raises(ir.ValidationError, match="not allowed"):
        ir.validate(prog, allow={"channel", "const"})
    tup = ir.Node("lib", ir.TUPLE, (), (("func", "nope"),))
    with pytest.raises(ir.ValidationError, match="lib tuple|unknown library"):
        ir.validate(ir.Program("t", (("x", tup),)))


def test_rewrite_and_substitute() -> None:
    x = _x()
    p = ir.Program("r", (("y", ir.sin(x) * ir.sin(x) + x),))
    q = ir.substitute(p, {x: ir.const(0.0)})
    assert all(n.op != "param" for n in q.nodes)
    counted = []
    ir.rewrite(p, lambda o, n: counted.append(n.op) or n)
    assert counted.count("sin") == 1  # structurally equal nodes are visited once


def test_numpy_backend_covers_every_non_closure_op() -> None:
    missing = {n for n in ir.OPS if n not in ir.CLOSURE_OPS} - set(nb.NUMPY_OPS)
    assert not missing


def test_numpy_evaluation_shapes_and_broadcast() -> None:
    n = 4
    env = nb.Env(n=n, geom={"N": np.tile([0.0, 0.0, 1.0], (n, 1)),
                            "uv:": np.zeros((n, 3))}, params={"M.N.x": 2.0})
    prog = ir.Program("e", (("v", ir.geom("N") * _x()), ("s", ir.dot(ir.geom("N"), ir.geom("N"))),
                            ("c", ir.const(1.5)), ("i", ir.cast(_x(), ir.INT) * 3)))
    out = nb.evaluate(prog, env)
    assert out["v"].shape == (n, 3) and np.all(out["v"][:, 2] == 2.0)
    assert out["s"].shape == (n,) and out["c"].shape == (n,)
    assert out["i"].dtype == np.int32 and np.all(out["i"] == 6)
    with pytest.raises(nb.EvaluationError, match="uv:UV"):
        nb.evaluate(ir.Program("m", (("u", ir.geom("uv:UV")),)), env)


def test_tex2d_numpy_interpolation_and_extension() -> None:
    img = np.zeros((2, 2, 4), np.float32)
    img[0, 0] = (1, 0, 0, 1)  # row 0 is v = 0
    img[0, 1] = (0, 1, 0, 1)
    img[1, 0] = (0, 0, 1, 1)
    img[1, 1] = (1, 1, 1, 1)
    uv = np.array([[0.25, 0.25, 0], [0.75, 0.25, 0], [0.5, 0.5, 0], [1.25, 0.25, 0]], np.float32)
    env = nb.Env(n=4, geom={"uv:": uv}, images={"im": img})

    def look(interp: str, ext: str) -> np.ndarray:
        p = ir.Program("t", (("c", ir.tex2d(ir.geom("uv:"), "im", interp, ext)),))
        return nb.evaluate(p, env)["c"]

    closest = look("Closest", "REPEAT")
    np.testing.assert_array_equal(closest[0], img[0, 0])
    np.testing.assert_array_equal(closest[1], img[0, 1])
    np.testing.assert_array_equal(closest[3], img[0, 0])  # repeat wraps u = 1.25
    lin = look("Linear", "EXTEND")
    np.testing.assert_allclose(lin[2], img.reshape(4, 4).mean(axis=0), atol=1e-6)
    assert look("Closest", "CLIP")[3].sum() == 0  # outside the image
    cubic = look("Cubic", "REPEAT")
    assert np.all(np.isfinite(cubic)) and np.allclose(cubic[:, 3], 1.0)
