"""Add-on tests, run on the bpy module (a package, so file names may repeat tests/core's)."""
