"""``motsfusion-jax track``: every sequence of a sequence folder tracked, the result files written as they come."""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from ...tracking.config import MODES, TrackerConfig  # imports no JAX
from .common import absent_sequences, at_least, held_sequences, missing_sequence, short_list


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("track", help="track the sequences of a sequence folder, writing KITTI MOTS results",
                            description="Track every sequence found in --seq-root (or those of --seqmap), after checking every input the mode needs; "
                            "writes OUT/SEQ.txt (KITTI MOTS) and OUT/details/SEQ.json (tracks, merges, recovered frames: what plot draws). "
                            "The result file is written last: --resume skips exactly the sequences that have one.")
    parser.add_argument("--seq-root", type=Path, required=True, help="sequence folder (docs/data.md layout)")
    parser.add_argument("--out", type=Path, help="results folder: one KITTI MOTS file per sequence, and details/ "
                        "(default with --boxes-out: no MOTS files, the details under --boxes-out)")
    parser.add_argument("--mode", choices=MODES, default="full",
                        help="oracle: ground-truth association; 2d: stage-1 tracklets; nofill: + 3D merging; "
                        "full: + missing-detection recovery (default); online: forward-only merging and filling")
    parser.add_argument("--config", type=Path, help="TOML file overriding thresholds (motsfusion-jax config --print shows them)")
    parser.add_argument("--seqmap", type=Path, help="track only the sequences of this seqmap")
    parser.add_argument("--motion-model", metavar="NAME|FILE",
                        help="how merging and recovery predict an object's motion: constant-turn (the paper, default), "
                        "stationary, learned (the shipped prior, docs/motion_prior.md), a prior file from train-prior (.eqx), "
                        "or a Python file defining motion_model(config) (docs/core.md)")
    parser.add_argument("--boxes-out", type=Path, help="also write the tracks' boxes as KITTI tracking results here (depth "
                        "evidence: without recovered entries, MOT mode); needed for sequences of 3D boxes without masks")
    parser.add_argument("--evidence", choices=("auto", "depth", "boxes", "both"), default=None,
                        help="what measures objects in 3D: depth (masks through the depth map and the flow, the paper), "
                        "boxes (the 3D detector's boxes: detections/pointrcnn/), both (the paper's stages, each centre "
                        "from its detection's 3D box), or auto (boxes where the detections carry 3D boxes, else depth; "
                        "the default, [fusion] evidence in --config)")
    parser.add_argument("--resume", action="store_true", help="skip sequences whose result file already exists")
    parser.add_argument("--workers", type=at_least(1), default=None,
                        help="sequences tracked in parallel worker processes (default: one per CPU core, at most one per "
                        "sequence); results are identical whatever the number. With --executor ray and no --address: "
                        "the CPUs of the local Ray instance")
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="local: worker processes on this machine (default); ray: one Ray task per sequence, on this "
                        "machine or a cluster (pip install -e '.[ray]'; docs/scaling.md)")
    parser.add_argument("--address", metavar="ADDR",
                        help="with --executor ray: the cluster to join (ray start --head prints it; 'auto' finds a running one)")
    parser.set_defaults(func=run)
    return parser


@dataclass(frozen=True)
class TrackJob:
    """What one ``track`` command asks for, checked and resolved once (`job_of`), then run (`execute`)."""

    seq_root: Path
    names: tuple[str, ...]  # the sequences, in order
    mode: str
    config: TrackerConfig
    details: Path  # where details/SEQ.json go: --out, else --boxes-out
    mots: bool  # whether KITTI MOTS files are written (into ``details``; --out given)
    boxes_out: Path | None
    resume: bool
    workers: int | None  # parallel worker processes (1: this process; None: one per CPU core, with Ray its local CPUs)
    executor: str  # "local" (worker processes, or this process) or "ray"
    address: str | None  # the Ray cluster

    def finished(self, name: str) -> bool:
        """A sequence is finished when its details are there (`track` writes them last) and, with --boxes-out, its boxes too."""
        return (self.details / "details" / f"{name}.json").is_file() and (self.boxes_out is None or (self.boxes_out / f"{name}.txt").is_file())


def run(args: argparse.Namespace) -> int:
    """Track every sequence of a sequence folder and write KITTI MOTS result files."""
    job = job_of(args)
    if isinstance(job, int):
        return job
    return execute(job)


def fail(message: str) -> int:
    print(f"motsfusion-jax track: {message}", file=sys.stderr)
    return 2


