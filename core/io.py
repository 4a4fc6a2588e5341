"""Small file helpers shared by every writer: atomic writes."""

import json
import os
import tempfile

__all__ = ["write_json", "atomic_path"]


class atomic_path:
    """Context manager yielding a temporary path next to `path`, renamed onto it on success.

    Nothing is left behind when the body raises.
    """

    def __init__(self, path, suffix=""):
        self.path = os.fspath(path)
        self.suffix = suffix or os.path.splitext(self.path)[1]

    def __enter__(self):
        folder = os.path.dirname(os.path.abspath(self.path))
        fd, self.tmp = tempfile.mkstemp(prefix=".tmp-", suffix=self.suffix, dir=folder)
        os.close(fd)
        return self.tmp

    def __exit__(self, kind, value, tb):
        if kind is None:
            os.replace(self.tmp, self.path)
        elif os.path.exists(self.tmp):
            os.remove(self.tmp)
        return False


def write_json(path, data):
    """Write `data` as indented JSON atomically."""
    with atomic_path(path, ".json") as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=1, allow_nan=False)
            f.write("\n")
