"""The ``motsfusion-jax`` command: one subcommand per job.

Each subcommand lives in a function ``_cmd_<name>(args) -> int`` registered in
`build_parser`; later stages add theirs the same way.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from collections.abc import Sequence
from pathlib import Path

from ..tracking.config import MODES  # imports no JAX
from ..version import __version__

#: train-prior warns below this many tracklet ends (one KITTI sequence gives about 100 to 900)
MIN_PRIOR_SAMPLES = 200


def _cmd_info(args: argparse.Namespace) -> int:
    """Print versions and the JAX devices this installation will compute on."""
    import jax
    import numpy
    import optimistix
    import scipy

    print(f"motsfusion-jax {__version__}")
    print(f"python         {platform.python_version()} ({sys.executable})")
    print(f"jax            {jax.__version__}, backend {jax.default_backend()}")
    print(f"optimistix     {optimistix.__version__ if hasattr(optimistix, '__version__') else 'installed'}")
    print(f"numpy          {numpy.__version__}")
    print(f"scipy          {scipy.__version__}")
    print(f"float64        {'enabled' if jax.config.jax_enable_x64 else 'off (set JAX_ENABLE_X64=1 to allow it)'}")
    for device in jax.devices():
        print(f"device         {device.platform}:{device.id} {device.device_kind}")
    from ..core import cache_folder

    folder = cache_folder()
    print(f"compile cache  {folder if folder else 'off (MOTSFUSION_CACHE is empty)'}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    """Check files or sequence folders; one ``FILE:LINE: message`` line per problem."""
    from ..host.validate import validate

    if args.verbose:
        report = validate(args.paths, progress=lambda p: print(f"checking {p}", file=sys.stderr))
    else:
        from tqdm import tqdm

        with tqdm(desc="validating", unit="seq", leave=False) as bar:  # a bar over the sequences as they are checked
            report = validate(args.paths, progress=lambda p: (bar.set_postfix_str(p.name), bar.update()))
    for problem in report.problems:
        print(problem)
    status = "valid" if report.ok else f"{len(report.problems)} problem(s)"
    print(f"{report.files_checked} file(s) checked: {status}", file=sys.stderr)
    return 0 if report.ok else 2


def _sensor_config(args: argparse.Namespace):
    from ..scenes import DepthModel, SensorConfig

    return SensorConfig(depth=DepthModel(kind=args.depth), detections=args.detections, seed=args.seed)


def _report_scene(stats: dict, out) -> None:
    from ..scenes.write import summary_lines

    for line in summary_lines(stats):
        print(line)
    print(f"wrote {out} (ground truth: {out}/instances_txt/{stats['sequence']}.txt)")


def _cmd_synth(args: argparse.Namespace) -> int:
    """Render the built-in synthetic street into a sequence folder."""
    from ..scenes import synth_street, write_sequence

    if args.detections != "simulated":
        print("motsfusion-jax synth: PointRCNN detections exist for the KITTI replay only", file=sys.stderr)
        return 2
    scene = synth_street(seed=args.seed, num_frames=args.frames, name=args.name)
    _report_scene(write_sequence(scene, _sensor_config(args), args.out, png_compression=args.png_compression), args.out)
    return 0


KITTI_ROOT_VARIABLE = "MOTSFUSION_KITTI_ROOT"


def _add_kitti_root(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--kitti-root", type=Path, default=None,
                        help=f"KITTI tracking folder with calib/, poses/, label_02/ (default: ${KITTI_ROOT_VARIABLE}; "
                        "docs/data.md says where to get it)")


def _kitti_root(args: argparse.Namespace, command: str) -> Path | None:
    """``--kitti-root``, else the environment's ``MOTSFUSION_KITTI_ROOT``; None (and a line saying so) if neither."""
    root = args.kitti_root or os.environ.get(KITTI_ROOT_VARIABLE)
    if not root:
        print(f"motsfusion-jax {command}: give the KITTI tracking folder with --kitti-root DIR or {KITTI_ROOT_VARIABLE}=DIR "
              "(calib/, poses/, label_02/; docs/data.md says where to get it)", file=sys.stderr)
        return None
    return Path(root)


def _cmd_replay(args: argparse.Namespace) -> int:
    """Render a real KITTI sequence's trajectories into a sequence folder."""
    from ..host.errors import FormatError
    from ..host.formats.kitti import read_poses
    from ..scenes import replay_kitti, write_sequence
    from ..scenes.replay import parse_frame_range

    root = _kitti_root(args, "replay")
    if root is None:
        return 2
    poses = root / "poses" / f"{args.seq}.txt"
    if not poses.is_file():
        print(f"motsfusion-jax replay: no sequence {args.seq} under {root} ({poses} is missing)", file=sys.stderr)
        return 2
    try:
        frames = parse_frame_range(args.frames, len(read_poses(poses)))
        scene = replay_kitti(root, args.seq, frames=frames)
        stats = write_sequence(scene, _sensor_config(args), args.out, kitti_root=root, png_compression=args.png_compression)
    except (FormatError, ValueError) as err:
        print(f"motsfusion-jax replay: {err}", file=sys.stderr)
        return 2
    _report_scene(stats, args.out)
    return 0


