"""Shared pieces of the KITTI-replay experiments: rendering, tracking in worker processes, scoring.

Rendered inputs go to ``--work`` (default ``/tmp/motsfusion-experiments``),
one sequence folder per sensor variant (``sim-stereo``, ``pointrcnn-stereo``,
``sim-lidar``, ...); a sequence already rendered there is reused.  Results go
to ``WORK/results/VARIANT/MODE/``; tables and figures to
``experiments/results/``.  The KITTI data are read from ``--kitti-root`` at
run time and never copied into the repository.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import as_completed
from pathlib import Path

from tqdm import tqdm

from motsfusion_jax.host.workers import worker_pool
from motsfusion_jax.tracking.config import PerClass  # imports no JAX

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
TRAINING = ("0000", "0001", "0003", "0004", "0005", "0009", "0011", "0012", "0015", "0017", "0019", "0020")
#: the output policy off: every track reported, as in the paper's tables (tune.py measures the policy)
POLICY_OFF = {"min_detections": PerClass(1, 1), "min_mean_score": PerClass(0.0, 0.0), "min_detections_to_fill": PerClass(1, 1),
              "max_fill_gap": PerClass(1_000_000, 1_000_000), "fill_model": PerClass((), ()),
              "min_detection_score": PerClass(0.0, 0.0), "min_mask_area": PerClass(0, 0), "entry_model": PerClass((), ()),
              "online_min_detections": PerClass(None, None), "online_min_mean_score": PerClass(None, None)}
#: leave-sequences-out folds: four of three sequences, each training sequence in exactly one
FOLDS = tuple(TRAINING[k::4] for k in range(4))


WORK = Path("/tmp/motsfusion-experiments")


class _Parser(argparse.ArgumentParser):
    """Resolves ``--out``: a scratch folder under ``--work`` unless ``--update-results`` asks for the committed tables."""

    def parse_args(self, args=None, namespace=None):
        parsed = super().parse_args(args, namespace)
        if parsed.out is None:
            parsed.out = RESULTS if parsed.update_results else getattr(parsed, "work", WORK) / "tables"
        return parsed


def output_parser(description: str) -> argparse.ArgumentParser:
    """A parser with ``--out`` and ``--update-results`` only (for scripts that render nothing)."""
    p = _Parser(description=description)
    p.add_argument("--out", type=Path, help=f"tables and figures (default {WORK}/tables, a scratch folder)")
    p.add_argument("--update-results", action="store_true",
                   help="write the tables and figures to experiments/results, the committed ones the READMEs cite")
    return p


def parser(description: str) -> argparse.ArgumentParser:
    p = output_parser(description)
    p.add_argument("--kitti-root", type=Path, default=os.environ.get("MOTSFUSION_KITTI_ROOT"), required=os.environ.get("MOTSFUSION_KITTI_ROOT") is None,
                   help="KITTI tracking folder (default $MOTSFUSION_KITTI_ROOT)")
    p.add_argument("--seqs", default=",".join(TRAINING), help="comma-separated sequences (default: every training sequence)")
    p.add_argument("--workers", type=int, default=2, help="parallel worker processes (default 2)")
    p.add_argument("--work", type=Path, default=WORK, help=f"rendered inputs and result files (default {WORK})")
    p.add_argument("--resume", action="store_true",
                   help="do not re-track a sequence whose result files for every variant are already under "
                        "WORK/results (from an earlier run of the same tracker code; no timings for those)")
    return p


def fold_arguments(description: str, script: str, argv=None):
    """The arguments of a script that uses `FOLDS` (``--sources`` added): its ``args`` and sequences,
    which must be the twelve training sequences."""
    p = parser(description)
    p.add_argument("--sources", default="simulated,pointrcnn", help="detection sources (default simulated,pointrcnn)")
    p.add_argument("--evidence", choices=("auto", "depth", "boxes", "both"), default="auto",
                   help="what measures the objects (FusionConfig.evidence; default auto: depth where masks, flow and "
                   "depth are there); results of another than auto go to WORK/results/SOURCE-EVIDENCE-unconfirmed")
    args = p.parse_args(argv)
    seqs = args.seqs.split(",")
    if sorted(seqs) != sorted(TRAINING):
        sys.exit(f"{script} uses the folds of the twelve training sequences; --seqs cannot be changed")
    return args, seqs


def unconfirmed_tag(data: Path, evidence: str = "auto") -> str:
    """The results folder (under WORK/results) of `tune.py`'s runs with the policy off, per source and evidence."""
    return f"{data.name}{'' if evidence == 'auto' else '-' + evidence}-unconfirmed"


