"""Progress of the long loops: a tqdm bar in a terminal, or reports to a callback (worker processes).

A stage takes ``progress``: False (silent), True (its own tqdm bar) or a `Reporter`, a callable
``report(desc, done, total)`` that a worker process forwards to the driver's one bar (`track
--workers`, `track --executor ray`).
"""

from __future__ import annotations

import time
from typing import Callable, Iterable, Iterator, TypeVar, Union

T = TypeVar("T")

Reporter = Callable[[str, int, "int | None"], None]
Progress = Union[bool, Reporter]

#: Seconds between two reports of one loop to a `Reporter` (the last step is always reported).
REPORT_EVERY_S = 0.5


def steps(items: Iterable[T], *, desc: str, unit: str, progress: Progress, total: int | None = None,
          leave: bool = True) -> Iterable[T]:
    """``items`` with their progress shown as ``progress`` asks (see the module's docstring)."""
    if progress is True:
        from tqdm import tqdm

        return tqdm(items, total=total, desc=desc, unit=unit, leave=leave)
    if callable(progress):
        if total is None and hasattr(items, "__len__"):
            total = len(items)
        return _reported(items, desc, total, progress)
    return items


def _reported(items: Iterable[T], desc: str, total: int | None, report: Reporter) -> Iterator[T]:
    done, last = 0, time.monotonic()
    report(desc, 0, total)
    for item in items:
        yield item
        done += 1
        now = time.monotonic()
        if now - last >= REPORT_EVERY_S:
            report(desc, done, total)
            last = now
    report(desc, done, total)
