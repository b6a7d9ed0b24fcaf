"""Where association is lost: each ground-truth track's life under this project and under the best peer.

AssA falls when a ground-truth object's matched frames carry several ids (fragments), when one id
covers several objects, and, through the matches it counts, when a track is found late or lost
early.  For every ground-truth track of a class this script matches each frame one to one (mask
IoU >= 0.5, most overlap first, as CLEAR matches) and counts, per sequence:

- ``start``: the object's frames before its first match (the detector's misses and the output
  policy's confirmation delay: a track is reported from its first detection only once confirmed);
- ``end``: its frames after its last match (a track lost at the end);
- ``inside``: unmatched frames between its first and last match (occlusions not bridged);
- ``switches``: changes of id between consecutive matched frames; `track_lives` also splits them into
  ``fragments`` (the new id holds no other object: the track was cut and a merge missed) and ``swaps``
  (the new id holds another object too: a wrong merge, or a track that went over to a neighbour);
- ``shared``: result ids matched to more than one ground-truth object (wrong merges).

The project is scored under the output policy its fold chose without the sequence (``tune.json``),
the peer under the setting chosen the same way (``peers.json``); run both first, with the same
``--out``.  Reads the result files under WORK/results; tracks nothing.

    python experiments/assa_audit.py --kitti-root KITTI --out DIR [--sources pointrcnn]
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import common
import numpy as np
import peers
import tune
from tqdm import tqdm

COUNTS = ("gt_tracks", "gt_frames", "matched", "start", "end", "inside", "switches", "shared")


def track_lives(frames, class_id: int) -> dict:
    """The counts of `COUNTS`, ``fragments`` and ``swaps`` over one sequence's ground-truth tracks of a class."""
    from scipy.optimize import linear_sum_assignment

    lives: dict[int, list[tuple[int, int | None]]] = defaultdict(list)
    owners: dict[int, set[int]] = defaultdict(set)
    for t, f in enumerate(frames):
        gt = np.flatnonzero(f.gt_classes == class_id)
        tr = np.flatnonzero(f.tr_classes == class_id)
        matched = {}
        if len(gt) and len(tr):
            iou = f.similarity[np.ix_(gt, tr)]
            rows, cols = linear_sum_assignment(-iou)
            matched = {int(f.gt_ids[gt[r]]): int(f.tr_ids[tr[c]]) for r, c in zip(rows, cols) if iou[r, c] >= 0.5}
        for g in gt:
            gid = int(f.gt_ids[g])
            lives[gid].append((t, matched.get(gid)))
            if gid in matched:
                owners[matched[gid]].add(gid)
    out = dict.fromkeys((*COUNTS, "fragments", "swaps"), 0)
    for life in lives.values():
        ids = [i for _, i in life]
        hit = [k for k, i in enumerate(ids) if i is not None]
        out["gt_tracks"] += 1
        out["gt_frames"] += len(life)
        out["matched"] += len(hit)
        if not hit:
            out["start"] += len(life)
            continue
        out["start"] += hit[0]
        out["end"] += len(life) - 1 - hit[-1]
        out["inside"] += hit[-1] - hit[0] + 1 - len(hit)
        run = [ids[k] for k in hit]
        changes = [b for a, b in zip(run, run[1:]) if a != b]
        out["switches"] += len(changes)
        out["swaps"] += sum(len(owners[b]) > 1 for b in changes)
        out["fragments"] += sum(len(owners[b]) == 1 for b in changes)
    out["shared"] = sum(len(g) > 1 for g in owners.values())
    return out


def _audit_sequence(data: str, unconfirmed: str, peer_results: str, seq: str, wanted: dict) -> tuple[str, dict]:
    """``wanted[(tracker, cls)]``: the project's held-out setting, or the peer's setting name."""
    from motsfusion_jax.evaluation.mots import CLASS_NAMES
    from motsfusion_jax.host.formats.kitti import read_poses

    class_ids = {name: cid for cid, name in CLASS_NAMES.items()}
    n = len(read_poses(Path(data) / "poses" / f"{seq}.txt"))
    out = {}
    _, apply = tune.policy_results(data, unconfirmed, seq, tune.SELECT_MODE)
    for (who, cls), setting in wanted.items():
        if who == "project":
            frames = apply(cls, setting)
        else:
            frames = peers.load_setting(Path(data), Path(peer_results), setting, seq, n)
        out[(who, cls)] = track_lives(frames, class_ids[cls])
    return seq, out


def main(argv=None) -> int:
    args, seqs = common.fold_arguments(__doc__.split("\n\n")[0], "assa_audit.py", argv)
    ours, theirs = (json.loads((args.out / f"{name}.json").read_text()) if (args.out / f"{name}.json").is_file()
                    else sys.exit(f"{args.out / name}.json is missing: run experiments/{name}.py --out {args.out} first")
                    for name in ("tune", "peers"))
    rows, report = [], {"command": common.command_line()}
    for source in args.sources.split(","):
        data = common.render(args, seqs, "stereo", source)
        unconfirmed = args.work / "results" / common.unconfirmed_tag(data, args.evidence)
        peer_results = args.work / "results" / f"peers-{data.name}"
        wanted = {s: {} for s in seqs}
        best = {}
        for cls in peers.CLASSES[source]:
            candidates = {k: v for k, v in theirs[source][cls].items() if "tuned_held_out" in v}
            best[cls] = max(candidates, key=lambda k: candidates[k]["tuned_held_out"]["HOTA"])
            for fold, mine, pick in zip(common.FOLDS, ours[source]["chosen"][cls]["per_fold"], candidates[best[cls]]["picks"]):
                for s in fold:
                    wanted[s][("project", cls)] = tune.setting_from_json(mine)
                    wanted[s][(best[cls], cls)] = pick
        with common.worker_pool(args.workers) as pool:
            jobs = [pool.submit(_audit_sequence, str(data), str(unconfirmed), str(peer_results), s, wanted[s]) for s in seqs]
            audited = dict(job.result() for job in tqdm(jobs, desc=f"audit {data.name}", unit="seq"))
        report[source] = {}
        for cls in peers.CLASSES[source]:
            for who in ("project", best[cls]):
                per_seq = {s: audited[s][(who, cls)] for s in seqs}
                pooled = {k: sum(v[k] for v in per_seq.values()) for k in COUNTS}
                report[source].setdefault(cls, {})[who] = {"pooled": pooled, "per_sequence": per_seq}
                name = "this project, full" if who == "project" else who.removesuffix("Tracker")
                rows.append([source, cls, "pooled", name] + [pooled[k] for k in COUNTS])
                for s, v in per_seq.items():
                    if v["gt_frames"] >= peers.SMALL:
                        rows.append([source, cls, s, name] + [v[k] for k in COUNTS])
    args.out.mkdir(parents=True, exist_ok=True)
    common.save_json(args.out / "assa_audit.json", report)
    common.write_table(args.out / "assa_audit.md", "Where association is lost: ground-truth track lives, held out",
                       ["detections", "class", "sequence", "tracker", *COUNTS], rows,
                       [f"Command: `{report['command']}`.", (__doc__.split("\n\n")[1]).replace("\n", " "),
                        f"Sequences with fewer than {peers.SMALL} ground-truth masks of the class are left out of the "
                        "per-sequence rows (they are in the pooled ones)."])
    print(f"wrote {args.out / 'assa_audit.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
