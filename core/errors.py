"""The project's exception and warning classes."""

import warnings

__all__ = ["SportsRegError", "SportsRegWarning", "InputError", "NoPartMapError",
           "warn_no_workers"]


class SportsRegError(Exception):
    """Valid input for which there is no answer (e.g. no person in a clip)."""


class InputError(ValueError):
    """Bad input, with where it is: a file and line, a frame, or a parameter.

    The message always starts with the location so a user can find it, e.g.
    ``golf.bvh:188: expected 96 values, got 95``.
    """

    def __init__(self, message, *, source=None, line=None):
        self.source = source
        self.line = line
        where = ""
        if source is not None:
            where = f"{source}:{line}: " if line is not None else f"{source}: "
        super().__init__(where + message)


class NoPartMapError(InputError):
    """No bundled part map fits a skeleton; ``tried`` says why, one str per map
    (so that a front end without a part map option can word its own advice)."""

    def __init__(self, message, *, tried=(), **kw):
        super().__init__(message, **kw)
        self.tried = list(tried)


class SportsRegWarning(UserWarning):
    """A soft problem that the user should hear about."""


def warn_no_workers(stacklevel):
    """Say that the worker processes could not start and the work runs in this process."""
    warnings.warn("worker processes could not start (a script that calls sportsreg "
                  "outside `if __name__ == '__main__':`?); running their work in this "
                  "process", SportsRegWarning, stacklevel=stacklevel + 1)
