"""The state of one export pass, shared by the per-kind modules.

An :class:`ExportContext` is made per export (:func:`~.exporter.export_scene`,
:func:`~.exporter.export_lights`, :func:`~.exporter.export_material`) and holds the
depsgraph, the snapshot being filled, its diagnostics and the caches that make an
export read each mesh, material, node group and node type once.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

from lightspeed.compiler.scene import SceneSnapshot

if TYPE_CHECKING:
    from .meshes import MeshUse

#: ``frame_set(frame, subframe)``: step the depsgraph being exported to a time.
FrameSetter = Callable[[int, float], None]

TANGENT_MODES = ("auto", "all", "none")


@dataclass
class ExportContext:
    """One export pass over an evaluated depsgraph."""

    dg: Any
    frame_set: FrameSetter | None = None
    tangent_mode: str = "auto"
    timings: dict[str, float] = field(default_factory=dict)
    scene: Any = field(init=False)  # original: frame_set and the camera pointer
    scene_eval: Any = field(init=False)
    view_layer: Any = field(init=False)
    snap: SceneSnapshot = field(init=False)
    #: Mesh data pointer -> its snapshot mesh and the tangents asked of it so far.
    mesh_by_ptr: dict[int, "MeshUse"] = field(default_factory=dict, init=False)
    mesh_keys: set[str] = field(default_factory=set, init=False)
    #: Material name -> UV maps ("" = the render UV map) its node tree needs tangents of.
    material_tangents: dict[str, set[str]] = field(default_factory=dict, init=False)
    groups_done: set[str] = field(default_factory=set, init=False)
    #: Node bl_idname -> its own RNA properties (see :func:`.nodetrees.node_properties`).
    node_props: dict[str, list[Any]] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        if self.tangent_mode not in TANGENT_MODES:
            raise ValueError("tangents must be 'auto', 'all' or 'none', "
                             f"not {self.tangent_mode!r}")
        self.scene = self.dg.scene
        self.scene_eval = self.dg.scene_eval
        self.view_layer = self.dg.view_layer
        self.snap = SceneSnapshot(name=self.scene.name)

    @property
    def diag(self) -> list[str]:
        """The snapshot's diagnostics (readable lines)."""
        return self.snap.diagnostics

    def tick(self, what: str, since: float) -> float:
        """Add the time since ``since`` to ``timings[what]``; return now."""
        now = time.perf_counter()
        self.timings[what] = self.timings.get(what, 0.0) + (now - since)
        return now
