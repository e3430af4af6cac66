"""The runtime's GLSL sources: package files under ``shaders/``, with explicit templating.

Shader sources live as ``.glsl`` files in ``lightspeed/runtime/shaders`` (package data,
read with :mod:`importlib.resources`, so they ship in the wheel).  A file may hold
``${name}`` placeholders (:class:`string.Template` syntax); :func:`render` fills them and
refuses a placeholder left unfilled or a value that fills nothing, so a template and its
caller cannot drift apart silently.  Pieces shared by several shaders are files of their
own rendered into others (``light_function.glsl``: the light struct and the light
function every shadow shader inlines).
"""

from __future__ import annotations

import functools
from importlib import resources
from string import Template

from lightspeed.compiler.backends.glsl import HELPERS, GlslLightModule, light_struct
from lightspeed.compiler.nodelib import glsl_source

PACKAGE = "lightspeed.runtime"
FOLDER = "shaders"
SUFFIX = ".glsl"


class ShaderTemplateError(ValueError):
    """A template and the values given to it do not match; the message says how."""


def shader_names() -> list[str]:
    """Every ``.glsl`` file in the package's shader folder, sorted."""
    folder = resources.files(PACKAGE) / FOLDER
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(SUFFIX))


@functools.lru_cache(maxsize=None)
def _read(name: str) -> str:
    return (resources.files(PACKAGE) / FOLDER / name).read_text(encoding="utf-8")


def source(name: str) -> str:
    """The text of ``shaders/<name>`` (read once per process)."""
    if not name.endswith(SUFFIX) or "/" in name:
        raise ShaderTemplateError(f"shader '{name}': expected a file name ending in {SUFFIX}")
    try:
        return _read(name)
    except FileNotFoundError:
        raise ShaderTemplateError(f"shader '{name}': no such file in {PACKAGE}/{FOLDER} "
                                  f"(have: {', '.join(shader_names())})") from None


def placeholders(name: str) -> set[str]:
    """The ``${name}`` placeholders of ``shaders/<name>``."""
    template = Template(source(name))
    if not template.is_valid():
        raise ShaderTemplateError(f"shader '{name}': a '$' that is not a ${{placeholder}}")
    return set(template.get_identifiers())


def render(name: str, **values: object) -> str:
    """``shaders/<name>`` with each ``${key}`` replaced by ``str(values[key])``.

    Every placeholder must be given a value and every value must fill a placeholder
    (:class:`ShaderTemplateError` names the ones that do not).
    """
    wanted = placeholders(name)
    missing = sorted(wanted - values.keys())
    unused = sorted(values.keys() - wanted)
    if missing or unused:
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + \
            ([f"unused {', '.join(unused)}"] if unused else [])
        raise ShaderTemplateError(f"shader '{name}': {'; '.join(parts)}")
    return Template(source(name)).substitute({k: str(v) for k, v in values.items()})


def light_function(module: GlslLightModule) -> str:
    """``light_function.glsl`` for one light type: the shared ``LightSample`` struct
    (:func:`lightspeed.compiler.backends.glsl.light_struct`), the GLSL helpers, the
    light's library functions and its sampling function (``module.function``)."""
    libs = glsl_source(module.lib_funcs) if module.lib_funcs else ""
    return render("light_function.glsl", light_struct=light_struct(), helpers=HELPERS,
                  libs=libs, light=module.source)
