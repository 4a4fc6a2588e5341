"""Build the SportsReg Blender extension zip(s), wheels included.

    python tools/build_extension.py [--out-dir build/dist] [--no-download]

1. downloads the wheels the manifest lists (cp311, manylinux x86_64, built for
   numpy 1.26 -- Blender 5.0's own numpy) into ``<repo>/wheels/`` with
   ``pip download --only-binary=:all:``;
2. validates the manifest and runs ``blender_ext.py build --split-platforms``
   (Blender's own extension tool, run on the bpy module: no Blender binary
   needed).

The resulting ``sportsreg-<version>-<platform>.zip`` installs with
Edit > Preferences > Get Extensions > Install from Disk, or
``bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default")``.
"""

import argparse
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# pip platform tags to try, per manifest platform
_PIP_PLATFORMS = {
    "linux-x64": ["manylinux2014_x86_64", "manylinux_2_17_x86_64", "manylinux_2_27_x86_64",
                  "manylinux_2_28_x86_64"],
}


def blender_ext_script():
    """Path of Blender's blender_ext.py, from the bpy module."""
    import bpy
    return (Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli"
            / "blender_ext.py")


def valid_tags_file():
    """Path of Blender's list of the tags an extension may carry (the one that
    ``blender -c extension validate`` and the Extensions Platform check against)."""
    import bpy
    return (Path(bpy.utils.system_resource("SCRIPTS")) / "modules" / "_bpy_internal"
            / "extensions" / "tags.py")


def manifest():
    with open(REPO / "blender_manifest.toml", "rb") as f:
        return tomllib.load(f)


def _requirement(wheel):
    """'./wheels/scipy-1.17.1-cp311-...whl' -> 'scipy==1.17.1'."""
    name, version = Path(wheel).name.split("-")[:2]
    return f"{name.replace('_', '-')}=={version}"


def download_wheels(python=sys.executable):
    """Fetch every wheel the manifest lists that is not in ./wheels yet."""
    data = manifest()
    missing = [w for w in data.get("wheels", []) if not (REPO / w).is_file()]
    if not missing:
        return
    platforms = [tag for p in data.get("platforms", ["linux-x64"])
                 for tag in _PIP_PLATFORMS.get(p, [])]
    cmd = [python, "-m", "pip", "download", "--only-binary=:all:", "--no-deps",
           "--python-version", "3.11", "-d", str(REPO / "wheels")]
    for tag in platforms:
        cmd += ["--platform", tag]
    cmd += sorted({_requirement(w) for w in missing})
    print(" ".join(cmd))
    subprocess.run(cmd, check=True)
    still = [w for w in missing if not (REPO / w).is_file()]
    if still:
        sys.exit("pip did not produce the wheels the manifest names: " + ", ".join(still))


def run_ext(*args, python=sys.executable):
    cmd = [python, str(blender_ext_script()), *args]
    print(" ".join(cmd))
    return subprocess.run(cmd, check=True)


def build(out_dir, *, download=True, split_platforms=True):
    """Download wheels, validate, build. -> list of built zip paths."""
    if download:
        download_wheels()
    run_ext("validate", str(REPO), f"--valid-tags={valid_tags_file()}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    before = set(out_dir.glob("*.zip"))
    args = ["build", "--source-dir", str(REPO), "--output-dir", str(out_dir),
            f"--valid-tags={valid_tags_file()}"]
    if split_platforms:
        args.append("--split-platforms")
    run_ext(*args)
    return sorted(set(out_dir.glob("*.zip")) - before) or sorted(out_dir.glob("*.zip"))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out-dir", default=str(REPO / "build" / "dist"))
    p.add_argument("--no-download", action="store_true",
                   help="use the wheels already in ./wheels")
    args = p.parse_args(argv)
    for z in build(args.out_dir, download=not args.no_download):
        print(z)
    return 0


if __name__ == "__main__":
    sys.exit(main())
