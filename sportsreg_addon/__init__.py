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


def _registered():
    import bpy
    return hasattr(bpy.types.Scene, "sportsreg")   # props.register's, the first one's


def register():
    """Register every module; a second call registers them afresh (Blender's own
    register_class would refuse the classes already there)."""
    if _registered():
        unregister()
    for mod in _modules():
        mod.register()


def unregister():
    """Unregister every module; nothing to do when they are not registered."""
    if not _registered():
        return
    for mod in reversed(_modules()):
        mod.unregister()
