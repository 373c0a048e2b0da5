"""The one exception type for bad input: the CLI turns it into one sentence and exit code 2."""


class InputError(Exception):
    """A spec, name, value, file or folder the harness cannot accept; its message is one sentence."""


class Interrupted(BaseException):
    """A sweep or run asked to stop (SIGTERM; Ctrl-C arrives as KeyboardInterrupt): raised past every
    handler that catches Exception, as KeyboardInterrupt is. `done`: runs finished before it, `left`:
    runs not finished (in progress or not started), when a sweep knows them."""

    def __init__(self, signum: int, done: int = 0, left: int = 0) -> None:
        super().__init__(signum, done, left)
        self.signum, self.done, self.left = signum, done, left
