"""Helpers the tests share (synthetic scenes, the stress library, the Cycles harness); a package, imported as ``tests.support``."""
