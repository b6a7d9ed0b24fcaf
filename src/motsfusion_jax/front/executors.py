"""How `track` runs its sequences: in this process (``--workers 1``), in worker processes here (``--workers``) or as
Ray tasks (``--executor ray``): three executors of one interface (`Executor`) that one loop drives (`drive`).

Every executor runs `track_sequence_files` per sequence: it tracks the sequence and returns the
summary line and the result files' bytes; the driver (`drive`) writes them under
``--out`` atomically as they arrive, the details file last (its presence marks a sequence finished).
So a task that fails, is retried or is killed never leaves a part of a result, the results folder
needs to be reachable from the driver only, and a sequence whose files the driver has written is
skipped by ``--resume``.  The files are the same whichever executor computed them.

Ray (docs/scaling.md): a task reads its sequence from ``--seq-root`` (a path every node can read:
a shared filesystem, or the one machine); Ray retries a task whose worker or node died
(``RAY_RETRIES`` times).  With either executor a sequence whose input is wrong stops the run: the
other sequences not started are cancelled, and the driver says which are finished.
"""

from __future__ import annotations

import queue
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

#: How often Ray runs a sequence again after its worker process or node died.
RAY_RETRIES = 3

#: Seconds between the driver's looks at the tasks' progress.
POLL_S = 0.5


def track_sequence_files(seq_root: str, name: str, mode: str, configs, with_boxes: bool, out: tuple[str | None, str | None],
                         events=None) -> tuple[str, dict[str, bytes]]:
    """Track one sequence; its summary line (naming ``out``, the folders of MOTS files and of boxes the driver
    will write the files to, None where it writes none) and its files as `tracking.pipeline.result_files`
    makes them (relative path -> bytes).

    The stages' progress goes to ``events`` (a queue: ``(name, stage, done, total)``), in a worker of
    `host.workers.worker_pool` by default to its pool's queue."""
    from ..host.sequence import Sequence
    from ..host.workers import worker_events
    from ..tracking.pipeline import track_sequence
    from ..tracking.result import result_files

    events = worker_events() if events is None else events
    progress = False if events is None else (lambda stage, done, total: events.put((name, stage, done, total)))
    seq = Sequence.load(Path(seq_root), name)
    result = track_sequence(seq, mode, configs, progress=progress)
    mots, boxes = (None if folder is None else Path(folder) for folder in out)
    return summary_line(seq, result, mots, boxes), result_files(result, seq, with_boxes)


class Executor(Protocol):
    """Runs `track_sequence_files` tasks: `submit` one, `wait_any` until one is done (passing on the stages'
    progress), `result` of a done one, `cancel` what has not started, `close` at the end."""

    banner: str  # what the run says first ({count}: the number of sequences)

    def submit(self, *task_args): ...

    def wait_any(self, pending: set, timeout: float, on_event: Callable) -> tuple[set, set]: ...

    def result(self, job): ...

    def cancel(self, pending: set) -> set: ...

    def close(self, interrupted: bool = False) -> None: ...


class SerialExecutor:
    """Each task in this process, one at a time, when `wait_any` asks for one (its stages' progress passed on as
    they go); Ctrl-C stops the one running."""

    banner = "tracking {count} sequence(s) in this process"

    def __init__(self):
        self.tasks: dict[int, tuple] = {}
        self.results: dict[int, object] = {}

    def submit(self, *task_args) -> int:
        job = len(self.tasks)
        self.tasks[job] = task_args
        return job

    def wait_any(self, pending: set, timeout: float, on_event: Callable) -> tuple[set, set]:
        job = min(pending)

        class Events:
            put = staticmethod(on_event)

        try:
            self.results[job] = (True, track_sequence_files(*self.tasks[job], events=Events()))
        except Exception as err:  # handed to the driver by `result`, as the other executors do
            self.results[job] = (False, err)
        return {job}, pending - {job}

    def result(self, job):
        ok, value = self.results.pop(job)
        if not ok:
            raise value
        return value

    def cancel(self, pending: set) -> set:
        return set()

    def close(self, interrupted: bool = False) -> None:
        pass


