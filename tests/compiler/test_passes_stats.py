"""Specialization statistics (paper Figures 4/5) for a material and light combinations."""

from __future__ import annotations

import json

from lightspeed.compiler import ir, lights
from lightspeed.compiler.program import compile_material
from lightspeed.compiler.stats import format_table, material_stats


def _material() -> ir.Program:
    n = ir.geom("N")
    with ir.origin_scope("Plastic", "BSDF"):
        base = ir.param("Plastic.BSDF.Base Color", ir.COLOR, (0.8, 0.1, 0.1))
        rough = ir.param("Plastic.BSDF.Roughness", ir.FLOAT, 0.3)
        surf = ir.closure_add(
            ir.bsdf_diffuse(base, n),
            ir.bsdf_ggx(ir.color(1, 1, 1), n, rough * rough, fresnel="dielectric", ior=1.5))
    return ir.surface_program("Plastic", surf)


def test_stats_count_ops_channels_and_glsl() -> None:
    fixed = compile_material(_material())
    editable = compile_material(_material(), ["Plastic.BSDF.Roughness"])
    rows = []
    for cm in (fixed, editable):
        for progs in ([lights.point_light()], [lights.spot_light(), lights.area_light()]):
            s = material_stats(cm, progs)
            assert s.ops_dynamic == cm.dynamic.op_count() > 0
            assert s.ops_static == cm.static.op_count()
            assert s.ops_total == cm.optimized.op_count()
            assert s.ops_lights == sum(p.op_count() for p in progs)
            assert s.channel_scalars == cm.layout.scalars and s.glsl_lines > 20
            rows.append(s)
    # Editing the roughness moves view-dependent GGX terms from the cache to the GPU.
    assert rows[2].ops_dynamic > rows[0].ops_dynamic
    assert rows[2].dynamic_params == 1 and rows[0].dynamic_params == 0
    assert rows[1].glsl_chars > rows[0].glsl_chars  # two light types
    table = format_table([rows[0].with_compression(7, 5)] + rows[1:])
    assert "Plastic" in table and "POINT" in table and "SPOT+AREA" in table
    d = json.loads(json.dumps(rows[0].with_compression(7, 5).to_dict()))
    assert d["varying_scalars"] == 7 and d["lights"] == ["POINT"]


def test_baked_material_stats_report_what_the_bake_cached_and_compressed(gl_ctx) -> None:
    from lightspeed.compiler.bake.baker import BakeOptions, bake
    from lightspeed.compiler.stats import baked_material_stats

    from tests.support.synthetic import scene

    sc = scene()
    result = bake(sc, BakeOptions(spp=1, dynamic=("Box.Principled BSDF.Roughness",)),
                  ctx=gl_ctx)
    progs = [lights.light_program_for(t) for t in sorted({lt.type for lt in sc.lights})]
    rows = [baked_material_stats(m, progs) for m in result.materials]
    for s, m in zip(rows, result.materials):
        assert s.material == m.name and s.lights == tuple(sorted({lt.type for lt in sc.lights}))
        assert s.ops_total == m.lowered.op_count() and s.ops_static == m.static.op_count()
        assert s.ops_dynamic == m.dynamic.op_count() > 0 and s.glsl_lines > 20
        assert s.channel_scalars == m.compression.scalars_dynamic
        assert (s.varying_scalars, s.unique_scalars) == (m.compression.scalars_varying,
                                                         m.compression.scalars_unique)
        assert s.unique_scalars <= s.varying_scalars <= s.channel_scalars
    box = next(s for s in rows if s.material == "Box")
    assert box.dynamic_params == 1
    assert "Box" in format_table(rows)
