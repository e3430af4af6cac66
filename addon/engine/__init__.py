"""The add-on's engine: render engine, viewport, export, relighting, bakes, batch.

Importing this package imports nothing: the modules that need Blender (``engine``,
``viewport``, ``render_final``, ``export``) import bpy themselves, so the pure ones
(``updates``, ``relight``) import in a process without bpy.
"""
