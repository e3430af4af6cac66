"""Lightspeed compiler: bake."""
