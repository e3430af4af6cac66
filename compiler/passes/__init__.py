"""Lightspeed compiler: passes."""
