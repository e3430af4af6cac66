"""Light instances: type, colour, energy, shape, shadows, node tree, linking, visibility.

:func:`~.exporter.export_lights` uses this too (the viewport reads edited lights with
it), so a light is defined once.
"""

from __future__ import annotations

from typing import Any

from lightspeed.compiler.scene import Light

from .common import matrix, unique
from .context import ExportContext
from .linking import link_set
from .nodetrees import read_tree
from .objects import instance_name, visibility


def read_light(ctx: ExportContext, inst: Any, used: set[str]) -> None:
    """Append the :class:`Light` of a light instance (portals are skipped and noted)."""
    obj = inst.object
    data = obj.data
    if data is None:
        return
    name = unique(instance_name(inst), used)
    cyc = getattr(data, "cycles", None)
    if cyc is not None and getattr(cyc, "is_portal", False):
        ctx.diag.append(f"light '{name}' is a portal (emits no light): skipped")
        return
    vis = visibility(ctx, inst)
    node_tree = None
    if data.use_nodes and data.node_tree is not None:
        node_tree = read_tree(ctx, data.node_tree, data.name, f"light '{name}'")
    ll = getattr(obj, "light_linking", None)
    lt = Light(
        name=name,
        data_name=data.name,
        type=data.type,
        matrix_world=matrix(inst.matrix_world),
        color=tuple(float(c) for c in data.color),
        energy=float(data.energy),
        exposure=float(data.exposure),
        normalize=bool(data.normalize),
        radius=float(getattr(data, "shadow_soft_size", 0.0)),
        use_soft_falloff=bool(getattr(data, "use_soft_falloff", True)),
        cast_shadow=bool(data.use_shadow),
        diffuse_factor=float(data.diffuse_factor),
        specular_factor=float(data.specular_factor),
        transmission_factor=float(data.transmission_factor),
        use_temperature=bool(data.use_temperature),
        temperature=float(data.temperature),
        temperature_color=tuple(float(c) for c in data.temperature_color),
        node_tree=node_tree,
        receivers=link_set(ll.receiver_collection) if ll is not None else None,
        blockers=link_set(ll.blocker_collection) if ll is not None else None,
        lightgroup=obj.lightgroup or "",
        visible_camera=vis["visible_camera"],
        visible_diffuse=vis["visible_diffuse"],
        visible_glossy=vis["visible_glossy"],
        visible_transmission=vis["visible_transmission"],
    )
    if data.type == "SPOT":
        lt.spot_size = float(data.spot_size)
        lt.spot_blend = float(data.spot_blend)
    elif data.type == "AREA":
        lt.shape = data.shape
        lt.size = float(data.size)
        lt.size_y = float(data.size_y)
        lt.spread = float(data.spread)
    elif data.type == "SUN":
        lt.angle = float(data.angle)
    ctx.snap.lights.append(lt)