def _sequences_to_track(root: Path, seqmap: Path | None) -> list[str]:
    from ..host.formats.kitti import read_seqmap
    from ..host.validate import sequence_names

    if seqmap is not None:
        return [entry.name for entry in read_seqmap(seqmap)]
    return sequence_names(root)


def _output_folder_problem(path: Path | None, flag: str) -> str | None:
    """Why ``path`` cannot take result files, checked before any work."""
    from ..host.sequence import path_problem

    if path is None:
        return None
    problem = path_problem(path, "folder")
    if problem:
        return f"{flag} {path} is {problem}"
    parent = next((p for p in path.parents if p.exists()), Path("."))
    if not path.exists() and not parent.is_dir():
        return f"{flag} {path}: {parent} is not a folder"
    return None


def _finished(args, name: str) -> bool:
    """A sequence is finished when its details are there (`track` writes them last) and, with --boxes-out, its boxes too."""
    return (args.out / "details" / f"{name}.json").is_file() and (args.boxes_out is None or (args.boxes_out / f"{name}.txt").is_file())


def _cmd_track(args: argparse.Namespace) -> int:
    """Track every sequence of a sequence folder and write KITTI MOTS result files."""
    from ..host.errors import FormatError
    from ..host.sequence import SequenceFolder, evidence_for
    from ..host.validate import check_mode_inputs, validate_sequences

    if args.address and args.executor != "ray":
        print("motsfusion-jax track: --address needs --executor ray", file=sys.stderr)
        return 2
    if args.out is None and args.boxes_out is None:
        print("motsfusion-jax track: give --out (KITTI MOTS results), --boxes-out (KITTI tracking results), or both",
              file=sys.stderr)
        return 2
    args.mots = args.out is not None  # without --out: boxes only, the details beside them
    args.out = args.boxes_out if args.out is None else args.out
    for path, flag in ((args.out, "--out"), (args.boxes_out, "--boxes-out")):
        problem = _output_folder_problem(path, flag)
        if problem:
            print(f"motsfusion-jax track: {problem}", file=sys.stderr)
            return 2
    if not args.seq_root.is_dir():
        what = "does not exist" if not args.seq_root.exists() else "is not a folder"
        print(f"motsfusion-jax track: --seq-root {args.seq_root} {what}", file=sys.stderr)
        return 2
    try:
        names = _sequences_to_track(args.seq_root, args.seqmap)
    except FormatError as err:
        print(f"motsfusion-jax track: {err}", file=sys.stderr)
        return 2
    if not names:
        where = (f"{args.seqmap}: the seqmap lists no sequence" if args.seqmap else
                 f"no sequences under {args.seq_root} (need calib/SEQ.txt and poses/SEQ.txt, see docs/data.md)")
        print(f"motsfusion-jax track: {where}", file=sys.stderr)
        return 2
    try:
        from ..tracking import load_config
        configs = load_config(args.config)
    except FormatError as err:
        print(f"motsfusion-jax track: {err}", file=sys.stderr)
        return 2
    if args.evidence is not None:
        configs = configs.replace(fusion={"evidence": args.evidence})
    if args.motion_model is not None:
        from ..tracking.motion_files import load

        configs = configs.replace(merging={"motion_model": args.motion_model})
        try:
            load(args.motion_model, configs.merging)  # a typo or a broken file is found before any work
        except ValueError as err:
            print(f"motsfusion-jax track: --motion-model: {err}", file=sys.stderr)
            return 2
    report = validate_sequences(args.seq_root, names)
    problems, notes = list(report.problems), []
    requested = configs.fusion.evidence
    inputs = {name: SequenceFolder(args.seq_root, name).inputs() for name in names}
    boxed = [name for name in names if evidence_for(requested, inputs[name]) == "boxes"]
    for name in names:
        missing, said = check_mode_inputs(args.seq_root, name, args.mode, requested)
        problems += missing
        notes += said
    boxes_only = [name for name in boxed if "masks" not in inputs[name]]
    if boxes_only and args.boxes_out is None:
        problems.append(f"motsfusion-jax track: {len(boxes_only)} sequence(s) ({_names(boxes_only)}) have 3D detections and no "
                        "masks, so their tracks are boxes, written as KITTI tracking results: give --boxes-out DIR")
    if problems:
        for problem in problems:
            print(problem, file=sys.stderr)
        print(f"motsfusion-jax track: {len(problems)} problem(s) in the input of {len(names)} sequence(s), nothing tracked "
              f"(motsfusion-jax validate {args.seq_root} checks every file)", file=sys.stderr)
        return 2
    if boxed:
        why = "" if requested == "boxes" else ": they lack the masks, flow or depth the paper's fusion reads"
        notes.append(f"{_names(boxed)}: tracked from their 3D boxes (box evidence{why}; docs/tracking.md)")
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    return _track_all(args, names, configs)