def check_root(root: Path, seqs: list[str]) -> None:
    missing = [s for s in seqs if not (root / "poses" / f"{s}.txt").is_file()]
    if missing:
        sys.exit(f"no KITTI sequence {', '.join(missing)} under {root} (need calib/, poses/, label_02/; see docs/data.md)")


def _render_one(kitti_root: str, seq: str, folder: str, depth: str, detections: str, seed: int = 0) -> tuple[str, dict]:
    from motsfusion_jax.scenes import DepthModel, SensorConfig, replay_kitti, write_sequence

    scene = replay_kitti(kitti_root, seq)
    stats = write_sequence(scene, SensorConfig(depth=DepthModel(kind=depth), detections=detections, seed=seed), folder,
                           kitti_root=Path(kitti_root), progress=False)
    return seq, stats


def occlusion_gaps(data: str | Path, seq: str) -> list[dict]:
    """The full-occlusion gaps the renderer measured for a sequence (its ``generator/SEQ.json``)."""
    return json.loads((Path(data) / "generator" / f"{seq}.json").read_text())["gaps"]


def gap_cell(counts: list[dict]) -> str:
    """`bridged_gaps` counts as a table cell: 'bridged / detected on both sides', summed over sequences."""
    return f"{sum(c['bridged'] for c in counts)} / {sum(c['detected_both_sides'] for c in counts)}"


def render(args, seqs: list[str], depth: str = "stereo", detections: str = "simulated", seed: int = 0) -> Path:
    """Replay every sequence once into WORK/DETECTIONS-DEPTH (the sensors' noise ``seed`` other than 0:
    WORK/DETECTIONS-DEPTH-seedN), skipping those already there."""
    folder = args.work / (f"{'sim' if detections == 'simulated' else detections}-{depth}" + (f"-seed{seed}" if seed else ""))
    todo = [s for s in seqs if not (folder / "generator" / f"{s}.json").is_file()]
    if todo:
        with worker_pool(args.workers) as pool:
            jobs = [pool.submit(_render_one, str(args.kitti_root), s, str(folder), depth, detections, seed) for s in todo]
            for job in tqdm(as_completed(jobs), total=len(jobs), desc=f"rendering {folder.name}", unit="seq"):
                job.result()
    return folder


def _track_one(data: str, seq: str, variants: list, results: str) -> tuple[str, dict]:
    import dataclasses

    from motsfusion_jax.host.sequence import Sequence
    from motsfusion_jax.tracking import load_config, track_sequence
    from motsfusion_jax.tracking.result import write_result

    seq_obj = Sequence.load(data, seq)
    cache: dict = {}  # variants with equal stage-1 and fusion settings share those stages
    timings = {}
    for tag, mode, config in variants:
        overrides = {"confirmation": POLICY_OFF, **(config or {})}
        # the paper's stages measure objects by depth; a script that compares evidences (tune.py, peers.py: --evidence)
        # says which it wants
        overrides["fusion"] = {"evidence": "depth", **overrides.get("fusion", {})}
        configs = load_config(None).replace(**overrides)
        # the policy set here holds for box evidence too (its own defaults would report fewer tracks)
        configs = configs.replace(boxes=dataclasses.replace(configs.boxes, confirmation=()))
        result = track_sequence(seq_obj, mode, configs, cache=cache)
        write_result(Path(results) / tag, result, seq_obj, Path(results) / f"{tag}-boxes")
        timings[tag] = {"frames": seq_obj.num_frames, **result.seconds}
    return seq, timings


def track(args, data: Path, seqs: list[str], variants, tag: str, resume: bool | None = None) -> dict:
    """Every variant ``(name, mode, config overrides)`` (or plain mode) on every sequence, one worker
    process per sequence; results in WORK/results/TAG/NAME/; returns per-variant timings.

    Every track is reported (``POLICY_OFF``) unless a variant's overrides set ``confirmation``:
    the paper's tables have no output policy.

    ``resume`` (default ``args.resume``) keeps the sequences whose result files are all there."""
    variants = [(v, v, None) if isinstance(v, str) else v for v in variants]
    results = args.work / "results" / tag
    timings: dict[str, dict] = {}
    if args.resume if resume is None else resume:
        done = [s for s in seqs if all((results / folder / f"{s}.txt").is_file()
                                       for name, _, _ in variants for folder in (name, f"{name}-boxes"))]
        if done:
            print(f"{tag}: {len(done)} sequence(s) already tracked, kept", flush=True)
        seqs = [s for s in seqs if s not in done]
    with worker_pool(args.workers) as pool:
        jobs = [pool.submit(_track_one, str(data), s, variants, str(results)) for s in seqs]
        for job in tqdm(as_completed(jobs), total=len(jobs), desc=f"tracking {tag}", unit="seq"):
            seq, t = job.result()
            timings[seq] = t
    return {"results": results, "timings": timings}


