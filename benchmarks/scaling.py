"""`motsfusion-jax track` over many sequences: one worker against several, and what a cluster would reach.

Runs the command as a user does (a fresh process, inputs read from disk, ``--mode full``) on the
sequences of a replayed sequence folder, once per executor setting, in turn in one driver:

- ``local1``: ``--workers 1`` (the sequences one after another in one process);
- ``localN``: ``--workers N`` (N spawned worker processes);
- ``rayN``: ``--executor ray`` on a local Ray instance of N CPUs.

Per setting: wall time, the peak resident memory of the largest process (the tracker, or its
largest worker; ``getrusage(RUSAGE_CHILDREN)`` of a wrapper around each run; for Ray the driver
only, whose tasks run under Ray's daemons), and whether the
result files are byte-identical to the first setting's.  From the ``local1`` run's per-sequence
times (``details/SEQ.json``: the stages' wall clock per frame, reading included) and the
measured start-up of a worker, it computes what a cluster of M machines like this one (one task
per core) would take for all 21 KITTI tracking training sequences (8008 frames): each sequence
a task of ``startup + frames x seconds-per-frame``, longest first onto the next free core (the
order Ray's queue gives when the driver submits longest first), the per-frame time measured with
as many workers as cores (the stages' seconds its workers wrote, so the cores' contention is in
it, the idle tail of the run is not).  The start-up (interpreter, imports, input checks,
loading the compiled programs) is the one-worker run's wall time less its stages' seconds.

    python benchmarks/scaling.py --seq-root /tmp/motsfusion-experiments/sim-stereo [--settings local1,local2] [--out FILE | --update-results]
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path


HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from outputs import add_output_options, command_line, output_path, write_report  # noqa: E402

#: KITTI tracking training sequences 0000-0020 and their frame counts (the dataset's, 8008 in all).
KITTI_TRAINING_FRAMES = {
    "0000": 154, "0001": 447, "0002": 233, "0003": 144, "0004": 314, "0005": 297, "0006": 270, "0007": 800,
    "0008": 390, "0009": 803, "0010": 294, "0011": 373, "0012": 78, "0013": 340, "0014": 106, "0015": 376,
    "0016": 209, "0017": 145, "0018": 339, "0019": 1059, "0020": 837,
}
CLUSTER_SIZES = (1, 2, 4, 8, 16, 32)

_WRAPPER = ("import resource, subprocess, sys, time\n"
            "start = time.perf_counter()\n"
            "code = subprocess.run(sys.argv[1:]).returncode\n"
            "wall = time.perf_counter() - start\n"
            "print(f'SCALING {code} {wall} {resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}', file=sys.stderr)\n")


def run_setting(setting: str, seq_root: Path, seqmap: Path | None, out: Path) -> dict:
    """One ``track`` run in a fresh wrapper process: wall seconds and the largest process's peak RSS."""
    how = ["--workers", "1"] if setting == "local1" else (
        ["--workers", setting[len("local"):]] if setting.startswith("local") else ["--executor", "ray", "--workers", setting[len("ray"):]])
    command = [sys.executable, "-m", "motsfusion_jax", "track", "--seq-root", str(seq_root), "--out", str(out), "--mode", "full",
               *(["--seqmap", str(seqmap)] if seqmap else []), *how]
    print(f"{setting}: {' '.join(command[2:])}", flush=True)
    done = subprocess.run([sys.executable, "-c", _WRAPPER, *command], capture_output=True, text=True)
    line = [x for x in done.stderr.splitlines() if x.startswith("SCALING ")]
    if not line or line[-1].split()[1] != "0":
        raise SystemExit(f"{setting} failed:\n{done.stderr[-3000:]}")
    _, _, wall, rss_kb = line[-1].split()
    print(f"  {float(wall):.1f} s wall, largest process {int(rss_kb) / 1024 ** 2:.2f} GB", flush=True)
    report = {"wall_s": float(wall), "peak_rss_gb": int(rss_kb) / 1024 ** 2, "command": " ".join(command[2:])}
    if setting.startswith("ray"):
        report["peak_rss_of"] = "the driver only: Ray's workers are children of Ray's daemons, not of the command"
    return report


def per_frame_seconds(out: Path) -> dict[str, dict]:
    """Each sequence's frames and stage seconds (reading included) from a results folder."""
    found = {}
    for path in sorted((out / "details").glob("*.json")):
        d = json.loads(path.read_text())
        found[d["sequence"]] = {"frames": d["frames"], "seconds": float(sum(d["seconds"].values()))}
    return found


