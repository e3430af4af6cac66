"""Lightspeed compiler: backends."""
