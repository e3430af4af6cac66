"""Scripts that build the test and demo scenes with bpy; see each module's docstring."""