def seqmap(data: Path, seqs: list[str], path: Path) -> Path:
    from motsfusion_jax.host.formats.kitti import read_poses

    lines = [f"{s} empty 000000 {len(read_poses(data / 'poses' / f'{s}.txt')) - 1:06d}" for s in seqs]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def score(data: Path, results: Path, seqs: list[str], boxes: bool = False) -> dict:
    from motsfusion_jax.evaluation import evaluate_mots
    from motsfusion_jax.evaluation.mot import evaluate_boxes

    if boxes:
        # KITTI tracking seqmaps give the frame count as END
        from motsfusion_jax.host.formats.kitti import read_poses

        path = results / "seqmap_boxes.txt"
        path.write_text("".join(f"{s} empty 000000 {len(read_poses(data / 'poses' / f'{s}.txt')):06d}\n" for s in seqs))
        return evaluate_boxes(data, results, seqmap=path)
    return evaluate_mots(data, results, seqmap=seqmap(data, seqs, results / "seqmap.txt"))


def seconds_per_frame(timings: dict, mode: str) -> float:
    frames = sum(t[mode]["frames"] for t in timings.values())
    total = sum(v for t in timings.values() for k, v in t[mode].items() if k != "frames")
    return total / frames


def write_table(path: Path, title: str, header: list[str], rows: list[list], notes: list[str], extra: list[str] = ()) -> None:
    """A markdown page: title, notes, the table, then ``extra`` lines (further sections)."""
    from motsfusion_jax.host.textfile import write_text_atomic

    fmt = lambda v: f"{v:.2f}" if isinstance(v, float) else str(v)
    lines = [f"# {title}", ""] + notes + ["", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    lines += list(extra)
    write_text_atomic(path, "\n".join(lines) + "\n")
    print("\n".join(lines))


def command_line() -> str:
    return "python " + " ".join([Path(sys.argv[0]).as_posix()] + sys.argv[1:])


def save_json(path: Path, data) -> None:
    """``data`` as indented JSON, written atomically; a dict also gets ``made`` (what made it:
    `tracking.provenance.run_provenance`)."""
    from motsfusion_jax.host.textfile import write_text_atomic
    from motsfusion_jax.tracking.provenance import run_provenance

    if isinstance(data, dict):
        data = {**data, "made": run_provenance(command_line())}
    write_text_atomic(path, json.dumps(data, indent=2, default=str) + "\n")


def timed(label: str):
    start = time.perf_counter()
    return lambda: print(f"{label}: {time.perf_counter() - start:.0f} s", flush=True)


def best_setting(per_sequence: dict, seqs, settings, metric_of, keep_first: bool = False) -> object:
    """The setting whose pooled result over ``seqs`` has the best HOTA + sMOTSA.

    ``per_sequence[seq][setting]`` is a class's raw TrackEval result
    (`evaluation.mots.sequence_metrics`); ``metric_of(setting)`` gives the
    key into it.  Ties go to the setting listed first.  With ``keep_first``
    the first setting (a choice made so far, which the others refine) is kept
    unless the best beats it by more than the standard error of that
    difference (`difference_error`): a refinement has to pay by more than
    the sequences' scatter says it could by chance."""
    from motsfusion_jax.evaluation.mots import combined

    def objective(setting, over=seqs):
        m = combined({s: per_sequence[s][metric_of(setting)] for s in over})
        return m["HOTA"] + m["sMOTSA"]

    best = max(settings, key=objective)
    if keep_first and best != settings[0]:
        first = settings[0]
        if objective(best) - objective(first) <= difference_error(lambda over: objective(best, over) - objective(first, over), seqs):
            return first
    return best


def difference_error(difference, seqs) -> float:
    """The jackknife standard error of ``difference(seqs)``, a statistic of pooled results (one setting's
    HOTA + sMOTSA minus another's): from the statistic with each sequence left out in turn."""
    seqs = list(seqs)
    n = len(seqs)
    if n < 2:
        return 0.0
    values = [difference([s for s in seqs if s != left_out]) for left_out in seqs]
    mean = sum(values) / n
    return ((n - 1) / n * sum((v - mean) ** 2 for v in values)) ** 0.5


def held_out(per_sequence: dict, picks: list, metric_of) -> dict:
    """Each sequence scored with the setting picked without its fold, pooled over all folds."""
    from motsfusion_jax.evaluation.mots import combined

    return combined({s: per_sequence[s][metric_of(pick)] for fold, pick in zip(FOLDS, picks) for s in fold})
