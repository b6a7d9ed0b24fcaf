"""Line-oriented text parsing that reports the file and the line of every problem."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

from .errors import FormatError

#: Integers in any column must fit a signed 32-bit value (ids, classes, frames, sizes all do).
INT_LIMIT = 2**31


def read_text(path: str | Path) -> str:
    """The file's text, without a leading UTF-8 byte-order mark; FormatError if unreadable or not UTF-8."""
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise FormatError(path, f"cannot read the file: {err.strerror or err}") from None
    try:
        return data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as err:
        raise FormatError(path, f"not UTF-8 text (byte {err.start})") from None


def check_strict_lines(path: str | Path) -> None:
    """FormatError at the first thing TrackEval's text reader cannot read although our readers accept it:
    a leading byte-order mark, or a blank line (its reader fails on either, with a traceback and no line number)."""
    data = Path(path).read_bytes()
    if data.startswith(b"\xef\xbb\xbf"):
        raise FormatError(path, "starts with a UTF-8 byte-order mark, which TrackEval cannot read: save the file without one", 1)
    for number, text in enumerate(data.splitlines(), start=1):
        if not text.strip():
            raise FormatError(path, "blank line, which TrackEval cannot read: remove it", number)


def lines(path: str | Path, sep: str | None = None) -> Iterator[tuple[int, list[str]]]:
    """``(line number, fields)`` for every non-blank line; ``sep=None`` splits on whitespace."""
    for number, text in enumerate(read_text(path).splitlines(), start=1):
        if not text.strip():
            continue
        fields = text.split() if sep is None else [f.strip() for f in text.split(sep)]
        yield number, fields


class Line:
    """Field parsing for one line, each error naming the file, line and field."""

    def __init__(self, path: str | Path, number: int, fields: list[str]):
        self.path, self.number, self.fields = path, number, fields

    def error(self, message: str) -> FormatError:
        return FormatError(self.path, message, self.number)

    def expect_columns(self, *allowed: int, what: str) -> int:
        n = len(self.fields)
        if n not in allowed:
            wanted = " or ".join(str(a) for a in allowed)
            raise self.error(f"expected {wanted} columns for {what}, got {n}")
        return n

    def int(self, index: int, name: str, *, minimum: int | None = None, maximum: int | None = None) -> int:
        text = self.fields[index]
        try:
            value = int(text)
        except ValueError:
            raise self.error(f"column {index + 1} ({name}) must be an integer, got {text!r}") from None
        if minimum is not None and value < minimum:
            raise self.error(f"column {index + 1} ({name}) must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise self.error(f"column {index + 1} ({name}) must be <= {maximum}, got {value}")
        if not -INT_LIMIT <= value < INT_LIMIT:
            raise self.error(f"column {index + 1} ({name}) is out of range: {value} (integers here fit in 32 bits)")
        return value

    def float(self, index: int, name: str, *, finite: bool = True) -> float:
        text = self.fields[index]
        try:
            value = float(text)
        except ValueError:
            raise self.error(f"column {index + 1} ({name}) must be a number, got {text!r}") from None
        if finite and not math.isfinite(value):
            raise self.error(f"column {index + 1} ({name}) must be finite, got {text!r}")
        return value

    def floats(self, start: int, count: int, name: str) -> list[float]:
        return [self.float(start + k, name) for k in range(count)]


def format_number(value: float | int) -> str:
    """Shortest text that reads back to exactly the same float (or the int itself)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return repr(float(value))


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write to a temporary name beside ``path``, then rename: a reader never sees half a file."""
    write_bytes_atomic(path, text.encode())


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """`write_text_atomic` for bytes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
