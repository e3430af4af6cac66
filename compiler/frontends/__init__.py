"""Lightspeed compiler: frontends."""
