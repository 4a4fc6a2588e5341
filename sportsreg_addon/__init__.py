"""The Blender side of sportsreg: moves data between bpy and core, and draws.

Modules register in order (settings, operators, panels, the headless command)
and unregister in reverse. Core is imported only inside operators.
"""

from . import headless, operators, panels, props

_modules = (props, operators, panels, headless)


def register():
    for mod in _modules:
        mod.register()


def unregister():
    for mod in reversed(_modules):
        mod.unregister()
