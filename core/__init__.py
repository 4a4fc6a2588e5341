"""sportsreg core: 3-D–2-D spatiotemporal registration (Leow, Wang, Leong 2011).

Pure numpy / scipy / OpenCV; nothing here imports bpy.

Shape letters used in every docstring:

T   reference (motion capture) frames      T'  video frames
J   joints of a skeleton                   P   body parts
N   samples (candidate poses, points)      K   posture candidates per frame
H×W image height and width in pixels

World coordinates are metres, right-handed, +Z up (as in Blender).
"""

from .errors import InputError, SportsRegError, SportsRegWarning

__all__ = ["InputError", "SportsRegError", "SportsRegWarning"]
__version__ = "0.1.0"
