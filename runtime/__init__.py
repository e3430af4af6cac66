"""Lightspeed's runtime: computation graph, GL (moderngl) and numpy relighting backends.

Plain Python, numpy and moderngl; never imports bpy (a test proves it).
"""
