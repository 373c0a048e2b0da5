"""The one exception type for bad input: the CLI turns it into one sentence and exit code 2."""


class InputError(Exception):
    """A spec, name, value, file or folder the harness cannot accept; its message is one sentence."""
