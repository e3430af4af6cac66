"""Analysis passes on tiny IR: DCE, folding, CSE, dependence, force-static, split."""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler import ir, lights
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.nodelib import LIBRARY, LibFunc
from lightspeed.compiler.passes.bindparams import BindStaticParams
from lightspeed.compiler.passes.constfold import ConstFold
from lightspeed.compiler.passes.cse import CSE
from lightspeed.compiler.passes.dce import DeadCodeElimination
from lightspeed.compiler.passes.dependence import analyse
from lightspeed.compiler.passes.forcestatic import ForceStatic, cache_required
from lightspeed.compiler.passes.manager import (CompileError, CompileOptions, PassContext,
                                                PassManager, format_trail)
from lightspeed.compiler.passes.split import ChannelLayout, rebind_channels, split
from lightspeed.compiler.program import compile_material

X = "M.N.x"


def x() -> ir.Node:
    return ir.param(X, ir.FLOAT, 0.5)


def prog(**outs: ir.Node) -> ir.Program:
    return ir.Program("M", tuple(outs.items()), "lowered")


def run(p: ir.Program, *passes, dynamic=()) -> tuple[ir.Program, PassContext]:
    ctx = PassContext(dynamic=set(dynamic))
    return PassManager(passes).run(p, ctx), ctx


def test_dce_keeps_requested_outputs_and_records_the_dead() -> None:
    p = prog(a=ir.sin(ir.geom("uv:")), b=ir.cos(x()) + 1.0)
    out, ctx = run(p, DeadCodeElimination(keep=["b"]))
    assert out.output_names == ("b",)
    assert {n.op for n in out.nodes} == {"param", "cos", "const", "add"}
    assert [r.node.split(":")[0] for r in ctx.trail] == ["sin"]
    assert "not reachable" in ctx.trail[0].reason


def test_constfold_folds_with_the_backend_table() -> None:
    p = prog(y=ir.sin(ir.const(1.0)) * 2.0 + ir.geom("object_info:random"))
    out, ctx = run(p, ConstFold())
    expected = np.float32(np.sin(np.float32(1.0))) * np.float32(2.0)
    (folded,) = [n for n in out.nodes if n.op == "const"]
    assert ir.const_value(folded) == float(expected)
    assert len(ctx.trail) == 2 and all("folded" in r.reason for r in ctx.trail)


def test_constfold_exact_identities_only() -> None:
    g = ir.geom("object_info:random")
    out, _ = run(prog(a=g * 1.0, b=g / 1.0, c=g - 0.0, d=-(-g), e=g + 0.0,
                      f=ir.select(ir.const(True), g, ir.const(2.0))), ConstFold())
    for name in "abcdf":
        assert out.output(name) == g, name
    assert out.output("e").op == "add"  # x + 0 maps -0 to +0: not an identity
    vec = ir.geom("N")
    assert run(prog(v=ir.const(1.0) * vec), ConstFold())[0].output("v") == vec
    broad = run(prog(v=g * ir.const((1.0, 1.0, 1.0))), ConstFold())[0].output("v")
    assert broad.type == ir.VEC3 and broad.op == "mul"  # a broadcast changes the type


def test_constfold_keeps_ieee_results() -> None:
    out, _ = run(prog(y=ir.log(ir.const(-1.0)), z=ir.const(1.0) / ir.const(0.0)), ConstFold())
    assert np.isnan(ir.const_value(out.output("y")))
    assert ir.const_value(out.output("z")) == float("inf")


def test_cse_merges_duplicates_and_records_them() -> None:
    a = ir.sin(ir.geom("object_info:random")) * 2.0
    b = ir.sin(ir.geom("object_info:random")) * 2.0
    p = prog(y=a + b)
    out, ctx = run(p, CSE())
    y = out.output("y")
    assert y.args[0] is y.args[1]
    merged = [r for r in ctx.trail if "merged" in r.reason]
    assert len(merged) == 4  # the duplicate geom, const, sin and mul objects


