"""Core never imports bpy: every module of sportsreg.core imported with bpy blocked."""

import json
import subprocess
import sys
import textwrap

import pytest

BLOCKED = ("bpy", "mathutils", "bmesh", "gpu")

# In a fresh interpreter: a meta-path finder that refuses Blender's modules, then
# the imports; prints the modules found as JSON.
SCRIPT = textwrap.dedent("""
    import importlib, json, pkgutil, sys

    BLOCKED = {blocked!r}

    class Refuse:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{{name}} is blocked: core must not import it")
            return None

    sys.meta_path.insert(0, Refuse())
    for name in BLOCKED:
        sys.modules.pop(name, None)
    try:
        import bpy
    except ImportError:
        pass
    else:
        raise SystemExit("the blocker does not work")

    {body}
""")


def _run(body):
    code = SCRIPT.format(blocked=BLOCKED, body=textwrap.dedent(body))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_every_core_module_imports_without_bpy():
    found = _run("""
        import sportsreg.core as core
        names = sorted(m.name for m in pkgutil.walk_packages(core.__path__, "sportsreg.core."))
        for name in names:
            importlib.import_module(name)
        leaked = sorted(n for n in sys.modules if n.split(".")[0] in BLOCKED)
        print(json.dumps({"modules": names, "leaked": leaked}))
    """)
    assert found["leaked"] == []
    # pkgutil found the modules (a wrong path would import nothing and pass)
    want = {"rotations", "skeleton", "bvh", "motion", "body", "camera", "silhouette",
            "framecost", "candidates", "pipeline", "report", "temporal", "refine"}
    assert {f"sportsreg.core.{n}" for n in want} <= set(found["modules"])


@pytest.mark.parametrize("module", ["sportsreg", "sportsreg.cli"])
def test_package_and_cli_import_without_bpy(module):
    found = _run(f"""
        importlib.import_module({module!r})
        print(json.dumps(sorted(n for n in sys.modules if n.split(".")[0] in BLOCKED)))
    """)
    assert found == []


def test_the_blocker_catches_bpy():
    # the same harness fails loudly when something does import bpy
    code = SCRIPT.format(blocked=BLOCKED, body="import bpy.types\nprint('[]')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode != 0
