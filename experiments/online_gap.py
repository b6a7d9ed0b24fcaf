"""The online mode against the full mode as they ship, on the KITTI replay, per sequence.

Both modes track every sequence with the shipped configuration (``load_config(None)``, the output policy
included), on the replay with stereo depth and the simulated detector, and are scored with TrackEval per
class, pooled and per sequence.  The shipped policy was chosen on all twelve sequences (``tune.py``), so
these are not held-out figures; what they measure is the distance between the two modes under one policy.

    python experiments/online_gap.py --kitti-root KITTI [--workers 2] [--work DIR] [--resume] [--out DIR]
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

    args = common.parser(__doc__.split("\n\n")[0]).parse_args(argv)
    seqs = args.seqs.split(",")
    common.check_root(args.kitti_root, seqs)
    data = common.render(args, seqs, "stereo", "simulated")
    results = args.work / "results" / f"shipped-{data.name}"
    todo = [s for s in seqs if not (args.resume and all((results / m / f"{s}.txt").is_file() for m in MODES))]
    with worker_pool(args.workers) as pool:
        jobs = [pool.submit(_track, str(data), s, str(results)) for s in todo]
        for job in tqdm(as_completed(jobs), total=len(jobs), desc="tracking", unit="seq"):
            job.result()
        scored = [pool.submit(_score, str(data), str(results), s) for s in seqs]
        raw = dict(job.result() for job in tqdm(scored, desc="scoring", unit="seq"))
    rows, report = [], {"command": common.command_line(), "sequences": seqs, "classes": {}}
    for cls in CLASSES.values():
        pooled = {m: combined({s: raw[s][(m, cls)] for s in seqs}) for m in MODES}
        per_seq = {s: {m: combined({s: raw[s][(m, cls)]}) for m in MODES} for s in seqs}
        report["classes"][cls] = {"pooled": pooled, "per_sequence": per_seq}
        rows += [[cls, "pooled", m, *(pooled[m][c] for c in COLUMNS)] for m in MODES]
        for s in seqs:
            if per_seq[s]["full"]["HOTA"] == 0 and per_seq[s]["online"]["HOTA"] == 0:
                continue  # no ground truth of the class there
            gap = per_seq[s]["online"]["HOTA"] - per_seq[s]["full"]["HOTA"]
            rows.append([cls, s, f"online - full: {gap:+.2f}" + (" (more than 1 below)" if gap < -1 else ""),
                         *(per_seq[s]["online"][c] for c in COLUMNS)])
    args.out.mkdir(parents=True, exist_ok=True)
    common.save_json(args.out / "online_gap.json", report)
    common.write_table(args.out / "online_gap.md", "The online mode against the full mode as they ship (KITTI replay)",
                       ["class", "sequences", "mode (per sequence: the online mode's row)", *COLUMNS], rows,
                       [f"Command: `{report['command']}`.", __doc__.split("\n\n")[1].replace("\n", " "),
                        ("Per-sequence rows are the online mode's, with its HOTA minus the full mode's; sequences "
                         "without ground truth of the class are left out.")])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
