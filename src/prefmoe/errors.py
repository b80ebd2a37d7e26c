"""The one exception type for errors a user can cause."""


class PrefMoEError(Exception):
    """Bad input a user can fix: a missing or corrupt file, a wrong shape, an unknown name.

    The message names the file (or the value) and the problem in one line; the CLI prints it to stderr and
    exits with code 2.
    """
