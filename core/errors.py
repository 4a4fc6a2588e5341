"""The project's exception and warning classes."""

__all__ = ["SportsRegError", "SportsRegWarning", "InputError"]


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


class SportsRegWarning(UserWarning):
    """A soft problem that the user should hear about."""
