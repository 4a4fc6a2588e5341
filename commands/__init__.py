"""Command-line commands that need no Blender (see cli.py)."""
