"""The one exception type for bad input: the CLI prints it as one line and exits 2."""


class UsageError(Exception):
    """Bad input (file, name, setting, path): the message names the problem and the fix."""
