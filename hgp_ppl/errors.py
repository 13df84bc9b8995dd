"""The one exception type that bad input raises.

Every parser and loader in hgp-ppl reports malformed input as a
:class:`ParseError` naming the file, the line (1-based, or ``None`` when the
problem is the file as a whole) and what was expected there.
"""

from __future__ import annotations


class ParseError(ValueError):
    """Malformed input: ``str(err)`` reads ``FILE:LINE: what was expected``."""

    def __init__(self, path: str, line: int | None, message: str):
        self.path = str(path)
        self.line = line
        self.message = message
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {message}")


class DataError(ValueError):
    """A data request that cannot be met (missing file, frame, network)."""