def _names(names: list[str], shown: int = 4) -> str:
    """``0000, 0001, 0003 and 9 more``."""
    return ", ".join(names[:shown]) + (f" and {len(names) - shown} more" if len(names) > shown else "")


def _cmd_train_prior(args: argparse.Namespace) -> int:
    """Replay KITTI sequences, collect the tracker's tracklet ends with their true futures, train a motion prior."""
    args.kitti_root = _kitti_root(args, "train-prior")
    if args.kitti_root is None:
        return 2
    training = [s for s in args.seqs.split(",") if s]
    held_out = [s for s in (args.val_seqs or "").split(",") if s]
    both = sorted(set(training) & set(held_out))
    problems = []
    if not training:
        problems.append("--seqs names no sequence")
    if both:
        problems.append(f"--val-seqs repeats training sequence(s) {', '.join(both)}: validation must be on other sequences")
    missing = [s for s in training + held_out
               if not all((Path(args.kitti_root) / d / f"{s}.txt").is_file() for d in ("calib", "poses", "label_02"))]
    if missing:
        problems.append(f"no KITTI sequence {', '.join(missing)} under {args.kitti_root} (need calib/, poses/, label_02/; see docs/data.md)")
    if args.merge_weight < 0:
        problems.append(f"--merge-weight must be at least 0, got {args.merge_weight}")
    if args.out.is_dir():
        problems.append(f"--out {args.out} is a folder; give the prior's file name, e.g. {args.out / 'prior.eqx'}")
    elif args.out.suffix != ".eqx":
        problems.append(f"--out {args.out}: a motion prior file ends in .eqx (track --motion-model tells them by that)")
    module = model = None
    if args.model is not None and not problems:
        try:
            module, model = _model_file(args.model)
        except (OSError, ValueError, SyntaxError) as err:
            problems.append(str(err))
    if problems:
        for problem in problems:
            print(f"motsfusion-jax train-prior: {problem}", file=sys.stderr)
        return 2

    from ..core.motion_model import ConstantTurn
    from ..prior.data import PriorSamples, collect_samples, samples_folder
    from ..prior.training import TrainConfig, evaluate, loss_curve, train_model, train_prior
    from ..tracking.motion_files import save

    folder = samples_folder(args.samples)
    workers = args.workers or min(os.cpu_count() or 1, len(training + held_out))
    samples = collect_samples(args.kitti_root, training + held_out, folder, workers, fresh=args.fresh)
    train = PriorSamples.concatenate([samples[s] for s in training])
    val = PriorSamples.concatenate([samples[s] for s in held_out]) if held_out else None
    if len(train) < MIN_PRIOR_SAMPLES:
        print(f"motsfusion-jax train-prior: warning: only {len(train)} tracklet ends to train on (fewer than "
              f"{MIN_PRIOR_SAMPLES}): the prior will fit these few ends, not motion; train on more sequences", file=sys.stderr)
    print(f"{len(train)} tracklet ends from {len(training)} sequence(s) for training"
          + (f", {len(val)} from {len(held_out)} for validation" if val is not None else "") + f" (samples in {folder})",
          file=sys.stderr)
    config = TrainConfig(width=args.width, depth=args.depth, epochs=args.epochs, merge_weight=args.merge_weight, seed=args.seed)
    import shlex

    command = "motsfusion-jax " + shlex.join(args.argv)
    info = {"trained_on": training, "validated_on": held_out, "epochs": args.epochs, "merge_weight": args.merge_weight,
            "seed": args.seed, "command": command}
    if args.model is None:
        result = train_prior(train, val, config, info=info)
        save(result.prior, args.out)
    else:
        result = train_model(model, train, val, config, loss=getattr(module, "loss", None))
        save(result.prior, args.out, source=args.model, config=config.merge, info=info)
    curve = args.out.with_suffix(".png")
    loss_curve(result, curve, f"motion prior: {len(training)} training sequence(s)")
    baseline = ConstantTurn()
    cap = config.nll_cap
    lines = [f"kept the weights of epoch {result.best_epoch + 1} of {args.epochs}",
             f"NLL per (end, frame), each capped at {cap:g} nats as in training: training {evaluate(result.prior, train, cap):.3f} "
             f"(the paper's constant-turn model {evaluate(baseline, train, cap):.3f})"]
    if val is not None:
        lines.append(f"NLL per (end, frame), validation: {evaluate(result.prior, val, cap):.3f} "
                     f"(constant turn {evaluate(baseline, val, cap):.3f})")
    lines.append(f"wrote {args.out} (track --motion-model {args.out}) and the loss curve {curve}")
    print("\n".join(lines))
    return 0


