"""Errors of the harness that several commands raise."""


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message says how to install it."""
