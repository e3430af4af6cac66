"""The add-on's bake settings are the bake-options schema's: same fields, defaults, ranges.

The PropertyGroup (``ui/properties.py``) offers every option the schema marks for an
artist, with its default, range, label and help; ``engine/settings.py`` maps it back to
the bake's options; a value outside its range fails the bake with the option's name.
"""

from __future__ import annotations

import struct

import pytest

import bpy  # noqa: E402  (the bpy layer)

from lightspeed.addon.engine import bake_job  # noqa: E402
from lightspeed.addon.engine.settings import (PROPERTY_NAMES, bake_options,  # noqa: E402
                                              property_name, settings_of)
from lightspeed.compiler.bake.options import (SCHEMA, BakeOptions,  # noqa: E402
                                              artist_options)

from tests.support.synthetic import scene as synthetic_scene  # noqa: E402

#: Scene properties that are the add-on's own, not bake options.
ADDON_ONLY = {"resolution_scale", "shadow_mode", "shadow_device", "light_samples", "cache_root"}
RNA_TYPES = {"int": "INT", "float": "FLOAT", "bool": "BOOLEAN"}


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _next_f32(x: float) -> float:
    """The next float32 above ``x`` >= 0."""
    bits = struct.unpack("<I", struct.pack("<f", x))[0]
    return struct.unpack("<f", struct.pack("<I", bits + 1))[0]


@pytest.fixture(scope="module")
def props():
    """The add-on's PropertyGroups registered (unless the add-on already is)."""
    from lightspeed.addon.ui import properties

    mine = not hasattr(bpy.types.Scene, "lightspeed")
    if mine:
        properties.register()
    yield properties.LightspeedSceneSettings.bl_rna.properties
    if mine:
        properties.unregister()


def test_every_artist_option_is_offered_with_the_schemas_range_and_default(props) -> None:
    specs = artist_options()
    assert specs and all(s.kind in RNA_TYPES for s in specs)
    offered = {p.identifier for p in props if p.identifier not in ("rna_type", "name")}
    # Every artist option, and nothing else that is not the add-on's own.
    assert offered - ADDON_ONLY == {property_name(s.name) for s in specs}
    assert set(PROPERTY_NAMES) <= {s.name for s in SCHEMA}
    for spec in specs:
        rna = props[property_name(spec.name)]
        assert rna.type == RNA_TYPES[spec.kind], spec.name
        assert rna.name == spec.label and rna.description.lower() == spec.help.lower()
        if spec.kind == "bool":
            assert rna.default is spec.default
            continue
        assert rna.default == pytest.approx(_f32(spec.default), rel=1e-7), spec.name
        r = spec.range
        if spec.kind == "int":
            assert (rna.hard_min, rna.hard_max) == (r.lo, r.hi), spec.name
            continue
        # Blender's min and max are inclusive float32s: an open end is the next float32.
        assert rna.hard_min == (_next_f32(r.lo) if r.lo_open else _f32(r.lo)), spec.name
        assert not r.hi_open and rna.hard_max == _f32(r.hi), spec.name
        assert rna.hard_min > r.lo if r.lo_open else rna.hard_min == r.lo
        spec.check(rna.hard_min)  # the property's ends are valid values
        spec.check(rna.hard_max)


def test_the_addons_defaults_bake_the_bakes_defaults(props) -> None:
    scene = bpy.context.scene
    options = bake_options(settings_of(scene), [], (64, 32), preview=True)
    # Float32 storage reads back as the schema's decimals: same options, same cache hash.
    assert BakeOptions.from_json(options) == BakeOptions()
    assert options["opacity_threshold"] == 0.996
    scene.lightspeed.resolution_scale = 50.0
    try:
        assert bake_options(settings_of(scene), ["M.N.I"], (64, 32), True)["resolution"] \
            == [32, 16]
        assert bake_options(settings_of(scene), [], (64, 32), False)["resolution"] is None
    finally:
        scene.lightspeed.resolution_scale = 100.0


def test_an_out_of_range_value_fails_the_bake_naming_the_option(props, tmp_path) -> None:
    """Blender clamps assignments, but a script can store any ID property value: the
    bake then fails through the add-on's error path (a failed job with its message),
    before a service is started or a snapshot written."""
    scene = bpy.context.scene
    scene.lightspeed["samples"] = 5000  # past the property's clamping
    scene.lightspeed["shading_rate"] = -1.0
    try:
        options = bake_options(settings_of(scene), [], (64, 32), True)
        assert options["spp"] == 5000
        manager = bake_job.ServiceManager()
        job = bake_job.submit(manager, synthetic_scene(), options, str(tmp_path))
        st = job.state
        assert st.state == "failed" and st.finished
        assert st.message == "bake not started: spp: 5000 is outside 1..4096", st.message
        assert manager.process is None and not (tmp_path / ".snapshots").exists()
        options["spp"] = 16
        st = bake_job.submit(manager, synthetic_scene(), options, str(tmp_path)).state
        assert st.message == "bake not started: shading_rate: -1 is outside [0, 64]"
    finally:
        scene.lightspeed.samples = 16
        scene.lightspeed.shading_rate = 1.0
