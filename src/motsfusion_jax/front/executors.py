"""How `track` runs sequences side by side: worker processes here (``--workers``) or Ray tasks (``--executor ray``).

Both executors run `track_sequence_files` per sequence: it tracks the sequence and returns the
summary line and the result files' bytes; the driver (`drive`) writes them under
``--out`` atomically as they arrive, the MOTS file last (its presence marks a sequence finished).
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
from pathlib import Path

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


class LocalExecutor:
    """``workers`` spawned worker processes on this machine (`host.workers.worker_pool`)."""

    def __init__(self, workers: int):
        from ..host.workers import event_queue, worker_pool

        self.queue = event_queue()
        self.pool = worker_pool(workers, self.queue)
        self.banner = f"tracking {{count}} sequence(s) in {workers} worker processes"

    def submit(self, *task_args):
        return self.pool.submit(track_sequence_files, *task_args)

    def wait_any(self, pending, timeout: float):
        from concurrent.futures import FIRST_COMPLETED, wait

        return wait(pending, timeout=timeout, return_when=FIRST_COMPLETED)

    def events(self) -> list:
        return _drain(self.queue, queue.Empty)

    def result(self, job):
        return job.result()

    def cancel(self, pending) -> set:
        """Cancel what has not started; returns the jobs still running (they finish and are written)."""
        for job in pending:
            job.cancel()
        return {job for job in pending if not job.cancelled()}

    def close(self, interrupted: bool = False) -> None:
        self.pool.shutdown(wait=not interrupted, cancel_futures=interrupted)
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

    def wait_any(self, pending, timeout: float):
        done, rest = self.ray.wait(list(pending), num_returns=1, timeout=timeout)
        return set(done), set(rest)

    def events(self) -> list:
        from ray.util.queue import Empty

        return _drain(self.queue, Empty)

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


def drive(args, todo: list[str], configs, executor) -> int:
    """Every sequence of ``todo`` through ``executor``; one progress bar; each result written as it arrives."""
    from tqdm import tqdm

    from ..host.errors import FormatError
    from ..tracking.result import write_result_files

    print(executor.banner.format(count=len(todo)), file=sys.stderr)
    where = (str(args.out) if args.mots else None, None if args.boxes_out is None else str(args.boxes_out))
    jobs = {executor.submit(str(args.seq_root.resolve()), name, args.mode, configs, args.boxes_out is not None, where): name
            for name in todo}
    args.progress["current"] = list(todo)
    failed = None
    try:
        with tqdm(total=len(todo), desc="sequences", unit="seq") as bar:
            pending = set(jobs)
            running: dict[str, tuple] = {}  # sequence -> its latest (stage, done, total)
            while pending:
                done, pending = executor.wait_any(pending, timeout=POLL_S)
                for name, stage, count, total in executor.events():
                    if name in args.progress["current"]:
                        running[name] = (stage, count, total)
                for job in done:
                    name = jobs[job]
                    running.pop(name, None)
                    args.progress["current"].remove(name)
                    try:
                        line, files = executor.result(job)
                    except (FormatError, ValueError) as err:
                        failed = failed or err
                        continue
                    write_result_files(files, args.out, args.boxes_out, args.mots)
                    args.progress["finished"].append(name)
                    bar.write(line)
                    bar.update()
                bar.set_postfix_str(_stages_line(running), refresh=True)
                if failed is not None and pending:
                    pending = executor.cancel(pending)
                    args.progress["current"] = [jobs[job] for job in pending]
    except KeyboardInterrupt:
        executor.cancel(set(jobs))
        executor.close(interrupted=True)
        raise
    executor.close()
    if failed is not None:
        print(f"motsfusion-jax track: {failed}", file=sys.stderr)
        say_what_is_done(args, "stopped")
        return 2
    return 0


def track_one(seq_root: Path, name: str, mode: str, configs, out: Path, boxes_out: Path | None, progress: bool,
              mots: bool = True) -> str:
    """Track one sequence, write its files (the details last) and return the summary line."""
    from ..host.sequence import Sequence
    from ..tracking.pipeline import track_sequence
    from ..tracking.result import write_result

    seq = Sequence.load(seq_root, name)
    result = track_sequence(seq, mode, configs, progress=progress)
    write_result(out, result, seq, boxes_out, mots)
    return summary_line(seq, result, out if mots else None, boxes_out)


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


def say_what_is_done(args, how: str) -> None:
    """One line: which sequences are finished, which are not, and how to go on."""
    state = getattr(args, "progress", None)
    if not state:
        print(f"motsfusion-jax {args.command}: {how} before any result was written", file=sys.stderr)
        return
    done = state["finished"]
    left = [n for n in state["total"] if n not in done]
    if not left:
        return
    current = (f" ({', '.join(state['current'])}: stopped before the details file, the mark of a finished sequence, was written)"
               if state["current"] else "")
    print(f"motsfusion-jax {args.command}: {how}; {len(done)} of {len(state['total'])} sequence(s) finished"
          f"{' (' + ', '.join(done) + ')' if done else ''}, not finished: {', '.join(left)}{current}; "
          f"run the same command with --resume to go on", file=sys.stderr)