class LocalExecutor:
    """``workers`` spawned worker processes on this machine (`host.workers.worker_pool`)."""

    def __init__(self, workers: int):
        from ..host.workers import event_queue, worker_pool

        self.queue = event_queue()
        self.pool = worker_pool(workers, self.queue)
        self.banner = f"tracking {{count}} sequence(s) in {workers} worker processes"

    def submit(self, *task_args):
        return self.pool.submit(track_sequence_files, *task_args)

    def wait_any(self, pending, timeout: float, on_event: Callable):
        from concurrent.futures import FIRST_COMPLETED, wait

        done, rest = wait(pending, timeout=timeout, return_when=FIRST_COMPLETED)
        for event in _drain(self.queue, queue.Empty):
            on_event(event)
        return done, rest

    def result(self, job):
        return job.result()

    def cancel(self, pending) -> set:
        """Cancel what has not started; returns the jobs still running (they finish and are written)."""
        for job in pending:
            job.cancel()
        return {job for job in pending if not job.cancelled()}

    def close(self, interrupted: bool = False) -> None:
        # interrupted: the workers hold nothing the driver has not written (it writes every result), so they are
        # stopped now rather than waited for; the pool has no public way to do that before Python 3.14
        processes = list((getattr(self.pool, "_processes", None) or {}).values()) if interrupted else []
        self.pool.shutdown(wait=not interrupted, cancel_futures=interrupted)
        for process in processes:
            process.terminate()
        self.queue.close()
        self.queue.cancel_join_thread()


class RayExecutor:
    """One Ray task (one CPU) per sequence, on a local Ray instance or the cluster at ``address``."""

    def __init__(self, address: str | None, cpus: int | None):
        try:
            import ray
        except ImportError:
            raise SystemExit("motsfusion-jax track: --executor ray needs Ray: pip install -e '.[ray]' "
                             "(or pip install 'ray>=2.9')") from None
        self.ray = ray
        self.started = not ray.is_initialized()
        if self.started:
            print(f"motsfusion-jax track: starting Ray ({address or 'a local Ray instance'})", file=sys.stderr)
            ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False,
                     **({} if address else {"num_cpus": cpus}))
        self.task = ray.remote(num_cpus=1, max_retries=RAY_RETRIES)(track_sequence_files)
        self.banner = f"tracking {{count}} sequence(s) as Ray tasks on {int(ray.cluster_resources().get('CPU', 1))} CPU(s)"
        self.shared = None  # (configs, their object-store reference)
        from ray.util.queue import Queue

        self.queue = Queue()  # an actor: the tasks' progress, wherever they run

    def submit(self, seq_root, name, mode, configs, with_boxes, out):
        if self.shared is None or self.shared[0] is not configs:
            self.shared = (configs, self.ray.put(configs))  # one copy in the object store, not one per task
        return self.task.remote(seq_root, name, mode, self.shared[1], with_boxes, out, self.queue)

    def wait_any(self, pending, timeout: float, on_event: Callable):
        from ray.util.queue import Empty

        done, rest = self.ray.wait(list(pending), num_returns=1, timeout=timeout)
        for event in _drain(self.queue, Empty):
            on_event(event)
        return set(done), set(rest)

    def result(self, job):
        try:
            return self.ray.get(job)
        except self.ray.exceptions.RayTaskError as err:
            raise (err.cause if isinstance(err.cause, Exception) else err) from None

    def cancel(self, pending) -> set:
        for job in pending:
            self.ray.cancel(job, force=True)
        return set()

    def close(self, interrupted: bool = False) -> None:
        self.queue.shutdown(force=True)
        if self.started:
            self.ray.shutdown()


def _drain(events, empty) -> list:
    found = []
    while True:
        try:
            found.append(events.get_nowait())
        except empty:
            return found


def _stages_line(running: dict) -> str:
    """What the running sequences are doing, e.g. ``2D tracklets 0001 120/447, fusion 0019 35/1210``."""
    parts = []
    for stage, done, total in running.values():
        parts.append(f"{stage} {done}/{total}" if total else f"{stage} {done}")
    return ", ".join(parts)