def _track_all(args, names: list[str], configs) -> int:
    from ..host.errors import FormatError
    from .executors import say_what_is_done, track_one

    args.progress = {"total": names, "finished": [], "current": []}
    todo = []
    for name in names:
        if args.resume and _finished(args, name):
            print(f"{name}: {args.out / 'details' / (name + '.json')} exists, skipped (--resume)")
            args.progress["finished"].append(name)
        else:
            todo.append(name)
    workers = min(args.workers or os.cpu_count() or 1, len(todo)) if todo else 1
    if args.executor == "ray" and todo:
        from .executors import RayExecutor, drive

        return drive(args, todo, configs, RayExecutor(args.address, args.workers))
    if workers <= 1:
        for name in todo:
            args.progress["current"] = [name]
            try:
                line = track_one(args.seq_root, name, args.mode, configs, args.out, args.boxes_out, True, args.mots)
            except (FormatError, ValueError) as err:
                print(f"motsfusion-jax track: {err}", file=sys.stderr)
                say_what_is_done(args, "stopped")
                return 2
            args.progress["finished"].append(name)
            args.progress["current"] = []
            print(line)
        return 0
    from .executors import LocalExecutor, drive

    return drive(args, todo, configs, LocalExecutor(workers))


def _model_file(path: Path):
    """The module of a ``--model`` file and its untrained model (a ValueError saying what is wrong)."""
    import equinox as eqx

    from ..tracking.motion_files import MotionModelError, load_source

    if not path.is_file():
        raise ValueError(f"--model {path}: no such file")
    module, model = load_source(path)
    if not isinstance(model, eqx.Module):
        raise MotionModelError(path, f"motion_model(config) returned {type(model).__name__}, not an equinox module with summarise and predict")
    if not any(eqx.is_inexact_array(leaf) for leaf in jax_leaves(model)):
        raise MotionModelError(path, "the model has no floating-point array to train (parameters are jnp arrays, not Python floats)")
    return module, model


def jax_leaves(tree) -> list:
    import jax

    return jax.tree_util.tree_leaves(tree)


def _prior_samples(args, command: str, names: list[str]):
    """The kept (or newly made) samples of ``names``, or None after saying why not."""
    args.kitti_root = _kitti_root(args, command)
    if args.kitti_root is None:
        return None
    missing = [s for s in names if not all((Path(args.kitti_root) / d / f"{s}.txt").is_file() for d in ("calib", "poses", "label_02"))]
    if not names or missing:
        print(f"motsfusion-jax {command}: " + (f"no KITTI sequence {', '.join(missing)} under {args.kitti_root} (need calib/, "
              "poses/, label_02/; see docs/data.md)" if missing else "--seqs names no sequence"), file=sys.stderr)
        return None
    from ..prior.data import collect_samples, samples_folder

    workers = args.workers or min(os.cpu_count() or 1, len(names))
    return collect_samples(args.kitti_root, names, samples_folder(args.samples), workers)


