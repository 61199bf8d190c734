"""The one error type the prep stage raises for bad input data."""

from __future__ import annotations


class PrepError(ValueError):
    """Input data that prep cannot use.

    The message names the file (and token or record where there is one), says what was found,
    what was expected, and what to do about it. It subclasses ValueError so callers that only
    know "bad value" still catch it.
    """
