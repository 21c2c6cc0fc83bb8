"""The one exception type for bad input; the CLI turns it into one line on stderr and exit 2."""


class InputError(ValueError):
    """A file or argument that toothseg cannot use; the message is shown to the user as is."""