def job_of(args: argparse.Namespace) -> TrackJob | int:
    """The command's `TrackJob`, or exit status 2 after saying what is wrong (every input checked first)."""
    from ...host.errors import FormatError
    from ...host.sequence import SequenceFolder, evidence_for
    from ...host.validate import check_mode_inputs, validate_sequences

    if args.address and args.executor != "ray":
        return fail("--address needs --executor ray")
    if args.out is None and args.boxes_out is None:
        return fail("give --out (KITTI MOTS results), --boxes-out (KITTI tracking results), or both")
    for path, flag in ((args.out, "--out"), (args.boxes_out, "--boxes-out")):
        problem = output_folder_problem(path, flag)
        if problem:
            return fail(problem)
    if not args.seq_root.is_dir():
        return fail(f"--seq-root {args.seq_root} {'does not exist' if not args.seq_root.exists() else 'is not a folder'}")
    try:
        names = sequences_to_track(args.seq_root, args.seqmap)
    except FormatError as err:
        return fail(str(err))
    if not names:
        return fail(f"{args.seqmap}: the seqmap lists no sequence" if args.seqmap else
                    f"no sequences under {args.seq_root} (need calib/SEQ.txt and poses/SEQ.txt, or calib/SEQ.txt and 3D "
                    "detections, see docs/data.md)")
    absent = absent_sequences(args.seq_root, names)
    if absent:  # a seqmap's name the folder has nothing of (validate --seqmap says the same)
        there = held_sequences(args.seq_root)
        return fail(f"{args.seqmap or args.seq_root}: names {len(absent)} sequence(s) {args.seq_root} does not hold ({short_list(absent)}: "
                    f"no calib/ or poses/ file); {missing_sequence(absent[0], there)}")
    try:
        from ...tracking import load_config

        config = load_config(args.config)
    except FormatError as err:
        return fail(str(err))
    if args.evidence is not None:
        config = config.replace(fusion={"evidence": args.evidence})
    if args.motion_model is not None:
        from ...tracking.motion_files import load

        config = config.replace(merging={"motion_model": args.motion_model})
        try:
            load(args.motion_model, config.merging)  # a typo or a broken file is found before any work
        except ValueError as err:
            return fail(f"--motion-model: {err}")
    report = validate_sequences(args.seq_root, names)
    problems, notes = list(report.problems), []
    requested = config.fusion.evidence
    inputs = {name: SequenceFolder(args.seq_root, name).inputs() for name in names}
    boxed = [name for name in names if evidence_for(requested, inputs[name]) == "boxes"]
    for name in names:
        missing, said = check_mode_inputs(args.seq_root, name, args.mode, requested)
        problems += missing
        notes += said
    boxes_only = [name for name in boxed if "masks" not in inputs[name]]
    if boxes_only and args.boxes_out is None:
        problems.append(f"motsfusion-jax track: {len(boxes_only)} sequence(s) ({short_list(boxes_only)}) have 3D detections and no "
                        "masks, so their tracks are boxes, written as KITTI tracking results: give --boxes-out DIR")
    if problems:
        for problem in problems:
            print(problem, file=sys.stderr)
        return fail(f"{len(problems)} problem(s) in the input of {len(names)} sequence(s), nothing tracked "
                    f"(motsfusion-jax validate {args.seq_root}{f' --seqmap {args.seqmap}' if args.seqmap else ''} checks every file)")
    if boxed and requested == "boxes":
        notes.append(f"{short_list(boxed)}: tracked from their 3D boxes (box evidence; docs/tracking.md)")
    elif boxed:
        lacking = [name for name in boxed if {"masks", "depth", "flow"} - inputs[name]]
        complete = [name for name in boxed if name not in lacking]
        if lacking:
            notes.append(f"{short_list(lacking)}: tracked from their 3D boxes (box evidence: they lack the masks, flow or depth "
                         "the paper's fusion reads; docs/tracking.md)")
        if complete:
            notes.append(f"{short_list(complete)}: tracked from their 3D boxes (box evidence: [fusion] evidence = \"auto\" takes "
                         "a 3D detector's boxes where the detections carry them; --evidence depth measures objects by the "
                         "depth under their masks, as the paper does; docs/tracking.md)")
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    still = [name for name in names if not (args.seq_root / "poses" / f"{name}.txt").exists()]
    if still:  # only sequences of 3D boxes alone get here without poses (the validator asks the others for them)
        print(f"warning: {short_list(still)}: no poses/SEQ.txt, so tracked in the camera frame as if the camera stood still "
              "(no ego-motion compensation; it costs HOTA where the camera turns, docs/data.md)", file=sys.stderr)
    return TrackJob(args.seq_root, tuple(names), args.mode, config, args.boxes_out if args.out is None else args.out,
                    args.out is not None, args.boxes_out, args.resume, args.workers, args.executor,
                    args.address)


def execute(job: TrackJob) -> int:
    """Every sequence of the job through one executor (`front.executors`: this process, worker processes, or Ray
    tasks); exit status 0, 2 where an input is wrong, 130 when interrupted (saying each time what is finished)."""
    from ..executors import LocalExecutor, RayExecutor, RunState, SerialExecutor, drive

    state = RunState(list(job.names))
    todo = []
    for name in job.names:
        if job.resume and job.finished(name):
            print(f"{name}: {job.details / 'details' / (name + '.json')} exists, skipped (--resume)")
            state.finished.append(name)
        else:
            todo.append(name)
    if not todo:
        return 0
    try:
        workers = min(job.workers or os.cpu_count() or 1, len(todo))
        if job.executor == "ray":
            executor = RayExecutor(job.address, job.workers)
        elif workers <= 1:
            executor = SerialExecutor()
        else:
            executor = LocalExecutor(workers)
        return drive(job, todo, executor, state)
    except KeyboardInterrupt:
        # every file is written atomically, so what is there is whole; say what is not
        state.say("interrupted")
        return 130


def sequences_to_track(root: Path, seqmap: Path | None) -> list[str]:
    """The sequences of a seqmap, else every sequence of the folder."""
    from ...host.formats.kitti import read_seqmap
    from ...host.validate import sequence_names

    if seqmap is not None:
        return [entry.name for entry in read_seqmap(seqmap)]
    return sequence_names(root)


def output_folder_problem(path: Path | None, flag: str) -> str | None:
    """Why ``path`` cannot take result files, checked before any work."""
    from ...host.sequence import path_problem

    if path is None:
        return None
    problem = path_problem(path, "folder")
    if problem:
        return f"{flag} {path} is {problem}"
    parent = next((p for p in path.parents if p.exists()), Path("."))
    if not path.exists() and not parent.is_dir():
        return f"{flag} {path}: {parent} is not a folder"
    return None
