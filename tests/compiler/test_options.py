"""The one bake-options schema: complete, checked, and what the CLI and the service obey.

For every numeric option a value just outside its range is refused by ``BakeOptions``,
by the service's validation and by the command line, all with the same range text.
"""

from __future__ import annotations

import math

import pytest

from lightspeed.cli.common import bake_options as cli_bake_options
from lightspeed.cli.main import build_parser
from lightspeed.compiler.bake.baker import BakeError, BakeOptions as BakerBakeOptions, bake
from lightspeed.compiler.bake.cache import options_hash
from lightspeed.compiler.bake.options import (SCHEMA, SPECS, BakeOptions, OptionError, Range,
                                              artist_options, check_options)
from lightspeed.compiler.bake.raster import RasterError, check_target_size, target_size_limits
from lightspeed.compiler.service.job import bake_options as job_bake_options
from lightspeed.compiler.service.server import OPTION_FIELDS, RequestError, validate_options

from tests.support.synthetic import scene as synthetic_scene

#: BakeOptions().to_json() before the schema: the options hash of existing caches.
OLD_DEFAULTS = {"spp": 16, "shading_rate": 1.0, "max_layers": 8, "opacity_threshold": 0.996,
                "seed": 0, "dynamic": [], "resolution": None, "half_channels": False,
                "compress": True, "memory_budget_mb": 1024.0, "ifb_min_weight": 1e-4,
                # Issue #14: content-adaptive dicing and adaptive antialiasing change
                # the bake, so caches baked before them must not match the default
                # (their hash differs).
                "detail_tolerance": 0.1, "adaptive_spp": 64}
NUMERIC = [s for s in SCHEMA if s.kind in ("int", "float", "resolution")]


def _just_outside(spec) -> list[float]:
    """The nearest refused values below and above the range."""
    r = spec.range
    if spec.kind in ("int", "resolution"):
        return [int(r.lo) - 1, int(r.hi) + 1]
    lo = r.lo if r.lo_open else math.nextafter(r.lo, -math.inf)
    hi = r.hi if r.hi_open else math.nextafter(r.hi, math.inf)
    return [lo, hi]


def _cli_error(capsys, flag: str, text: str) -> str:
    """stderr of ``lightspeed bake S -o C FLAG TEXT``, which must exit 2."""
    with pytest.raises(SystemExit) as exit_:
        # FLAG=TEXT: argparse takes "-5e-324" for a flag otherwise.
        build_parser().parse_args(["bake", "s.lssnap", "-o", "c", f"{flag}={text}"])
    assert exit_.value.code == 2
    return capsys.readouterr().err


def test_every_field_is_declared_completely() -> None:
    flags = [s.flag for s in SCHEMA]
    assert len(set(flags)) == len(flags)
    for spec in SCHEMA:
        assert spec.name and spec.kind and spec.help and spec.label, spec
        assert spec.flag.startswith("--") and spec.dest.isidentifier(), spec
        assert isinstance(spec.type, type)
        if spec.kind in ("int", "float", "resolution"):
            assert isinstance(spec.range, Range), spec.name
        assert spec.check(spec.default) == spec.default  # the default is in range
        assert getattr(BakeOptions(), spec.name) == spec.default
    # The baker's name for it is the schema's class.
    assert BakerBakeOptions is BakeOptions
    assert {s.name for s in artist_options()} >= {"spp", "shading_rate", "max_layers",
                                                  "opacity_threshold", "seed",
                                                  "half_channels", "memory_budget_mb"}


def test_defaults_and_options_hash_are_unchanged() -> None:
    assert BakeOptions().to_json() == OLD_DEFAULTS
    assert options_hash(BakeOptions().to_json()) == options_hash(OLD_DEFAULTS)
    # light_edges off bakes what caches before it baked: it stays out of the hash.
    on = BakeOptions(light_edges=True).to_json()
    assert on["light_edges"] is True and options_hash(on) != options_hash(OLD_DEFAULTS)
    assert BakeOptions.from_json(on).light_edges
    # Normalised on construction: equal options hash equally, however they were written.
    a = BakeOptions(shading_rate=1, dynamic=["B.N.I", "A.N.I"], resolution=[32, 18])
    b = BakeOptions(shading_rate=1.0, dynamic=("A.N.I", "B.N.I"), resolution=(32, 18))
    assert options_hash(a.to_json()) == options_hash(b.to_json())


@pytest.mark.parametrize("kw,message", [
    ({"spp": -3}, "spp: -3 is outside 1..4096"),
    ({"spp": 0}, "spp: 0 is outside 1..4096"),
    ({"shading_rate": -1.0}, "shading_rate: -1 is outside [0, 64]"),
    ({"shading_rate": math.nan}, "shading_rate: nan is outside [0, 64]"),
    ({"opacity_threshold": 0.0}, "opacity_threshold: 0 is outside (0, 1]"),
    ({"memory_budget_mb": 0.0}, "memory_budget_mb: 0 is outside (0, 1048576]"),
    ({"ifb_min_weight": 0.5}, "ifb_min_weight: 0.5 is outside [0, 0.1]"),
    ({"max_layers": 65}, "max_layers: 65 is outside 1..64"),
    ({"seed": -1}, "seed: -1 is outside 0..2147483647"),
    ({"resolution": (100000, 100000)}, "resolution[0]: 100000 is outside 1..65536"),
    ({"resolution": (32, 0)}, "resolution[1]: 0 is outside 1..65536"),
    ({"resolution": (32,)}, "resolution: expected [width, height] or null"),
    ({"spp": 4.0}, "spp: expected an integer, got 4.0"),
    ({"spp": True}, "spp: expected an integer, got True"),
    ({"shading_rate": "1"}, "shading_rate: expected a number, got '1'"),
    ({"half_channels": 1}, "half_channels: expected true or false, got 1"),
    ({"dynamic": ("Roughness",)}, "dynamic[0]: 'Roughness' is not \"Material.Node.Input\""),
])
def test_bake_options_refuse_bad_values_by_name(kw, message) -> None:
    with pytest.raises(OptionError) as err:
        BakeOptions(**kw)
    assert str(err.value).startswith(message), str(err.value)
    assert isinstance(err.value, ValueError) and err.value.option == message.split(":")[0]


