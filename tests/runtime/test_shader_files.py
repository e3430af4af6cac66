"""The runtime's GLSL package files: all shipped, all used, templated explicitly."""

from __future__ import annotations

import fnmatch
import tomllib
from importlib import resources
from pathlib import Path

import pytest

from lightspeed.compiler.backends.glsl import generate_light_glsl, light_struct
from lightspeed.compiler.lights import light_instance
from lightspeed.compiler.scene import Light
from lightspeed.runtime import shader_files, shadow_maps, shadow_rays

REPO = Path(__file__).resolve().parents[2]
LIGHT_TYPES = ("POINT", "SPOT", "AREA", "SUN")


def _module(light_type: str):
    return generate_light_glsl(light_instance(Light("L", type=light_type)).program)


def _every_program() -> list[str]:
    """Every shadow shader source the runtime builds (each light type, map kind)."""
    sources = [shadow_rays.rays_source(), *shadow_maps.render_sources()]
    for t in LIGHT_TYPES:
        m = _module(t)
        sources.append(shadow_rays.light_source(m))
        sources.append(shadow_rays.ray_setup_source(m))
        sources += [shadow_maps.lookup_source(m, kind) for kind in
                    (shadow_maps.KIND_CUBE, shadow_maps.KIND_PERSPECTIVE,
                     shadow_maps.KIND_ORTHO)]
    return sources


def test_every_glsl_file_is_loaded_by_some_program(monkeypatch) -> None:
    loaded: set[str] = set()
    read = shader_files.source

    def recording(name: str) -> str:
        loaded.add(name)
        return read(name)

    monkeypatch.setattr(shader_files, "source", recording)
    sources = _every_program()
    names = shader_files.shader_names()
    assert len(names) >= 7 and loaded == set(names), sorted(set(names) ^ loaded)
    for src in sources:
        assert src.startswith("#version 430\n") and "${" not in src


def test_the_shader_folder_is_package_data() -> None:
    folder = resources.files("lightspeed.runtime") / "shaders"
    listed = sorted(p.name for p in folder.iterdir())
    assert listed == shader_files.shader_names()  # nothing but .glsl files
    assert listed == sorted(p.name for p in (REPO / "runtime" / "shaders").iterdir())
    with open(REPO / "pyproject.toml", "rb") as f:
        data = tomllib.load(f)["tool"]["setuptools"]["package-data"]["lightspeed.runtime"]
    for name in listed:  # each would be in the wheel
        assert any(fnmatch.fnmatch(f"shaders/{name}", pattern) for pattern in data), name
    assert not (REPO / "runtime" / "shaders" / "__init__.py").exists()  # data only


def test_every_shadow_shader_has_the_one_light_struct() -> None:
    struct = light_struct()
    for t in LIGHT_TYPES:
        m = _module(t)
        ray_src = shadow_rays.light_source(m)
        map_src = shadow_maps.lookup_source(m, shadow_maps.KIND_PERSPECTIVE)
        for src in (ray_src, map_src):
            assert src.count("struct LightSample") == 1 and struct in src
            assert src.count(f"struct {m.prep_struct} ") == 1
        assert f"LightSample ls = {m.function}(P, Ng, u, 0);" in ray_src
        # The map's taps share one point: its light's prepared part is made once.
        assert f"LightSample ls = {m.sample_function}(lp, P, Ng, u);" in map_src
        assert map_src.count(f"{m.prep_function}(P, Ng, 0)") == 1


def test_a_template_and_its_values_must_match() -> None:
    with pytest.raises(shader_files.ShaderTemplateError, match="missing leaf_bits, leaf_mask"):
        shader_files.render("shadow_traversal.glsl", eps="1e-12")
    with pytest.raises(shader_files.ShaderTemplateError, match="unused colour"):
        shader_files.render("shadow_map_render_fs.glsl", colour=1)
    with pytest.raises(shader_files.ShaderTemplateError, match="no such file"):
        shader_files.render("nope.glsl")
    src = shader_files.render("shadow_traversal.glsl", eps="1e-12", leaf_bits=4,
                              leaf_mask=15)
    assert "abs(det) > 1e-12" in src and "nd.leaf >> 4" in src and "nd.leaf & 15" in src
    assert shader_files.placeholders("shadow_map_render_vs.glsl") == set()
