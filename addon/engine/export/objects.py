"""Object instances: snapshot names, ray visibility, Object Info values, instance records.

Object Info "Random": Cycles uses ``DepsgraphObjectInstance.random_id`` for depsgraph
instances and ``hash_uint2(hash_string(object name), 0)`` for real objects, scaled by
``1 / 0xFFFFFFFF`` in float32; :func:`cycles_object_random` reproduces it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lightspeed.compiler.scene import Instance

from .common import matrix
from .context import ExportContext

INT_MAX = 2147483647  # unused persistent_id entries
#: Object types whose evaluated geometry Blender yields as a mesh instance of themselves.
NON_MESH_GEOMETRY = frozenset({"CURVE", "SURFACE", "FONT", "META"})


def _hash_string(s: str) -> int:
    # Cycles' hash_string: ``i = i * 37 + c`` over the UTF-8 bytes, unsigned (checked
    # against Cycles renders of Object Info Random for a non-ASCII object name).
    i = 0
    for b in s.encode("utf-8"):
        i = (i * 37 + b) & 0xFFFFFFFF
    return i


def _rot(x: int, k: int) -> int:
    return ((x << k) | (x >> (32 - k))) & 0xFFFFFFFF


def _hash_uint2(kx: int, ky: int) -> int:
    # Jenkins lookup3 "final" mix, as Cycles' hash_uint2 / Blender's BLI_hash_int_2d.
    a = b = c = (0xDEADBEEF + (2 << 2) + 13) & 0xFFFFFFFF
    a = (a + kx) & 0xFFFFFFFF
    b = (b + ky) & 0xFFFFFFFF
    c ^= b
    c = (c - _rot(b, 14)) & 0xFFFFFFFF
    a ^= c
    a = (a - _rot(c, 11)) & 0xFFFFFFFF
    b ^= a
    b = (b - _rot(a, 25)) & 0xFFFFFFFF
    c ^= b
    c = (c - _rot(b, 16)) & 0xFFFFFFFF
    a ^= c
    a = (a - _rot(c, 4)) & 0xFFFFFFFF
    b ^= a
    b = (b - _rot(a, 14)) & 0xFFFFFFFF
    c ^= b
    c = (c - _rot(b, 24)) & 0xFFFFFFFF
    return c


def cycles_object_random(object_name: str, random_id: int | None = None) -> float:
    """Cycles' Object Info "Random" for an object (or a depsgraph instance's random_id).

    Real objects: ``hash_uint2(hash_string(name), 0)``; instances: the instance's
    ``random_id``; both scaled to [0, 1] in float32 as Cycles does.
    """
    rid = _hash_uint2(_hash_string(object_name), 0) if random_id is None else random_id
    rid &= 0xFFFFFFFF
    return float(np.float32(rid) * (np.float32(1.0) / np.float32(0xFFFFFFFF)))


def instance_name(inst: Any) -> str:
    """Snapshot name of a depsgraph instance (before making it unique).

    Real objects keep their object name.  Depsgraph instances are
    ``"<instancer>/<object>#<persistent id>"``, except the mesh a curve, surface, text
    or metaball object evaluates to (Blender yields it as an instance of the object
    itself), which keeps the object's name.
    """
    obj = inst.object
    if not inst.is_instance:
        return obj.name
    parent = inst.parent
    if parent is None:
        return obj.name
    if parent.name == obj.name and parent.type in NON_MESH_GEOMETRY:
        return obj.name
    pid = ".".join(str(p) for p in inst.persistent_id if p != INT_MAX)
    return f"{parent.name}/{obj.name}#{pid}"


def visibility(ctx: ExportContext, inst: Any) -> dict[str, bool]:
    """Ray visibility and holdout of an instance, as Cycles combines them."""
    obj = inst.object
    parent = inst.parent if inst.is_instance else None

    def flag(name: str) -> bool:
        v = bool(getattr(obj, name, True))
        # Cycles: an instance is visible to a ray type only if its instancer is.
        if parent is not None and parent.name != obj.name:
            v = v and bool(getattr(parent, name, True))
        return v

    holdout = bool(obj.is_holdout) or (parent is not None and bool(parent.is_holdout))
    indirect_only = False
    original = obj.original
    try:
        holdout = holdout or bool(original.holdout_get(view_layer=ctx.view_layer))
        indirect_only = bool(original.indirect_only_get(view_layer=ctx.view_layer))
    except (RuntimeError, TypeError, ReferenceError):
        pass  # object not in this view layer (geometry-nodes temporaries)
    return {
        "visible_camera": flag("visible_camera") and not indirect_only,
        "cast_shadow": flag("visible_shadow"),
        "visible_diffuse": flag("visible_diffuse"),
        "visible_glossy": flag("visible_glossy"),
        "visible_transmission": flag("visible_transmission"),
        "holdout": holdout,
    }


def add_instance(ctx: ExportContext, inst: Any, name: str, mesh_key: str,
                 materials: list[str]) -> None:
    """Append the :class:`Instance` of ``inst`` (showing mesh ``mesh_key``)."""
    obj = inst.object
    mw = matrix(inst.matrix_world)
    parent = inst.parent if inst.is_instance else None
    vis = visibility(ctx, inst)
    lightgroup = obj.lightgroup or (parent.lightgroup if parent is not None else "")
    random = (cycles_object_random(obj.name, inst.random_id) if inst.is_instance
              else cycles_object_random(obj.name))
    ctx.snap.instances.append(Instance(
        name=name,
        object_name=obj.name,
        mesh=mesh_key,
        object_id=len(ctx.snap.instances) + 1,
        matrix_world=mw,
        motion_times=np.zeros(1),
        motion_matrices=mw[None].copy(),
        materials=materials,
        is_instance=bool(inst.is_instance),
        parent=parent.name if parent is not None else "",
        pass_index=int(obj.pass_index),
        color=tuple(float(c) for c in obj.color),
        random=random,
        lightgroup=lightgroup,
        **vis,
    ))
