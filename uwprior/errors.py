"""The one exception type for bad user input.

The command line turns :class:`InputError` into one clear line on stderr and exit code 2; library
users get an ordinary ``ValueError`` subclass.
"""


class InputError(ValueError):
    """Input that the toolkit refuses: a missing or corrupt file, a wrong shape, NaN depth, ..."""
