"""The worker pool: spawned workers that never outlive the process that made them."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from motsfusion_jax.host.workers import worker_pool

PARENT = textwrap.dedent("""
    import os, sys, time
    from motsfusion_jax.host.workers import worker_pool
    pool = worker_pool(1)
    job = pool.submit(os.getpid)
    print(job.result(), flush=True)
    pool.submit(time.sleep, 120)
    time.sleep(120)
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie has exited
        return f.read().split(")")[-1].split()[0] != "Z"


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads process states from /proc")
def test_workers_exit_when_their_parent_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(parent.stdout.readline())
        assert _alive(worker)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 20
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(worker), "the worker outlived its killed parent"
    finally:
        parent.kill()


def test_worker_pool_runs_jobs_in_other_processes():
    with worker_pool(2) as pool:
        worker = pool.submit(os.getpid).result()
    assert worker != os.getpid()
    with pytest.raises(ValueError, match="at least one worker"):
        worker_pool(0)


def test_progress_steps_report_to_a_callback_or_stay_silent():
    from motsfusion_jax.host.progress import steps

    said = []
    assert list(steps(range(5), desc="fusion s", unit="pair", progress=lambda *a: said.append(a))) == list(range(5))
    assert said[0] == ("fusion s", 0, 5) and said[-1] == ("fusion s", 5, 5)
    assert list(steps(iter(range(3)), desc="x", unit="y", progress=lambda *a: said.append(a))) == [0, 1, 2]
    assert said[-1] == ("x", 3, None)  # no length known
    plain = range(2)
    assert steps(plain, desc="x", unit="y", progress=False) is plain


def _gone(pid: int) -> bool:
    """Whether process ``pid`` has exited (gone, or a zombie not yet reaped)."""
    stat = f"/proc/{pid}/stat"
    if not os.path.isdir("/proc"):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        return False
    try:
        with open(stat) as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return True
    return state in ("Z", "X")


def test_an_interrupted_local_executor_stops_its_workers_instead_of_waiting_for_them():
    # Ctrl-C during `track --workers N`: the driver has written every finished result, so the workers are
    # stopped, not left to finish the sequence in hand (the command would wait for them before exiting)
    from motsfusion_jax.front.executors import LocalExecutor

    executor = LocalExecutor(1)
    job = executor.pool.submit(time.sleep, 120)
    for _ in range(600):  # handed to the worker: no longer cancellable
        if job.running():
            break
        time.sleep(0.1)
    processes = list(executor.pool._processes.values())
    assert job.running() and processes
    executor.close(interrupted=True)
    for process in processes:
        for _ in range(600):  # the pool's own thread may reap it first, so ask the system, not the Process object
            if _gone(process.pid):
                break
            time.sleep(0.1)
        assert _gone(process.pid)
    from concurrent.futures.process import BrokenProcessPool

    assert isinstance(job.exception(timeout=60), BrokenProcessPool)  # the driver learns the job will not finish


SWALLOWED = textwrap.dedent("""
    import gc, signal, sys, time
    from motsfusion_jax.front.cli import _interrupts_not_swallowed

    # Ctrl-C reaches a command run from a terminal; a job a shell starts in the background (CI run with `&`)
    # inherits SIGINT ignored, and then Python has no handler to raise it with
    signal.signal(signal.SIGINT, signal.default_int_handler)

    fired, printed = [], []

    def callback(phase, info):
        if not fired:
            fired.append(phase)
            raise KeyboardInterrupt

    sys.unraisablehook = printed.append  # what Python would print, were it not handled
    try:
        with _interrupts_not_swallowed():
            gc.callbacks.append(callback)  # armed inside: a collection Python starts on its own fires it too
            gc.collect()
            for _ in range(1000):  # the interrupt arrives at the main thread's next step
                time.sleep(0.01)
    except KeyboardInterrupt:
        print("raised again" if fired and not printed else f"fired {fired}, printed {printed}")
    else:
        print("not raised")
""")


def test_an_interrupt_swallowed_by_a_garbage_collector_callback_is_raised_again():
    # Python prints "Exception ignored in" for a KeyboardInterrupt raised in a gc callback and goes on; the
    # command line raises it again in the main thread, silently.  In a fresh interpreter with Python's own
    # SIGINT handler, as a command run from a terminal has.
    done = subprocess.run([sys.executable, "-c", SWALLOWED], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "raised again" and "Exception ignored" not in done.stderr
