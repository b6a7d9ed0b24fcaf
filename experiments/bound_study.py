"""One setting's bound chosen by cross-validation: the shared body of `depth_gate.py` and `link_rule.py`.

`study` tracks every training sequence in the default mode once per candidate
bound (the output policy off), then for each fold of `common.FOLDS` chooses the
bound on the other nine sequences (HOTA + sMOTSA under the fold's output policy
from ``tune.json``, as `tune.py` chooses), scores it on the fold's three, and
writes ``NAME.md`` and ``NAME.json``.
"""

from __future__ import annotations

import json
from typing import Callable, Sequence

from tqdm import tqdm

import common
import tune
from motsfusion_jax.host.textfile import write_text_atomic
from motsfusion_jax.host.workers import worker_pool

COLUMNS = ("HOTA", "AssA", "sMOTSA", "IDS", "FP", "FN")


def _score_sequence(data: str, results: str, seq: str, picks: dict, variants: dict) -> tuple[str, dict]:
    """Raw TrackEval results of every bound (``variants``: bound -> result folder) on one sequence,
    each class under each fold's policy."""
    from motsfusion_jax.evaluation.mots import CLASS_NAMES, sequence_metrics

    class_ids = {name: cid for cid, name in CLASS_NAMES.items()}
    out = {}
    for bound, name in variants.items():
        _, apply = tune.policy_results(data, results, seq, name)
        for cls, per_fold in picks.items():
            for fold, pick in enumerate(per_fold):
                out[(bound, cls, fold)] = sequence_metrics(apply(cls, tune.setting_from_json(pick)), class_ids[cls])
    return seq, out


def study(args, seqs: list[str], *, name: str, title: str, rows_note: str, column: str, tag: str,
          bounds: Sequence, variant: Callable, overrides: Callable) -> int:
    """``variant(bound)``: the result folder's name, ``full-LABEL``; ``overrides(bound)``: the
    configuration overrides (``{section: {field: value}}``) that apply it."""
    bounds = tuple(bounds)
    tuned = json.loads((common.RESULTS / "tune.json").read_text())
    variants = [(variant(b), "full", overrides(b)) for b in bounds]
    names = {b: variant(b) for b in bounds}
    report: dict = {"command": common.command_line(), "bounds": list(bounds), "folds": [list(f) for f in common.FOLDS]}
    lines: list[str] = []
    for source in args.sources.split(","):
        data = common.render(args, seqs, "stereo", source)
        run = common.track(args, data, seqs, variants, f"{data.name}-{tag}")
        # each fold's policy, then the shipped one (index len(FOLDS))
        picks = {cls: tuned[source]["chosen"][cls]["per_fold"] + [tuned[source]["chosen"][cls]["shipped"]] for cls in tune.CLASSES[source]}
        grid: dict = {}
        with worker_pool(args.workers) as pool:
            jobs = [pool.submit(_score_sequence, str(data), str(run["results"]), s, picks, names) for s in seqs]
            for job in tqdm(jobs, desc=f"scoring {source}", unit="seq"):
                seq, raw = job.result()
                grid[seq] = raw
        report[source] = {}
        for cls in picks:
            fold_of = {s: k for k, fold in enumerate(common.FOLDS) for s in fold}
            # the fold's output policy is the one chosen without the fold: so is the bound
            per_seq = {s: {b: grid[s][(b, cls, fold_of[s])] for b in bounds} for s in seqs}
            chosen = [common.best_setting({s: {b: grid[s][(b, cls, k)] for b in bounds} for s in seqs},
                                          [s for s in seqs if s not in fold], bounds, lambda b: b)
                      for k, fold in enumerate(common.FOLDS)]
            rows = {variant(b): common.held_out(per_seq, [b] * len(common.FOLDS), lambda x: x) for b in bounds}
            rows["chosen on other folds"] = common.held_out(per_seq, chosen, lambda x: x)
            shipped = len(common.FOLDS)
            all_twelve = common.best_setting({s: {b: grid[s][(b, cls, shipped)] for b in bounds} for s in seqs}, seqs, bounds, lambda b: b)
            report[source][cls] = {"held_out": rows, "chosen_per_fold": chosen, "all_twelve": all_twelve}
            lines += ["", f"## {source} detections, {cls}s", "",
                      f"Bound chosen per fold: {', '.join(variant(b)[5:] for b in chosen)}; "
                      f"on all twelve: {variant(all_twelve)[5:]}.", "",
                      f"| {column} | " + " | ".join(COLUMNS) + " |", "|---|" + "---:|" * len(COLUMNS)]
            for row, m in rows.items():
                label = row.replace("full-", "") if row.startswith("full-") else row
                lines.append(f"| {label} | " + " | ".join(f"{m[c]:.2f}" if isinstance(m[c], float) else str(m[c]) for c in COLUMNS) + " |")
    notes = ["KITTI replay of the twelve training sequences, stereo depth, default mode (`full`); each sequence scored "
             "under the output policy chosen without its fold (`tune.json`).",
             f"Rows: {rows_note}, every fold held out; the last row the bound chosen on the other nine sequences (HOTA + sMOTSA).",
             f"Command: `{common.command_line()}`."]
    write_text_atomic(args.out / f"{name}.md", "\n".join([f"# {title}", ""] + notes + lines) + "\n")
    print("\n".join(lines))
    common.save_json(args.out / f"{name}.json", report)
    return 0
