"""Exceptions. An :class:`InputError` message is one line naming the file, prim or joint at fault."""

__all__ = ["InputError", "WarpdeformError"]


class WarpdeformError(Exception):
    """Base class of every error warpdeform raises on purpose."""


class InputError(WarpdeformError):
    """The input (file, stage, rig, option, environment variable) cannot be processed; the CLI exits with
    status 2.

    Attributes:
        details: USD's own diagnostics (one string each, in the order USD issued them) captured while the
            input was read. The message already folds in the first of them; a ``--verbose`` CLI prints
            them all after the message. Empty when USD said nothing.
    """

    def __init__(self, message: str, *, details: tuple[str, ...] | list[str] = ()):
        super().__init__(message)
        self.details = tuple(details)
