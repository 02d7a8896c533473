"""The one exception type for bad user input; the command prints its message on one line."""


class JaxsyncError(ValueError):
    """Bad input: the message names the offending key or value and how to fix it."""