def test_dependence_marks_what_reaches_dynamic_sources() -> None:
    g = ir.geom("N")
    e = ir.param("M.N.e", ir.FLOAT, 1.0)
    ls = ir.light_input("L")
    static = ir.dot(g, g) * x()
    dyn_param = static * e
    dyn_light = ir.dot(g, ls)
    p = prog(a=static, b=dyn_param, c=dyn_light)
    graph = analyse(p, {"M.N.e"})
    assert not graph.is_dynamic(static)
    assert graph.is_dynamic(dyn_param) and graph.is_dynamic(dyn_light)
    assert graph.dynamic_sources(dyn_param) == {"M.N.e"}
    assert graph.dynamic_sources(dyn_light) == {"light:L"}
    assert static in graph.static_nodes()
    lp = ir.param("energy", ir.FLOAT, 1.0, kind="light")
    assert analyse(prog(a=lp * 2.0), ()).is_dynamic(lp * 2.0)  # lights always dynamic


def test_bind_static_params() -> None:
    p = prog(y=x() * ir.param("M.N.e", ir.FLOAT, 1.0) + ir.param("k", ir.FLOAT, 3.0, "light"))
    out, ctx = run(p, BindStaticParams(), dynamic={"M.N.e"})
    assert set(out.params()) == {"M.N.e", "k"}
    assert len(ctx.trail) == 1 and "not marked editable" in ctx.trail[0].reason


@pytest.fixture()
def cpu_only_lib():
    """A registered LibFunc with no GPU implementation (removed afterwards)."""
    f = LibFunc("test_cpu_only", (("a", ir.FLOAT),), (("r", ir.FLOAT),),
                numpy=lambda a: (np.asarray(a, np.float32) * 3.0,), glsl="", gpu=False)
    LIBRARY[f.name] = f
    yield f
    del LIBRARY[f.name]


def test_force_static_demotes_editable_inputs_with_a_warning(cpu_only_lib) -> None:
    with ir.origin_scope("Mat", "Script"):
        (r,) = ir.lib_call("test_cpu_only", x())
    p = prog(y=r * ir.light_input("radiance"), z=x() + 1.0)
    assert cache_required(r.args[0], CompileOptions()) is not None
    ctx = PassContext(dynamic={X})
    out = ForceStatic().run(p, ctx)
    assert X not in ctx.dynamic and "M.N.x" not in out.params()
    assert len(ctx.warnings) == 1
    assert "Mat.Script" in ctx.warnings[0] and X in ctx.warnings[0]
    assert not ctx.analysis["dependence"].is_dynamic(out.output("z"))


def test_force_static_errors_on_light_dependent_cache_required(cpu_only_lib) -> None:
    with ir.origin_scope("Mat", "Script"):
        (r,) = ir.lib_call("test_cpu_only", ir.component(ir.light_input("L"), 0))
    with pytest.raises(CompileError, match="Mat.Script.*light:L"):
        ForceStatic().run(prog(y=r), PassContext())
    with ir.origin_scope("Mat", "Script"):
        (r,) = ir.lib_call("test_cpu_only", x())
    strict = PassContext(dynamic={X}, options=CompileOptions(demote_cache_required=False))
    with pytest.raises(CompileError, match="M.N.x"):
        ForceStatic().run(prog(y=r), strict)


def test_force_static_keeps_textures_static() -> None:
    t = ir.tex2d(ir.geom("uv:") * x(), "im.png")
    ctx = PassContext(dynamic={X})
    out = ForceStatic().run(prog(y=t), ctx)
    assert "M.N.x" not in out.params() and ctx.warnings
    ctx2 = PassContext()
    ForceStatic().run(prog(y=ir.tex2d(ir.geom("uv:"), "im.png")), ctx2)
    assert not ctx2.warnings and "computed at bake time" in ctx2.trail[0].reason