def test_a_field_changed_after_construction_is_checked_by_the_bake(gl_ctx) -> None:
    opts = BakeOptions(spp=2, resolution=(16, 8))
    opts.spp = -3
    with pytest.raises(OptionError, match=r"spp: -3 is outside 1\.\.4096"):
        bake(synthetic_scene(), opts, ctx=gl_ctx)


@pytest.mark.parametrize("spec", NUMERIC, ids=lambda s: s.name)
def test_bake_options_service_and_cli_share_each_range(spec, capsys) -> None:
    r = spec.range
    for bad in _just_outside(spec):
        detail = f"{bad if isinstance(bad, int) else format(bad, '.10g')} is outside " \
                 f"{r.text()}"
        value = (bad, 1) if spec.kind == "resolution" else bad
        name = f"{spec.name}[0]" if spec.kind == "resolution" else spec.name
        with pytest.raises(OptionError) as err:
            BakeOptions(**{spec.name: value})
        assert str(err.value) == f"{name}: {detail}"
        with pytest.raises(RequestError) as req:
            validate_options({spec.name: list(value) if spec.kind == "resolution" else value})
        assert req.value.status == 400 and str(req.value) == f"options.{name}: {detail}"
        text = f"{bad}x1" if spec.kind == "resolution" else repr(bad)
        assert f"argument {spec.flag}: {detail}" in _cli_error(capsys, spec.flag, text)
    # Closed ends are taken by all three.
    for end, is_open in ((r.lo, r.lo_open), (r.hi, r.hi_open)):
        if is_open:
            continue
        v = int(end) if spec.kind in ("int", "resolution") else float(end)
        value = (v, 1) if spec.kind == "resolution" else v
        assert getattr(BakeOptions(**{spec.name: value}), spec.name) == value
        assert validate_options({spec.name: list(value) if spec.kind == "resolution"
                                 else value})
        args = build_parser().parse_args(["bake", "s", "-o", "c", spec.flag,
                                          f"{v}x1" if spec.kind == "resolution" else str(v)])
        assert getattr(cli_bake_options(args), spec.name) == value


def test_every_option_has_a_flag_and_reaches_the_bake_through_the_service() -> None:
    assert OPTION_FIELDS == tuple(s.name for s in SCHEMA)
    for command in ("bake", "reference"):
        args = build_parser().parse_args([command, "s", "-o", "c"])
        assert cli_bake_options(args) == BakeOptions()
    args = build_parser().parse_args([
        "bake", "s", "-o", "c", "--spp", "5", "--shading-rate", "0", "--max-layers", "3",
        "--opacity-threshold", "0.9", "--seed", "7", "--dynamic", "M.N.I", "--res", "40x30",
        "--half", "--no-compress", "--memory-budget", "64", "--ifb-min-weight", "0"])
    from_cli = cli_bake_options(args)
    assert from_cli == BakeOptions(spp=5, shading_rate=0.0, max_layers=3,
                                   opacity_threshold=0.9, seed=7, dynamic=("M.N.I",),
                                   resolution=(40, 30), half_channels=True, compress=False,
                                   memory_budget_mb=64.0, ifb_min_weight=0.0)
    # The same options as a service job arrive whole in the bake process.
    job = validate_options(from_cli.to_json())
    assert job_bake_options(job) == from_cli
    assert check_options({"ifb_min_weight": 0.0})["ifb_min_weight"] == 0.0
    with pytest.raises(OptionError, match="colour: unknown option"):
        check_options({"colour": 1})


def test_the_help_states_each_range_and_default(capsys) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["bake", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    for spec in SCHEMA:
        assert spec.flag in out
        if spec.range is not None:
            assert spec.range.text() in out, spec.name
    assert SPECS["spp"].help_text() in out


def test_a_resolution_beyond_the_gl_device_is_refused_up_front(gl_ctx) -> None:
    (max_w, name_w), (max_h, _name_h) = target_size_limits(gl_ctx)
    assert max_w >= 1024 and max_h >= 1024 and name_w.startswith("GL_MAX_")
    check_target_size(gl_ctx, max_w, 8)  # exactly the limit fits
    with pytest.raises(RasterError, match=rf"resolution {max_w + 1}x8 exceeds this GL "
                                          rf"device's limit of {max_w} pixels per side "
                                          rf"\({name_w}\)"):
        check_target_size(gl_ctx, max_w + 1, 8)
    with pytest.raises(RasterError, match="guard band"):
        check_target_size(gl_ctx, max_w - 1, 8, margin=1)
    # The bake says so before compiling or allocating anything (and not in a moderngl
    # traceback): a BakeError naming the limit, here for the scene's own resolution.
    sc = synthetic_scene()
    sc.render.resolution_x, sc.render.resolution_y = max_w + 1, 8
    sc.render.resolution_percentage = 100
    with pytest.raises(BakeError, match=rf"resolution {max_w + 1}x8 .*exceeds this GL "
                                        rf"device's limit of {max_w} pixels per side "
                                        rf"\(GL_MAX_"):
        bake(sc, BakeOptions(spp=1), ctx=gl_ctx)
