"""Small file helpers shared by every reader and writer: JSON read with its errors
named, atomic writes."""

import errno
import json
import os
import secrets

__all__ = ["read_json", "write_json", "dump_json", "atomic_path", "atomic_paths",
           "check_output_file", "output_folder_problem"]


def read_json(path, what, *, unique_keys=False):
    """A JSON file's content; InputError naming the file (and the line) when it
    cannot be read or is not JSON. `what` names the file's kind in the message
    ("cannot read result: ..."); with `unique_keys`, an object with a key twice
    is refused (json keeps the last silently). A UTF-8 byte order mark is taken."""
    from .errors import InputError
    path = os.fspath(path)

    def pairs(items):
        seen = set()
        for key, _ in items:
            if key in seen:
                raise InputError(f"the key {key!r} is there twice in one object", source=path)
            seen.add(key)
        return dict(items)

    try:
        with open(path, encoding="utf-8-sig") as f:
            return json.load(f, object_pairs_hook=pairs if unique_keys else None)
    except OSError as e:
        raise InputError(f"cannot read {what}: {e.strerror or e}", source=path) from None
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON: {e.msg}", source=path, line=e.lineno) from None
    except UnicodeDecodeError:
        raise InputError(f"cannot read {what}: not UTF-8 text", source=path) from None


def check_output_file(path, what, inputs=()):
    """A file the user asked for, checked before any work -> its absolute path.

    InputError naming `what` (e.g. "--json") when it is a folder, a link, a
    device or a pipe (the atomic write would put a plain file in its place),
    one of the command's `inputs` (paths it reads), or cannot be written: found
    now, not after minutes of work. Its folder is made only when the file is
    written (:class:`atomic_paths`).
    """
    import stat
    from .errors import InputError
    path = os.path.abspath(os.fspath(path))
    if os.path.isdir(path):
        raise InputError(f"{what} must name a file; this is a folder", source=path)
    if os.path.lexists(path):
        if os.path.islink(path):
            raise InputError(f"{what} must name a plain file; this is a symbolic link (name "
                             "the file it points to)", source=path)
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise InputError(f"{what} must name a plain file; this is a device, pipe or "
                             "socket", source=path)
        for given in inputs:
            if given and os.path.exists(given) and os.path.samefile(path, given):
                raise InputError(f"{what} is an input of this command; name a new file",
                                 source=path)
    # (the file itself is replaced by a rename: only its folder must be writable)
    problem = output_folder_problem(os.path.dirname(path), name="its folder")
    if problem:
        raise InputError(f"{what}: {problem}", source=path)
    return path


def output_folder_problem(folder, files=(), *, name="the folder"):
    """Why results cannot be written into `folder` -> str, or None when they can.

    Proven by writing there: a missing folder is made and a temporary file
    created, and both are removed again, so a check made before a run leaves
    no trace if the run then fails or is stopped. `files` are the names the
    results will take inside it: a folder standing at one of them is named.
    `name` is how the messages call the folder.
    """
    import tempfile
    folder = os.path.abspath(os.fspath(folder))
    if os.path.exists(folder) and not os.path.isdir(folder):
        return f"cannot make {name}: a file is in its place"
    made = _missing_folders(folder)
    try:
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError as e:
            return f"cannot make {name} ({e.strerror})"
        try:
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=".sportsreg-")
            os.close(fd)
            os.remove(tmp)
        except OSError as e:
            return f"cannot write in {name} ({e.strerror})"
    finally:
        _remove_folders(made)
    folders = [f for f in files if os.path.isdir(os.path.join(folder, f))]
    if folders:
        return f"{folders[0]}: a folder is in the file's place"
    return None


def _missing_folders(folder):
    """The folders ``os.makedirs(folder)`` would make -> list, deepest first."""
    made, p = [], os.path.abspath(folder)
    while not os.path.exists(p) and p != os.path.dirname(p):
        made.append(p)
        p = os.path.dirname(p)
    return made


def _remove_folders(folders):
    """Remove the folders among `folders` that are (by then) empty, deepest first."""
    for folder in sorted(folders, key=len, reverse=True):
        try:
            os.rmdir(folder)
        except OSError:    # something else is in it now
            pass


def _temporary(path, suffix):
    """Create an empty temporary file next to `path` -> its name.

    Made with the mode a plain ``open`` would give (0666 less the umask), not
    mkstemp's 0600: it becomes the user's output file.
    """
    folder = os.path.dirname(os.path.abspath(path))
    while True:
        tmp = os.path.join(folder, f".tmp-{secrets.token_hex(6)}{suffix}")
        try:
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
            return tmp
        except FileExistsError:
            continue


class atomic_paths:
    """Context manager yielding temporary paths next to `paths`, all renamed onto
    them once the body succeeds: a reader sees the old set or the new one.

    Nothing is left behind when the body, or a rename, raises (the files renamed
    before a failing rename stay new; that needs a failure between two renames
    in one folder).
    """

    def __init__(self, paths, suffixes=None):
        self.paths = [os.fspath(p) for p in paths]
        self.suffixes = suffixes or [os.path.splitext(p)[1] for p in self.paths]
        self.tmps = []
        self.made = []   # folders made for the files: removed on failure

    def __enter__(self):
        try:
            for path, suffix in zip(self.paths, self.suffixes):
                folder = os.path.dirname(os.path.abspath(path))
                self.made += _missing_folders(folder)
                os.makedirs(folder, exist_ok=True)
                try:
                    self.tmps.append(_temporary(path, suffix))
                except OSError as e:
                    raise _named(e, path) from None
        except BaseException:
            self._clean()
            _remove_folders(self.made)
            raise
        return list(self.tmps)

    def _clean(self):
        for tmp in self.tmps:
            if os.path.exists(tmp):
                os.remove(tmp)

    def __exit__(self, kind, value, tb):
        renamed = False
        try:
            if kind is None:
                # a folder in a file's place fails its rename: found before the first
                # rename, so that the set is not left half old, half new
                for path in self.paths:
                    if os.path.isdir(path):
                        raise IsADirectoryError(errno.EISDIR, "a folder is in the file's "
                                                "place", path)
                for tmp, path in zip(self.tmps, self.paths):
                    try:
                        os.replace(tmp, path)
                    except OSError as e:
                        raise _named(e, path) from None
                    renamed = True
            elif isinstance(value, OSError) and value.filename in self.tmps:
                # a write into a temporary file failed (a full disk): named by its file
                raise _named(value, self.paths[self.tmps.index(value.filename)]) from None
        finally:
            self._clean()
            if not renamed:
                _remove_folders(self.made)
        return False


def _named(error, path):
    """OSError `error` again, naming `path` (not the temporary file it came through)."""
    return type(error)(error.errno, error.strerror, os.fspath(path))


class atomic_path(atomic_paths):
    """Context manager yielding a temporary path next to `path`, renamed onto it on success.

    Nothing is left behind when the body raises.
    """

    def __init__(self, path, suffix=""):
        super().__init__([path], [suffix or os.path.splitext(os.fspath(path))[1]])

    def __enter__(self):
        return super().__enter__()[0]


def write_json(path, data):
    """Write `data` as indented JSON atomically."""
    with atomic_path(path, ".json") as tmp:
        dump_json(tmp, data)


def dump_json(path, data):
    """Write `data` as indented JSON to `path` as it is (inside an atomic write)."""
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=1, allow_nan=False)
        f.write("\n")