def _lowered_example() -> ir.Program:
    n = ir.geom("N")
    albedo = ir.cast(ir.swizzle(ir.geom("color_attr:Col"), "xyz"), ir.COLOR)
    direct = albedo * ir.maximum(ir.dot(n, ir.light_input("L")), 0.0) \
        * ir.param("M.N.gain", ir.FLOAT, 1.0) * ir.light_input("radiance")
    return prog(direct=direct, emission=ir.const((0.0, 0.0, 0.0)), P=ir.geom("P"),
                transparency=ir.const((0.0, 0.0, 0.0), ir.COLOR) + albedo * 0.0)


def test_split_caches_exactly_the_static_values_the_dynamic_part_reads() -> None:
    p = _lowered_example()
    ctx = PassContext(dynamic={"M.N.gain"})
    res = split(p, analyse(p, ctx.dynamic), ctx)
    assert sorted(res.layout.names) == ["cast", "geom.N", "geom.P"]
    assert [c.size for c in res.layout.channels] == [3, 3, 3] and res.layout.scalars == 9
    assert [c.offset for c in res.layout.channels] == [0, 3, 6]
    assert res.static.output_names == res.layout.names + ("transparency",)
    assert res.bake_outputs == ("transparency",)
    assert set(res.dynamic.channels()) == set(res.layout.names)
    assert {n.op for n in res.dynamic.nodes} <= {"channel", "const", "param", "light", "dot",
                                                  "max", "mul"}
    assert res.dynamic.output("emission").op == "const"  # constants are not channels
    assert any("cached as channel" in r.reason for r in ctx.trail)


def test_split_bake_output_depending_on_editable_input_uses_its_value() -> None:
    alpha = ir.param("M.N.alpha", ir.FLOAT, 0.25)
    p = prog(direct=ir.const((0.0, 0.0, 0.0), ir.COLOR), P=ir.geom("P"), alpha=alpha * 2.0)
    ctx = PassContext(dynamic={"M.N.alpha"})
    res = split(p, analyse(p, ctx.dynamic), ctx)
    assert "alpha" in res.static.output_names and not res.static.params()
    assert ctx.warnings and "alpha" in ctx.warnings[0]


def test_layout_pack_unpack_round_trip_and_json() -> None:
    layout = ChannelLayout.of([("a", ir.VEC3, ""), ("b", ir.FLOAT, ""), ("c", ir.INT, ""),
                               ("d", ir.BOOL, "")])
    vals = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.array([0.5, 1.5]),
            "c": np.array([3, -4]), "d": np.array([True, False])}
    for storage in ("sample_major", "channel_major"):
        packed = layout.pack(vals, 2, storage)
        assert packed.shape == ((2, 6) if storage == "sample_major" else (6, 2))
        back = layout.unpack(packed, storage)
        for k, v in vals.items():
            np.testing.assert_array_equal(back[k], v)
    assert ChannelLayout.from_json(layout.to_json()) == layout


def test_rebind_channels_constant_and_duplicate_channels() -> None:
    layout = ChannelLayout.of([("a", ir.FLOAT, ""), ("b", ir.FLOAT, ""), ("c", ir.FLOAT, "")])
    a, b, c = (ir.channel(k, ir.FLOAT) for k in "abc")
    dyn = ir.Program("d", (("direct", ir.cast(a * b + c * ir.light_input("visibility"),
                                              ir.COLOR)),), ir.DYNAMIC)
    out, new = rebind_channels(dyn, layout, constants={"a": 2.0}, aliases={"c": "b"})
    assert new.names == ("b",)
    env = nb.Env(n=1, channels={"b": np.array([3.0])},
                 light={"visibility": np.array([0.5], np.float32)})
    assert nb.evaluate(out, env)["direct"][0, 0] == pytest.approx(2 * 3 + 3 * 0.5)


