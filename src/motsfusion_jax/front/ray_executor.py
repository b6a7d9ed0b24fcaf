"""`track --executor ray`: every sequence a Ray task, on one machine or a cluster (docs/scaling.md).

A task reads its sequence from ``--seq-root`` (a path every node can read: a shared filesystem, or
the one machine), tracks it into a scratch folder of its own and returns the result files' bytes;
the driver writes them under ``--out`` atomically as they arrive, the MOTS file last (its presence
marks a sequence finished, as for the local executor).  So the results folder needs to be
reachable from the driver only, a task that fails or is retried never leaves a part of a result,
and a sequence whose result the driver has written is not computed again (``--resume`` skips it
on the next run too).  Ray retries a task whose worker or node died (``RETRIES`` times); a
sequence whose input is wrong fails at once, as with the local executor.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

#: How often Ray runs a sequence again after its worker process or node died.
RETRIES = 3


def _ray():
    try:
        import ray
    except ImportError:
        raise SystemExit("motsfusion-jax track: --executor ray needs Ray: pip install -e '.[ray]' "
                         "(or pip install 'ray>=2.9')") from None
    return ray


def track_sequence_files(seq_root: str, name: str, mode: str, configs, with_boxes: bool, out: str) -> tuple[str, dict[str, bytes]]:
    """Track one sequence into a scratch folder; its summary line and files (relative path -> bytes).

    The files are keyed ``details/NAME.json``, ``boxes/NAME.txt`` (with ``with_boxes``) and
    ``NAME.txt``; the line names ``out``, where the driver will write them."""
    from .cli import track_one

    with tempfile.TemporaryDirectory(prefix="motsfusion-ray-") as scratch:
        scratch = Path(scratch)
        boxes = scratch / "boxes" if with_boxes else None
        line = track_one(Path(seq_root), name, mode, configs, scratch / "out", boxes, False)
        files = {f"details/{name}.json": (scratch / "out" / "details" / f"{name}.json").read_bytes(),
                 f"{name}.txt": (scratch / "out" / f"{name}.txt").read_bytes()}
        if boxes is not None:
            files[f"boxes/{name}.txt"] = (boxes / f"{name}.txt").read_bytes()
        return line.replace(str(scratch / "out" / f"{name}.txt"), str(Path(out) / f"{name}.txt")), files


def write_sequence_files(files: dict[str, bytes], out: Path, boxes_out: Path | None) -> None:
    """A task's files under ``out`` (boxes under ``boxes_out``), each atomically, the MOTS file last."""
    from ..host.textfile import write_bytes_atomic

    last = []
    for key, data in files.items():
        if key.startswith("boxes/"):
            write_bytes_atomic(boxes_out / key.split("/", 1)[1], data)
        elif "/" in key:
            write_bytes_atomic(out / key, data)
        else:
            last.append((key, data))
    for key, data in last:
        write_bytes_atomic(out / key, data)


def track_with_ray(args, todo: list[str], configs) -> int:
    """``todo`` as Ray tasks (one CPU each); the driver writes each result as it arrives."""
    from tqdm import tqdm

    from ..host.errors import FormatError

    ray = _ray()
    started = not ray.is_initialized()
    if started:
        where = args.address or "a local Ray instance"
        print(f"motsfusion-jax track: starting Ray ({where})", file=sys.stderr)
        ray.init(address=args.address, include_dashboard=False, log_to_driver=False,
                 configure_logging=False, **({} if args.address else {"num_cpus": args.workers}))
    cpus = int(ray.cluster_resources().get("CPU", 1))
    print(f"tracking {len(todo)} sequence(s) as Ray tasks on {cpus} CPU(s)", file=sys.stderr)
    task = ray.remote(num_cpus=1, max_retries=RETRIES)(track_sequence_files)
    configs_ref = ray.put(configs)
    jobs = {task.remote(str(args.seq_root.resolve()), name, args.mode, configs_ref, args.boxes_out is not None,
                        str(args.out)): name for name in todo}
    args.progress["current"] = list(todo)
    failed = None
    try:
        with tqdm(total=len(todo), desc="sequences", unit="seq") as bar:
            pending = list(jobs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for job in done:
                    name = jobs[job]
                    args.progress["current"].remove(name)
                    try:
                        line, files = ray.get(job)
                    except ray.exceptions.RayTaskError as err:
                        cause = err.cause if isinstance(err.cause, Exception) else err
                        if not isinstance(cause, (FormatError, ValueError)):
                            raise cause from None
                        failed = failed or cause
                        continue
                    write_sequence_files(files, args.out, args.boxes_out)
                    args.progress["finished"].append(name)
                    bar.write(line)
                    bar.update()
                if failed is not None and pending:
                    for job in pending:
                        ray.cancel(job, force=True)
                    pending = []
    except KeyboardInterrupt:
        for job in jobs:
            ray.cancel(job, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
    if failed is not None:
        from .cli import say_what_is_done

        print(f"motsfusion-jax track: {failed}", file=sys.stderr)
        say_what_is_done(args, "stopped")
        return 2
    return 0
