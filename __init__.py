"""sportsreg: the Blender extension entry point.

Outside Blender this is the package ``sportsreg`` (see pyproject.toml); the
library is ``sportsreg.core``. Only register/unregister live here, and they
import the add-on lazily so that importing the package never needs bpy.
"""


def register():
    from . import sportsreg_addon
    sportsreg_addon.register()


def unregister():
    from . import sportsreg_addon
    sportsreg_addon.unregister()
