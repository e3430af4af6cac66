"""Evaluated depsgraph -> :class:`~lightspeed.compiler.scene.SceneSnapshot`.

This is the only code path by which Blender data reaches the compiler.  Everything is
read from the *evaluated* depsgraph (modifiers, geometry nodes, drivers and animation
applied), so the snapshot is what a render engine given that depsgraph would see.

One module per kind of data, each filling the snapshot of one export pass
(:class:`~.context.ExportContext`):

* :mod:`.exporter`: the entry points, and the walk over the depsgraph's instances;
* :mod:`.render_settings`, :mod:`.camera` (projection, depth of field);
* :mod:`.objects`: instance names, ray visibility, Object Info values;
* :mod:`.meshes`: triangles, normals, UVs, attributes, tangents (how and why there);
* :mod:`.lights`, :mod:`.linking` (light and shadow linking sets);
* :mod:`.motion`: transforms over the shutter;
* :mod:`.materials`, :mod:`.nodetrees` (nodes, groups, settings), :mod:`.images`;
* :mod:`.world`.

Bad but survivable input (an object with no triangles, a texture file that does not
exist, a tangent computation Blender refuses) is skipped and reported in
``SceneSnapshot.diagnostics``, a list of readable lines naming the object, material,
node or image; input that cannot be exported raises :class:`SnapshotError`.

Motion blur: for a depsgraph that ``Scene.frame_set`` does not drive (a render
engine's), pass the engine's ``frame_set``.  The default, ``Scene.frame_set``, is a real
frame change: like any frame change in Blender it re-applies animation, so a value
edited by hand on an animated property (not keyed) reverts to its animated value
afterwards.

This package imports bpy; the bpy-free add-on logic (``updates``, ``relight``) imports
it only inside the functions that read Blender data.
"""

from __future__ import annotations

from .context import FrameSetter
from .exporter import export_lights, export_material, export_scene
from .meshes import triangle_tangents
from .objects import cycles_object_random, instance_name

__all__ = ["export_scene", "export_lights", "export_material", "cycles_object_random",
           "instance_name", "triangle_tangents", "FrameSetter"]
