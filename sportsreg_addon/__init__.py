"""The Blender side of sportsreg: moves data between bpy and core, and draws.

Importing this package needs no bpy (the command line imports modules under it
to build its parsers); register() imports the modules and registers them in
order (settings, operators, panels, the headless command), unregister() in
reverse. Core is imported only inside operators.
"""

classes = ()  # each module has its own `classes` tuple


def _modules():
    from . import headless, operators, panels, props
    return (props, operators, panels, headless)


def register():
    for mod in _modules():
        mod.register()


def unregister():
    for mod in reversed(_modules()):
        mod.unregister()
