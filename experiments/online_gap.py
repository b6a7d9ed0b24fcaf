"""The online mode against the full mode as they ship, on the KITTI replay, per sequence.

Both modes track every sequence with the shipped configuration (``load_config(None)``, the output policy
included), on the replay with stereo depth and the simulated detector, and are scored with TrackEval per
class, pooled and per sequence.  The shipped policy was chosen on all twelve sequences (``tune.py``), so
these are not held-out figures; what they measure is the distance between the two modes under one policy.

Several ``--noise-seeds`` render the replay once per seed of its sensor noise (detector, depth, flow); seed 0
is the one every other experiment renders with, so the others are the same trajectories under noise that no
setting was chosen on.

    python experiments/online_gap.py --kitti-root KITTI [--noise-seeds 0,1] [--workers 2] [--work DIR] [--resume] [--out DIR]
"""

from __future__ import annotations

from concurrent.futures import as_completed
from pathlib import Path

import common
from tqdm import tqdm

from motsfusion_jax.host.workers import worker_pool

MODES = ("full", "online")
CLASSES = {1: "car", 2: "pedestrian"}
COLUMNS = ("HOTA", "DetA", "AssA", "sMOTSA", "IDS", "FP", "FN")


def _track(data: str, seq: str, results: str) -> str:
    from motsfusion_jax.host.sequence import Sequence
    from motsfusion_jax.tracking import load_config, track_sequence
    from motsfusion_jax.tracking.result import write_result

    sequence = Sequence.load(data, seq)
    cache: dict = {}
    for mode in MODES:
        write_result(Path(results) / mode, track_sequence(sequence, mode, load_config(None), cache=cache), sequence)
    return seq


def _score(data: str, results: str, seq: str) -> tuple[str, dict]:
    from motsfusion_jax.evaluation.mots import load_sequence, sequence_metrics
    from motsfusion_jax.host.formats.kitti import read_poses

    n = len(read_poses(Path(data) / "poses" / f"{seq}.txt"))
    out = {}
    for mode in MODES:
        frames = load_sequence(Path(data) / "instances_txt" / f"{seq}.txt", Path(results) / mode / f"{seq}.txt", n)
        out.update({(mode, cls): sequence_metrics(frames, cid) for cid, cls in CLASSES.items()})
    return seq, out


def main(argv=None) -> int:
    from motsfusion_jax.evaluation.mots import combined

    p = common.parser(__doc__.split("\n\n")[0])
    p.add_argument("--noise-seeds", default="0", help="comma-separated seeds of the replay's sensor noise (default 0, "
                   "the seed every other experiment renders with; no setting was chosen under another)")
    args = p.parse_args(argv)
    seqs, noise_seeds = args.seqs.split(","), [int(v) for v in args.noise_seeds.split(",")]
    common.check_root(args.kitti_root, seqs)
    rows, report = [], {"command": common.command_line(), "sequences": seqs, "noise_seeds": noise_seeds, "classes": {}}
    for seed in noise_seeds:
        data = common.render(args, seqs, "stereo", "simulated", seed=seed)
        results = args.work / "results" / f"shipped-{data.name}"
        todo = [s for s in seqs if not (args.resume and all((results / m / f"{s}.txt").is_file() for m in MODES))]
        with worker_pool(args.workers) as pool:
            jobs = [pool.submit(_track, str(data), s, str(results)) for s in todo]
            for job in tqdm(as_completed(jobs), total=len(jobs), desc=f"tracking {data.name}", unit="seq"):
                job.result()
            scored = [pool.submit(_score, str(data), str(results), s) for s in seqs]
            raw = dict(job.result() for job in tqdm(scored, desc=f"scoring {data.name}", unit="seq"))
        for cls in CLASSES.values():
            pooled = {m: combined({s: raw[s][(m, cls)] for s in seqs}) for m in MODES}
            per_seq = {s: {m: combined({s: raw[s][(m, cls)]}) for m in MODES} for s in seqs}
            report["classes"].setdefault(cls, {})[str(seed)] = {"pooled": pooled, "per_sequence": per_seq}
            rows += [[cls, seed, "pooled", m, *(pooled[m][c] for c in COLUMNS)] for m in MODES]
            for s in seqs:
                if per_seq[s]["full"]["HOTA"] == 0 and per_seq[s]["online"]["HOTA"] == 0:
                    continue  # no ground truth of the class there
                gap = per_seq[s]["online"]["HOTA"] - per_seq[s]["full"]["HOTA"]
                rows.append([cls, seed, s, f"online - full: {gap:+.2f}" + (" (more than 1 below)" if gap < -1 else ""),
                             *(per_seq[s]["online"][c] for c in COLUMNS)])
    spread = []
    for cls, by_seed in report["classes"].items():
        gaps = [v["pooled"]["online"]["HOTA"] - v["pooled"]["full"]["HOTA"] for v in by_seed.values()]
        spread.append(f"{cls}: online - full {min(gaps):+.2f} to {max(gaps):+.2f} HOTA over the noise seeds")
    args.out.mkdir(parents=True, exist_ok=True)
    common.save_json(args.out / "online_gap.json", report)
    common.write_table(args.out / "online_gap.md", "The online mode against the full mode as they ship (KITTI replay)",
                       ["class", "noise seed", "sequences", "mode (per sequence: the online mode's row)", *COLUMNS], rows,
                       [f"Command: `{report['command']}`.", __doc__.split("\n\n")[1].replace("\n", " "),
                        ("Per-sequence rows are the online mode's, with its HOTA minus the full mode's; sequences "
                         "without ground truth of the class are left out."), "", "; ".join(spread) + "."])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