def _cmd_eval_prior(args: argparse.Namespace) -> int:
    """A motion model's FDE and NLL at fixed horizons against the baselines, on replayed KITTI sequences."""
    names = [s for s in args.seqs.split(",") if s]
    fit = [s for s in args.fit_seqs.split(",") if s]
    try:
        horizons = tuple(int(h) for h in args.horizons.split(","))
    except ValueError:
        horizons = ()
    if not horizons or min(horizons) < 1:
        print(f"motsfusion-jax eval-prior: --horizons must be positive frame counts, e.g. 5,10,20; got {args.horizons!r}", file=sys.stderr)
        return 2
    from ..tracking.motion_files import load

    try:
        model = load(args.model)
    except ValueError as err:
        print(f"motsfusion-jax eval-prior: {err}", file=sys.stderr)
        return 2
    samples = _prior_samples(args, "eval-prior", names + [s for s in fit if s not in names])
    if samples is None:
        return 2
    from ..prior.data import PriorSamples
    from ..prior.evaluation import compare, comparison_table

    test = PriorSamples.concatenate([samples[s] for s in names])
    longest = test.targets.shape[1]
    if max(horizons) > longest:
        print(f"motsfusion-jax eval-prior: the samples hold {longest} frames of each end's future; --horizons {args.horizons} "
              "reaches past it", file=sys.stderr)
        return 2
    fit_on = PriorSamples.concatenate([samples[s] for s in fit]) if fit else None
    errors = compare(model, f"{args.model}", test, fit_on, horizons)
    print(f"{len(test)} tracklet ends of {', '.join(names)}; baselines' noise chosen on {', '.join(fit) if fit else 'the same sequences'}")
    print(comparison_table(errors))
    if args.json:
        from ..host.textfile import write_text_atomic

        write_text_atomic(args.json, json.dumps({"sequences": names, "fit_on": fit or names, "horizons": list(horizons),
                                                 "errors": errors}, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def _cmd_export_prior_data(args: argparse.Namespace) -> int:
    """The tracklet-end samples of some replayed KITTI sequences, with the built-in prior's features, as one .npz."""
    if args.out.suffix != ".npz" or args.out.is_dir():
        print(f"motsfusion-jax export-prior-data: --out {args.out}: give a file name ending in .npz", file=sys.stderr)
        return 2
    names = [s for s in args.seqs.split(",") if s]
    samples = _prior_samples(args, "export-prior-data", names)
    if samples is None:
        return 2
    from ..prior.data import export_samples

    n = export_samples(samples, names, args.out)
    print(f"wrote {args.out}: {n} tracklet ends of {len(names)} sequence(s)")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    """Score KITTI MOTS results against the ground truth of a sequence folder."""
    import json

    from ..evaluation import evaluate_mots, summary_table
    from ..evaluation.mot import REPORTED_BOXES, evaluate_boxes
    from ..host.errors import FormatError
    from ..host.textfile import write_text_atomic

    try:
        if args.boxes:
            result = evaluate_boxes(args.gt, args.results, seqmap=args.seqmap)
        else:
            result = evaluate_mots(args.gt, args.results, seqmap=args.seqmap)
    except FormatError as err:
        print(f"motsfusion-jax eval: {err}", file=sys.stderr)
        return 2
    print(f"{len(result['sequences'])} sequence(s), {sum(result['sequences'].values())} frames: {args.results}")
    for line in _provenance_lines(args.results, result["sequences"]):
        print(line)
    if args.boxes:
        print(f"{'class':<12}" + "".join(f"{k:>8}" for k in REPORTED_BOXES))
        for name, r in [*result["per_class"].items(), ("overall", result["overall"])]:
            print(f"{name:<12}" + "".join(f"{r[k]:>8.2f}" if isinstance(r[k], float) else f"{r[k]:>8d}" for k in REPORTED_BOXES))
    else:
        print(summary_table(result))
    if args.json:
        write_text_atomic(args.json, json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def _provenance_lines(results: Path, names) -> list[str]:
    """What made the results being scored, from the details `track` wrote beside them (RESULTS/details/SEQ.json):
    one line per distinct provenance with the sequences it covers, and the sequences without details."""
    import json

    from ..tracking.provenance import summary

    groups: dict[str, list[str]] = {}
    for name in names:
        path = Path(results) / "details" / f"{name}.json"
        try:
            found = json.loads(path.read_text()).get("provenance")
        except (OSError, ValueError):
            found = None
        groups.setdefault(summary(found) if found else "", []).append(name)
    lines = [f"made by {key} ({_names(seqs)})" for key, seqs in groups.items() if key]
    if "" in groups:
        lines.append(f"provenance unknown for {_names(groups[''])}: no details/SEQ.json with a provenance beside the results")
    return lines


def _cmd_demo(args: argparse.Namespace) -> int:
    """The main job on the built-in default: every mode on the synthetic street, scored, with pictures."""
    import time

    from .demo import run_demo, table_rows

    start = time.perf_counter()
    metrics = run_demo(args.out, frames=args.frames, seed=args.seed, pictures=not args.no_pictures)
    print("\n".join(table_rows(metrics)))
    full = metrics["full"].get("merges", {})
    if full:
        print(f"3D merging (full): {full['links']} merges, {full['correct_links']} correct, {full['wrong_links']} wrong; "
              f"{full['gaps_bridged']} of {full['gaps_detected_both_sides']} full-occlusion gaps bridged "
              f"(of {full['gaps']}; the others lack a detection on one side)")
    print(f"wrote {args.out}/ (data/, results/MODE/, metrics.json, table.md, pictures/) in {time.perf_counter() - start:.0f} s")
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    """Pictures of a result folder: overlays (PNG, a video), bird's-eye tracks, and optionally reconstructions."""
    from ..host.errors import FormatError
    from . import plots

    try:
        written = plots.plot_results(args.seq_root, args.results, args.out, args.seq, video=not args.no_video,
                                     say=lambda line: print(line, file=sys.stderr))
        if args.reconstruct:
            written += plots.reconstructions(args.seq_root, args.results, args.out, args.seq, args.reconstruct)
    except (FormatError, ValueError) as err:
        print(f"motsfusion-jax plot: {err}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    """Print the configuration defaults (a TOML file `--config` accepts)."""
    from ..tracking.config import defaults_toml

    print(defaults_toml(), end="")
    return 0


def _at_least(minimum: int):
    """An argparse type: an integer >= ``minimum`` (argparse's own message and exit status 2 otherwise)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value
    return parse


def _add_sensor_options(parser: argparse.ArgumentParser, detections: list[str]) -> None:
    parser.add_argument("--depth", choices=["stereo", "lidar", "mono", "none"], default="stereo", help="depth sensor model (default stereo)")
    parser.add_argument("--detections", choices=detections, default="simulated", help="detection source (default simulated)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="sequence folder to write (docs/data.md layout)")
    parser.add_argument("--png-compression", type=int, choices=range(10), metavar="0-9", default=None,
                        help="zlib level of the flow and depth PNGs: 0 writes and decodes fastest (the tracker reads "
                        "faster) for about 2.3 times the disk; default OpenCV's (docs/scenes.md)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motsfusion-jax",
        description="MOTSFusion multi-object tracking and segmentation on a JAX geometry core.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    info = sub.add_parser("info", help="show versions and the JAX devices in use",
                          description="Print the versions of the packages the tracker runs on, JAX's backend and its devices.")
    info.set_defaults(func=_cmd_info)
    validate = sub.add_parser(
        "validate",
        help="check KITTI / KITTI MOTS files or sequence folders",
        description="Check files or whole sequence folders (format by extension and folder, see docs/data.md). "
        "Prints one FILE:LINE: message line per problem; exits 0 when all are valid, 2 otherwise.",
    )
    validate.add_argument("paths", nargs="+", metavar="PATH",
                          help="a file (its format follows from its name and folder) or a folder of sequences")
    validate.add_argument("-v", "--verbose", action="store_true", help="name each sequence as it is checked")
    validate.set_defaults(func=_cmd_validate)

    synth = sub.add_parser("synth", help="render the built-in synthetic street into a sequence folder",
                           description="Render the procedural street (no data files; seeded, byte-identical for a seed).")
    synth.add_argument("--frames", type=_at_least(2), default=100, help="number of frames, at least 2 (default 100)")
    synth.add_argument("--name", default="synth", help="sequence name (default synth)")
    _add_sensor_options(synth, ["simulated"])
    synth.set_defaults(func=_cmd_synth)

    replay = sub.add_parser("replay", help="render a real KITTI sequence (labels, poses, calibration) into a sequence folder",
                            description="Replay the real trajectories, occlusions and ego-motion of a KITTI sequence.")
    _add_kitti_root(replay)
    replay.add_argument("--seq", required=True, help="sequence, e.g. 0001")
    replay.add_argument("--frames", help="frame range A:B (B exclusive), default all")
    _add_sensor_options(replay, ["simulated", "pointrcnn"])
    replay.set_defaults(func=_cmd_replay)

    track = sub.add_parser("track", help="track the sequences of a sequence folder, writing KITTI MOTS results",
                           description="Track every sequence found in --seq-root (or those of --seqmap), after checking every input the mode needs; "
                           "writes OUT/SEQ.txt (KITTI MOTS) and OUT/details/SEQ.json (tracks, merges, recovered frames: what plot draws). "
                           "The result file is written last: --resume skips exactly the sequences that have one.")
    track.add_argument("--seq-root", type=Path, required=True, help="sequence folder (docs/data.md layout)")
    track.add_argument("--out", type=Path, help="results folder: one KITTI MOTS file per sequence, and details/ "
                       "(default with --boxes-out: no MOTS files, the details under --boxes-out)")
    track.add_argument("--mode", choices=MODES, default="full",
                       help="oracle: ground-truth association; 2d: stage-1 tracklets; nofill: + 3D merging; "
                       "full: + missing-detection recovery (default); online: forward-only merging and filling")
    track.add_argument("--config", type=Path, help="TOML file overriding thresholds (motsfusion-jax config --print shows them)")
    track.add_argument("--seqmap", type=Path, help="track only the sequences of this seqmap")
    track.add_argument("--motion-model", metavar="NAME|FILE",
                       help="how merging and recovery predict an object's motion: constant-turn (the paper, default), "
                       "stationary, learned (the shipped prior, docs/motion_prior.md), a prior file from train-prior (.eqx), "
                       "or a Python file defining motion_model(config) (docs/core.md)")
    track.add_argument("--boxes-out", type=Path, help="also write the tracks' boxes as KITTI tracking results here (depth "
                       "evidence: without recovered entries, MOT mode); needed for sequences of 3D boxes without masks")
    track.add_argument("--evidence", choices=("auto", "depth", "boxes", "both"), default=None,
                       help="what measures objects in 3D: depth (masks through the depth map and the flow, the paper), "
                       "boxes (the 3D detector's boxes: detections/pointrcnn/), both (the paper's stages, each centre "
                       "from its detection's 3D box), or auto (boxes where the detections carry 3D boxes, else depth; "
                       "the default, [fusion] evidence in --config)")
    track.add_argument("--resume", action="store_true", help="skip sequences whose result file already exists")
    track.add_argument("--workers", type=_at_least(1), default=None,
                       help="sequences tracked in parallel worker processes (default: one per CPU core, at most one per "
                       "sequence); results are identical whatever the number. With --executor ray and no --address: "
                       "the CPUs of the local Ray instance")
    track.add_argument("--executor", choices=("local", "ray"), default="local",
                       help="local: worker processes on this machine (default); ray: one Ray task per sequence, on this "
                       "machine or a cluster (pip install -e '.[ray]'; docs/scaling.md)")
    track.add_argument("--address", metavar="ADDR",
                       help="with --executor ray: the cluster to join (ray start --head prints it; 'auto' finds a running one)")
    track.set_defaults(func=_cmd_track)

    prior = sub.add_parser("train-prior", help="train a learned motion prior on replayed KITTI sequences",
                           description="Replay KITTI sequences in memory (simulated detections, stereo depth), run stages 1-3 "
                           "on them, and train a motion prior on the tracklet ends against the ground-truth futures "
                           "(docs/motion_prior.md). Writes OUT (the prior, for track --motion-model OUT) and OUT with .png "
                           "(the loss curve). The samples of each sequence are kept (--samples) and reused.")
    _add_kitti_root(prior)
    prior.add_argument("--seqs", default="0000,0001,0003,0004,0005,0009,0011,0012,0015,0017,0019,0020",
                       help="comma-separated training sequences (default the twelve KITTI training sequences with PointRCNN detections)")
    prior.add_argument("--val-seqs", default="", help="comma-separated held-out sequences: the validation loss per "
                       "epoch, and the epoch whose weights are kept (default none: the last epoch)")
    prior.add_argument("--out", type=Path, required=True, help="the prior file to write (.eqx)")
    prior.add_argument("--epochs", type=_at_least(1), default=150, help="passes over the training ends (default 150)")
    prior.add_argument("--width", type=_at_least(1), default=32, help="hidden units per layer (default 32)")
    prior.add_argument("--depth", type=_at_least(1), default=2, help="hidden layers (default 2)")
    prior.add_argument("--merge-weight", type=float, default=0.0,
                       help="weight of the loss on the merge decision (true and false candidate pairs; default 0: likelihood only)")
    prior.add_argument("--seed", type=int, default=0, help="initial weights and minibatch order (default 0)")
    prior.add_argument("--workers", type=_at_least(1), default=None,
                       help="sequences replayed in parallel processes (default one per CPU core)")
    prior.add_argument("--samples", type=Path, default=None,
                       help="folder for the per-sequence samples (default ~/.cache/motsfusion-jax/prior-samples)")
    prior.add_argument("--fresh", action="store_true", help="replay and track every sequence again, ignoring kept samples")
    prior.add_argument("--model", type=Path, metavar="FILE.py",
                       help="train your own model instead of the built-in MLP: a Python file whose motion_model(config) "
                       "returns an equinox module with summarise and predict (and optionally loss(model, state, targets, "
                       "mask, backward)); its floating-point arrays are trained (docs/motion_prior.md; examples/*_prior.py)")
    prior.set_defaults(func=_cmd_train_prior)

    def sample_options(p, what: str):
        _add_kitti_root(p)
        p.add_argument("--seqs", required=True, help=f"comma-separated KITTI sequences {what}")
        p.add_argument("--workers", type=_at_least(1), default=None, help="sequences replayed in parallel processes (default one per core)")
        p.add_argument("--samples", type=Path, default=None,
                       help="folder of the kept per-sequence samples (default ~/.cache/motsfusion-jax/prior-samples, as train-prior)")

    ev_prior = sub.add_parser("eval-prior", help="how well a motion model predicts, against constant turn, straight line and a Kalman filter",
                              description="Final displacement error (m) and NLL at fixed horizons of a motion model's predictions "
                              "for the tracklet ends of replayed KITTI sequences, beside the paper's constant turn, a straight "
                              "line and a constant-velocity Kalman filter, their noise chosen on --fit-seqs (default: the "
                              "evaluated sequences themselves, in the baselines' favour).")
    sample_options(ev_prior, "to evaluate on")
    ev_prior.add_argument("--model", default="learned", metavar="NAME|FILE",
                          help="as track --motion-model: learned (default), constant-turn, a .eqx from train-prior, a .py file")
    ev_prior.add_argument("--fit-seqs", default="", help="sequences the baselines' noise is chosen on (default: --seqs)")
    ev_prior.add_argument("--horizons", default="5,10,20", help="frames ahead (default 5,10,20)")
    ev_prior.add_argument("--json", type=Path, help="also write every number to this JSON file")
    ev_prior.set_defaults(func=_cmd_eval_prior)

    export = sub.add_parser("export-prior-data", help="write the tracklet-end samples of replayed KITTI sequences as .npz",
                            description="The samples train-prior learns from, for other frameworks: per tracklet end its trusted "
                            "object-centric steps, measured centre and covariance, the built-in prior's features, class, "
                            "direction, sequence, frame and true future centres (docs/motion_prior.md lists the arrays).")
    sample_options(export, "to export")
    export.add_argument("--out", type=Path, required=True, help="the .npz file to write")
    export.set_defaults(func=_cmd_export_prior_data)

    evaluate = sub.add_parser("eval", help="score KITTI MOTS results (HOTA, sMOTSA, MOTSA, IDS, ...)",
                              description="Ground truth at GT/instances_txt/SEQ.txt, results at RESULTS/SEQ.txt; metrics from TrackEval.")
    evaluate.add_argument("--gt", type=Path, required=True, help="sequence folder with instances_txt/")
    evaluate.add_argument("--results", type=Path, required=True, help="folder of KITTI MOTS result files")
    evaluate.add_argument("--seqmap", type=Path, help="sequences and frame counts (default: every ground-truth file)")
    evaluate.add_argument("--json", type=Path, help="also write every number to this JSON file")
    evaluate.add_argument("--boxes", action="store_true",
                          help="KITTI MOT on boxes instead: ground truth GT/label_02/SEQ.txt, KITTI tracking result files; IDS and IDS*")
    evaluate.set_defaults(func=_cmd_eval)

    demo = sub.add_parser("demo", help="run every mode on the built-in synthetic street, score them, draw pictures",
                          description="Generates the synthetic street (seed 0), tracks it as oracle / 2D / no fill / full / online, "
                          "prints the paper's table and writes results, metrics and pictures.")
    demo.add_argument("--out", type=Path, default=Path("motsfusion-demo"), help="output folder (default ./motsfusion-demo)")
    demo.add_argument("--frames", type=_at_least(2), default=100, help="frames of the street, at least 2 (default 100)")
    demo.add_argument("--seed", type=int, default=0, help="scene and sensor seed (default 0)")
    demo.add_argument("--no-pictures", action="store_true", help="skip the pictures")
    demo.set_defaults(func=_cmd_demo)

    plot = sub.add_parser("plot", help="draw overlays, bird's-eye tracks and reconstructions for a result folder",
                          description="Draw a result folder of track: per-frame mask overlays (PNG and a video), the bird's-eye "
                          "view of the tracks (needs details/SEQ.json), and optionally the longest tracklets' reconstructions.")
    plot.add_argument("--seq-root", type=Path, required=True, help="the sequence folder that was tracked")
    plot.add_argument("--results", type=Path, required=True, help="result folder (SEQ.txt and details/SEQ.json from track)")
    plot.add_argument("--out", type=Path, required=True, help="folder for the pictures and the video")
    plot.add_argument("--seq", action="append", help="only this sequence (repeatable)")
    plot.add_argument("--reconstruct", type=int, metavar="N", default=0,
                      help="also draw the N longest tracklets' dynamic reconstructions (re-runs stages 1 and 3)")
    plot.add_argument("--no-video", action="store_true", help="no video (H.264 MP4 where OpenCV can encode it, else VP8 WebM)")
    plot.set_defaults(func=_cmd_plot)

    config = sub.add_parser("config", help="show the configuration defaults (TOML)",
                            description="Print every threshold with its default, as a TOML file that track --config accepts.")
    config.add_argument("--print", action="store_true", help="print the defaults (what the bare command does too)")
    config.set_defaults(func=_cmd_config)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if not hasattr(args, "func"):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        # every file is written atomically, so what is there is whole; say what is not
        if args.command == "track":
            from .executors import say_what_is_done

            say_what_is_done(args, "interrupted")
        elif args.command in ("replay", "synth"):
            print(f"motsfusion-jax {args.command}: interrupted; nothing of this sequence was moved into {args.out} (an earlier "
                  f"render of it is unchanged; the partial one is in {args.out}/.rendering-*, removed by the next run)",
                  file=sys.stderr)
        elif args.command == "train-prior":
            print(f"motsfusion-jax train-prior: interrupted; {args.out} was not written. The samples of every sequence "
                  f"that was finished are kept and the next run reuses them", file=sys.stderr)
        elif args.command == "demo":
            print(f"motsfusion-jax demo: interrupted; what {args.out} holds is whole but not every file is there: "
                  f"run the demo again", file=sys.stderr)
        else:
            print(f"motsfusion-jax {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
