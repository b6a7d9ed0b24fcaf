"""The one exception every reader raises."""

from __future__ import annotations

from os import PathLike


class FormatError(ValueError):
    """A file does not hold what its format requires.

    Attributes:
        path: the file.
        line: 1-based line number, where the format has lines, else None.
        message: what was wrong and what was expected.
    """

    def __init__(self, path: str | PathLike, message: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.message = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")

    def __reduce__(self):
        # rebuilt from its fields, so that a worker process's error reaches the caller with its message
        return type(self), (self.path, self.message, self.line)