@dataclass
class RunState:
    """Which of a run's sequences are finished and which are being tracked (what an interrupted run says)."""

    total: list[str]
    finished: list[str] = field(default_factory=list)
    current: list[str] = field(default_factory=list)

    def say(self, how: str) -> None:
        """One line: which sequences are finished, which are not, and how to go on."""
        left = [n for n in self.total if n not in self.finished]
        if not left:
            return
        current = (f" ({', '.join(self.current)}: stopped before the details file, the mark of a finished sequence, was written)"
                   if self.current else "")
        print(f"motsfusion-jax track: {how}; {len(self.finished)} of {len(self.total)} sequence(s) finished"
              f"{' (' + ', '.join(self.finished) + ')' if self.finished else ''}, not finished: {', '.join(left)}{current}; "
              f"run the same command with --resume to go on", file=sys.stderr)


def drive(job, todo: list[str], executor: Executor, state: RunState) -> int:
    """Every sequence of ``todo`` (of the `commands.track.TrackJob` ``job``) through ``executor``; one progress bar
    with the running sequences' stages; each result written as it arrives."""
    from tqdm import tqdm

    from ..host.errors import FormatError
    from ..tracking.result import write_result_files

    print(executor.banner.format(count=len(todo)), file=sys.stderr)
    where = (str(job.details) if job.mots else None, None if job.boxes_out is None else str(job.boxes_out))
    jobs = {executor.submit(str(job.seq_root.resolve()), name, job.mode, job.config, job.boxes_out is not None, where): name
            for name in todo}
    state.current = list(todo)
    failed = None
    try:
        with tqdm(total=len(todo), desc="sequences", unit="seq") as bar:
            pending = set(jobs)
            running: dict[str, tuple] = {}  # sequence -> its latest (stage, done, total)

            def on_event(event) -> None:
                name, stage, count, total = event
                if name in state.current:
                    running[name] = (stage, count, total)
                    bar.set_postfix_str(_stages_line(running), refresh=True)

            while pending:
                done, pending = executor.wait_any(pending, POLL_S, on_event)
                for task in done:
                    name = jobs[task]
                    running.pop(name, None)
                    try:
                        line, files = executor.result(task)
                    except (FormatError, ValueError) as err:
                        failed = failed or err
                        state.current.remove(name)
                        continue
                    write_result_files(files, job.details, job.boxes_out, job.mots)  # (an interrupt here: still current)
                    state.current.remove(name)
                    state.finished.append(name)
                    bar.write(line)
                    bar.update()
                bar.set_postfix_str(_stages_line(running), refresh=True)
                if failed is not None and pending:
                    pending = executor.cancel(pending)
                    state.current = [jobs[task] for task in pending]
    except KeyboardInterrupt:
        executor.cancel(set(jobs))
        executor.close(interrupted=True)
        raise
    executor.close()
    if failed is not None:
        print(f"motsfusion-jax track: {failed}", file=sys.stderr)
        state.say("stopped")
        return 2
    return 0


def summary_line(seq, result, out: Path | None, boxes_out: Path | None = None) -> str:
    """What `track` prints when a sequence is finished: tracks, merges, fills (recovered, and reported by the
    output policy), speed per stage, the file."""
    from ..tracking.result import fill_entries

    seconds = sum(result.seconds.values())
    stages = ", ".join(f"{k} {1e3 * v / seq.num_frames:.1f}" for k, v in result.seconds.items())
    links = len(result.merge.links) if result.merge else 0
    fills = fill_entries(result.recovered, result.track_ids)
    shown = sum((r.frame, r.track_id) in fills for r in result.tracks.records)
    dropped = len(result.unconfirmed.track_ids()) - len(result.tracks.track_ids())
    if out is not None and "masks" in seq.inputs:
        where = str(out / f"{seq.name}.txt")
    elif boxes_out is not None:
        where = str(boxes_out / f"{seq.name}.txt") + ("" if out is None else " (3D detections without masks: no MOTS file)")
    else:
        where = str(out / "details" / f"{seq.name}.json")
    return (f"{seq.name}: {len(result.tracks.track_ids())} tracks over {seq.num_frames} frames ({links} merges, {len(fills)} "
            f"recovered, {shown} of them reported, {dropped} unconfirmed tracks not reported; {result.measured_by} evidence), "
            f"{seconds / seq.num_frames:.3f} s/frame [ms/frame: {stages}] -> {where}")
