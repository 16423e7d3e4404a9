"""Exceptions. An :class:`InputError` message is one line naming the file, prim or joint at fault."""

__all__ = ["InputError", "WarpdeformError"]


class WarpdeformError(Exception):
    """Base class of every error warpdeform raises on purpose."""


class InputError(WarpdeformError):
    """The input (file, stage, rig, option) cannot be processed; the CLI exits with status 2."""
