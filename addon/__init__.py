"""Lightspeed for Blender: the add-on (a Blender 4.2+ extension).

Works both as ``lightspeed.addon`` from the project's virtual environment (tests,
scripts: ``import lightspeed.addon as addon; addon.register()``) and as an installed
extension (``bl_ext.<repo>.lightspeed``, whose bundled wheels provide
``lightspeed.compiler`` and ``lightspeed.runtime``).  Everything inside the add-on is
imported relatively, so both work.

``register()`` registers the property groups, operators, panels and the render engine
(each module's ``classes`` tuple, in order), shows Blender's standard light/material/
world panels for the engine and installs a ``load_pre`` handler that closes running
previews before another file replaces the data they read.  ``unregister()`` undoes all
of it in reverse and stops what the add-on started: viewport workers (their GL is
released on their own threads), the polling timer and the compiler service.

Importing this package does not import bpy: the pure modules (``engine.updates``,
``engine.relight``, ``engine.bake_job``) are usable without Blender.
"""

from __future__ import annotations

from typing import Any

_REGISTERED: list[Any] = []


def _modules() -> tuple[Any, ...]:
    from .engine import engine
    from .ui import operators, panels, properties

    return properties, operators, panels, engine


def _classes() -> list[Any]:
    properties, operators, panels, engine = _modules()
    return [*operators.classes, *panels.classes, engine.LightspeedRenderEngine]


def _on_load_pre(*_args: Any) -> None:
    from .engine import viewport

    viewport.close_all()  # nothing may keep reading data the new file replaces


def register() -> None:
    """Register everything (idempotent for a second call without unregister)."""
    import bpy

    if _REGISTERED:
        return
    properties, _operators, panels, _engine = _modules()
    properties.register()
    for cls in _classes():
        bpy.utils.register_class(cls)
        _REGISTERED.append(cls)
    panels.add_to_standard_panels()
    if _on_load_pre not in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.append(_on_load_pre)


def unregister() -> None:
    """Unregister in reverse and stop workers, the timer and the service."""
    import bpy

    from .engine import bake_job, viewport

    if _on_load_pre in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_on_load_pre)
    viewport.close_all()
    viewport.stop_timer()
    bake_job.SERVICE.stop()
    properties, _operators, panels, _engine = _modules()
    panels.remove_from_standard_panels()
    for cls in reversed(_REGISTERED):
        bpy.utils.unregister_class(cls)
    _REGISTERED.clear()
    properties.unregister()
