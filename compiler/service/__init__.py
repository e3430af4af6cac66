"""The compiler service: the HTTP server the add-on bakes through (``server``), one bake
process per job (``job``), the client the add-on imports (``client``) and the compiled
shader cache shared across bakes (``shader_cache``)."""
