"""The sportsreg command line: ``sportsreg COMMAND ...`` or ``python -m sportsreg``.

Each command lives in the module that owns it; that module provides
``add_arguments(parser)`` and ``run(args) -> int``. Modules are imported only
for the command being run, and none of them imports bpy at import time, so
commands that do not need Blender run where bpy is not installed.
"""

import argparse
import importlib
import re
import sys

# name -> (module relative to this package, one-line help); relative because inside
# Blender the package is bl_ext.<repo>.sportsreg, not sportsreg
COMMANDS = {
    "demo": (".sportsreg_addon.demo", "render a performer clip from the bundled "
             "golf sample, register it and write a .blend with the results"),
    "synth": (".sportsreg_addon.synth", "render a performer video with ground "
              "truth from mocap, with Blender"),
    "body": (".sportsreg_addon.body_file", "fit the registration's capsules to the body "
             "synth renders over a BVH's skeleton, with Blender, for register --body"),
    "register": (".commands.register", "register a reference motion against a "
                 "video or masks"),
    "criteria": (".commands.criteria", "map a result's posture errors by domain "
                 "criteria: per-part weights, tolerances and tilt rules (paper §10)"),
    "bench": (".commands.bench", "measure accuracy and speed"),
}


# argparse takes a word that starts with "-" for an option unless it looks like a
# negative number, and then refuses it as a missing value; values such as
# `--frames -5:10` (named as a bad range by the command) and `--offset -20,30`
# (the world origin left of the image, a good one) are numbers joined by : or ,
_NEGATIVE_VALUE = re.compile(r"^-\d[\d.]*([:,]-?[\d.]*)*$|^-\.\d+$")


def _parser(argv):
    """The command line's parser, with the command `argv` names built in (one
    parser for `main` and for the add-on's headless command)."""
    parser = argparse.ArgumentParser(prog="sportsreg",
                                     description=__doc__.splitlines()[0].replace("``", ""))
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    name = next((a for a in argv if not a.startswith("-")), None)
    for cmd, (module, text) in COMMANDS.items():
        p = sub.add_parser(cmd, help=text, description=text)
        p._negative_number_matcher = _NEGATIVE_VALUE   # (argparse's own hook, Python 3.11)
        if cmd == name:
            mod = importlib.import_module(module, package=__package__)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def _format_warning(message, category, filename, lineno, line=None):
    """A warning as the command's one line, without the library's source line."""
    return f"sportsreg: warning: {message}\n"


def main(argv=None):
    if argv is None:  # run as the program (a caller's own warnings are left alone)
        import os
        import warnings
        warnings.formatwarning = _format_warning
        # FFmpeg's own log ("moov atom not found") would come before the command's
        # message on a damaged file; the command names the file and frame itself.
        # Set before any video is opened; the worker processes inherit it.
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser(argv)
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    from .core.errors import InputError, SportsRegError
    try:
        return int(args._run(args) or 0)
    except (InputError, SportsRegError) as e:
        print(f"sportsreg {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # Ctrl-C: the output files are written as one set at the end, so nothing
        # half-written is left; no traceback from the worker pool's threads
        print(f"\nsportsreg {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (sportsreg bench --list | head): no traceback, and
        # none from Python flushing stdout at exit either
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as e:
        if e.filename is None:   # not about a file the user named: a bug to report
            raise
        # a file checked before the work but not usable at its end (a full disk)
        print(f"sportsreg {args.command}: error: {e.filename}: {e.strerror or e}",
              file=sys.stderr)
        return 1
