"""The one worker pool of the project: ``track --workers``, the prior's training data and the experiments.

Workers are spawned (a fresh interpreter each): a forked copy of a process that has run JAX can
deadlock in JAX's threads.  Each worker watches its parent and exits as soon as the parent is gone,
so a parent killed by a signal (``kill``, the out-of-memory killer, a closed terminal) never leaves
workers computing sequences nobody will collect, or racing a later run for the same files.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor

#: Seconds between a worker's checks that its parent is alive.
PARENT_POLL_S = 0.5


_EVENTS = None  # in a worker: the queue of its pool's `events`, or None


def worker_pool(count: int, events=None) -> ProcessPoolExecutor:
    """A pool of ``count`` spawned worker processes that exit when the process that made them does.

    ``events``, a queue of the spawn context (`event_queue`), is what `worker_events` returns in the
    workers: a way back to the parent while a task runs (progress)."""
    if count < 1:
        raise ValueError(f"a worker pool needs at least one worker, got {count}")
    return ProcessPoolExecutor(count, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_start_worker, initargs=(os.getpid(), events))


def event_queue():
    """A queue that `worker_pool` can hand to its workers."""
    return multiprocessing.get_context("spawn").Queue()


def worker_events():
    """In a worker of `worker_pool`: its pool's ``events`` queue (None outside a worker, or without one)."""
    return _EVENTS


def _start_worker(parent: int, events) -> None:
    global _EVENTS
    _EVENTS = events
    _watch_parent(parent)


def _watch_parent(parent: int) -> None:
    """Started in every worker: a daemon thread that ends the worker once ``parent`` has exited
    (the worker is then re-parented, so ``os.getppid`` changes)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()