def cluster_estimate(seconds_per_frame: float, startup_s: float, cores_per_machine: int) -> list[dict]:
    """Makespan of the 21 training sequences on M machines: longest task first onto the next free core."""
    tasks = sorted((startup_s + n * seconds_per_frame for n in KITTI_TRAINING_FRAMES.values()), reverse=True)
    rows = []
    for machines in CLUSTER_SIZES:
        cores = [0.0] * (machines * cores_per_machine)
        heapq.heapify(cores)
        for t in tasks:
            heapq.heappush(cores, heapq.heappop(cores) + t)
        makespan = max(cores)
        rows.append({"machines": machines, "cores": machines * cores_per_machine, "minutes": makespan / 60,
                     "frames_per_second": sum(KITTI_TRAINING_FRAMES.values()) / makespan})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seq-root", type=Path, required=True, help="a sequence folder (e.g. the replayed training sequences)")
    p.add_argument("--seqmap", type=Path, help="only the sequences of this seqmap")
    p.add_argument("--settings", default=None,
                   help=f"comma-separated: local1, localN, rayN (default local1,local{os.cpu_count()})")
    p.add_argument("--work", type=Path, help="folder for the result files (default: a temporary one)")
    add_output_options(p, "scaling")
    args = p.parse_args(argv)
    args.out = output_path(args, "scaling")
    cores = os.cpu_count() or 1
    settings = (args.settings or f"local1,local{cores}").split(",")
    if "local1" not in settings:
        p.error("--settings must include local1 (the per-sequence times come from it)")

    with tempfile.TemporaryDirectory(prefix="motsfusion-scaling-") as scratch:
        work = args.work or Path(scratch)
        runs, outs = {}, {}
        for setting in settings:
            outs[setting] = work / setting
            runs[setting] = run_setting(setting, args.seq_root, args.seqmap, outs[setting])
        first = settings[0]
        names = sorted(x.stem for x in outs[first].glob("*.txt"))
        for setting in settings[1:]:
            runs[setting]["identical_files"] = all(
                (outs[setting] / f"{n}.txt").read_bytes() == (outs[first] / f"{n}.txt").read_bytes() for n in names)
        sequences = per_frame_seconds(outs["local1"])
        frames = sum(s["frames"] for s in sequences.values())
        stage_seconds = sum(s["seconds"] for s in sequences.values())
        # what a run spends outside the sequences' stages: interpreter, imports, loading the compiled programs
        startup = max(runs["local1"]["wall_s"] - stage_seconds, 0.0)
        parallel = max((s for s in settings if s.startswith("local") and s != "local1"), key=lambda s: int(s[5:]), default=None)
        # per-frame time per core with every core busy: the stages' seconds the parallel run's workers measured
        if parallel:
            n = int(parallel[5:])
            per_frame_busy = sum(s["seconds"] for s in per_frame_seconds(outs[parallel]).values()) / frames
        else:
            n, per_frame_busy = 1, stage_seconds / frames
        report = {
            "seq_root": str(args.seq_root), "sequences": len(sequences), "frames": frames, "cpu_cores": cores,
            "runs": runs, "per_sequence": sequences, "startup_s": startup,
            "seconds_per_frame_one_worker": stage_seconds / frames,
            "seconds_per_frame_per_core_all_busy": per_frame_busy,
            "cluster_estimate": cluster_estimate(per_frame_busy, startup, n),
        }
    print(f"{len(sequences)} sequences, {frames} frames; start-up {startup:.1f} s; "
          f"{report['seconds_per_frame_one_worker']:.3f} s/frame with one worker, {per_frame_busy:.3f} s/frame per core "
          f"with {n} busy")
    for setting, r in runs.items():
        same = "" if "identical_files" not in r else f", identical files: {r['identical_files']}"
        print(f"  {setting:<8} {r['wall_s']:8.1f} s  ({runs['local1']['wall_s'] / r['wall_s']:.2f}x)  "
              f"largest process {r['peak_rss_gb']:.2f} GB{same}")
    print("all 21 KITTI tracking training sequences (8008 frames) on M machines like this one:")
    for row in report["cluster_estimate"]:
        print(f"  M = {row['machines']:>2} ({row['cores']:>2} cores): {row['minutes']:6.1f} min, {row['frames_per_second']:6.1f} frames/s")
    report["command"] = command_line(argv)
    write_report(args.out, report)
    ok = all(r.get("identical_files", True) for r in runs.values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
