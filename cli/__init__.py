"""The application layer: the ``lightspeed`` command (one module per command), the demo
and the bench.  The only package that imports both ``lightspeed.compiler`` and
``lightspeed.runtime``; neither library imports it."""
