"""The project's one user-error type."""


class ConfigError(ValueError):
    """A user-supplied value is invalid; the one-line message names it and its allowed range.
    The CLI prints it and exits 2, with no traceback."""
