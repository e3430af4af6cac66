"""Lightspeed's compiler: scene snapshot and USD I/O, shader IR, analysis, baker, CLI.

Plain Python and numpy; never imports bpy (a test proves it).
"""

__version__ = "0.1.0"