def test_trail_debug_output(monkeypatch, capsys) -> None:
    monkeypatch.setenv("LIGHTSPEED_DEBUG_PASSES", "1")
    n = ir.geom("N")
    p = ir.surface_program("Dbg", ir.bsdf_diffuse(ir.color(0.5, 0.5, 0.5) * 2.0, n))
    cm = compile_material(p)
    err = capsys.readouterr().err
    assert "[constfold]" in err and "[split]" in err
    assert format_trail(cm.trail).count("\n") + 1 == len(cm.trail)
    monkeypatch.delenv("LIGHTSPEED_DEBUG_PASSES")
    compile_material(p)
    assert capsys.readouterr().err == ""


def test_pass_manager_validates_between_passes() -> None:
    class Breaker:
        name = "breaker"

        def run(self, program, ctx):
            bad = ir.Node("add", ir.VEC3, (x(), x()))
            return program.with_outputs([("y", bad)])

    with pytest.raises(ir.ValidationError, match="after pass 'breaker'"):
        run(prog(y=x()), Breaker())


def test_compile_material_pipeline_and_warnings() -> None:
    n = ir.geom("N")
    with ir.origin_scope("Mat", "Diffuse"):
        col = ir.param("Mat.Diffuse.Color", ir.COLOR, (0.8, 0.2, 0.1))
        surf = ir.closure_mix(ir.bsdf_diffuse(col, n), ir.emission(ir.color(1, 1, 1)),
                              ir.param("Mat.Mix.Fac", ir.FLOAT, 0.25))
    p = ir.surface_program("Mat", surf)
    cm = compile_material(p, dynamic=["Mat.Diffuse.Color", "Mat.Nope"])
    assert cm.dynamic_params == frozenset({"Mat.Diffuse.Color"})
    assert any("Mat.Nope" in w for w in cm.warnings)
    assert set(cm.dynamic.params()) == {"Mat.Diffuse.Color"}
    assert cm.dynamic.output("emission").op == "const"  # 0.25 * white, folded
    assert ir.const_value(cm.dynamic.output("emission")) == (0.25, 0.25, 0.25)
    static_only = compile_material(p)
    assert not static_only.dynamic.params()
    assert static_only.layout.scalars < cm.layout.scalars + 3


def test_light_programs_validate_and_fold() -> None:
    from lightspeed.compiler.program import compile_light

    for build in lights.LIGHT_BUILDERS.values():
        lp = build()
        ir.validate(lp)
        assert set(ir.LIGHT_OUTPUTS) <= set(lp.output_names) <= \
            set(ir.LIGHT_OUTPUTS) | set(ir.IRRADIANCE_OUTPUTS) | set(ir.MIS_OUTPUTS)
        assert compile_light(lp).op_count() <= lp.op_count()


def test_passes_tiny_ir_in_expected_ir_out() -> None:
    """Each pass on a tiny program yields exactly the expected program."""
    g = ir.geom("object_info:random")
    folded, _ = run(prog(y=(ir.const(2.0) * 3.0) * g + ir.sin(g) * 1.0), ConstFold())
    assert folded.output("y") == ir.const(6.0) * g + ir.sin(g)
    a, b = ir.cos(g) * g, ir.cos(g) * g
    merged, _ = run(prog(y=a - b), CSE())
    assert merged.output("y") == a - a and merged.output("y").args[0] is \
        merged.output("y").args[1]
    dead, _ = run(prog(y=g, z=ir.exp(g)), DeadCodeElimination(keep=["z"]))
    assert dead.outputs == (("z", ir.exp(g)),)
    bound, _ = run(prog(y=x() * g), BindStaticParams())
    assert bound.output("y") == ir.const(0.5) * g
    t = ir.tex2d(ir.vec2(x(), g), "im.png")
    ctx = PassContext(dynamic={X})
    demoted = ForceStatic().run(prog(y=t), ctx)
    assert demoted.output("y") == ir.tex2d(ir.vec2(ir.const(0.5), g), "im.png")
