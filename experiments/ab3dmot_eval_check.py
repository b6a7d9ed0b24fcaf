"""`eval --boxes --3d` against AB3DMOT's own evaluation script, on the same result files.

AB3DMOT's KITTI evaluation (``scripts/KITTI/evaluate.py`` of xinshuoweng/AB3DMOT;
its licence allows non-commercial research, so it is run from a checkout, never
copied here) is run on each result folder at each 3D IoU threshold, over the
sequences pooled and over each sequence alone; its summary files are read and
every figure this project reports (sAMOTA, AMOTA, AMOTP, and at the best
threshold MOTA, MOTP, IDS, FRAG, TP, FP, FN) is compared with
`evaluation.mot3d.evaluate_boxes_3d` on the same files.

Getting AB3DMOT's evaluation to run:

    git clone https://github.com/xinshuoweng/AB3DMOT             # the script and its box IoU
    git clone https://github.com/xinshuoweng/Xinshuo_PyToolbox    # imported by AB3DMOT_libs
    python3 -m venv ab3-env && ab3-env/bin/pip install numpy scipy numba matplotlib glob2 pillow opencv-python-headless scikit-image

Its box code is decorated with numba's ``@jit``, which today's numba cannot compile
(``roty`` builds a list of ints and floats; its pinned numba 0.43 fell back to
Python); it runs with ``NUMBA_DISABLE_JIT=1``, the same arithmetic in Python.
The script reads ``./scripts/KITTI/label/SEQ.txt``, a seqmap beside it and
``./results/KITTI/NAME/data_0/SEQ.txt`` from its working folder; that layout is
made of links in a scratch folder for every run.

    python experiments/ab3dmot_eval_check.py --kitti-root DIR --ab3dmot-code DIR --toolbox DIR \\
        --python ab3-env/bin/python --results NAME=DIR [NAME=DIR ...] [--update-results]
"""

from __future__ import annotations

import os
import re
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import common

from motsfusion_jax.evaluation.mot3d import IOU_THRESHOLDS, evaluate_boxes_3d

#: what each of AB3DMOT's summary lines is in our result (the best single-threshold section)
_DETAIL = {"MOTA": "Multiple Object Tracking Accuracy (MOTA)", "MOTP": "Multiple Object Tracking Precision (MOTP)",
           "TP": "True Positives", "FP": "False Positives", "FN": "False Negatives", "IDS": "ID-switches",
           "FRAG": "Fragmentations"}
FRACTIONS = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP")
COUNTS = ("IDS", "FRAG", "TP", "FP", "FN")


def parse_summary(text: str) -> dict:
    """The figures of one of AB3DMOT's ``summary_CLASS_average_eval3D.txt``: its averages over recall and its
    best single-threshold details (fractions as printed, 4 decimals)."""
    averages = re.findall(r"sAMOTA\s+AMOTA\s+AMOTP\s*\n\s*([-\w.]+)\s+([-\w.]+)\s+([-\w.]+)", text)
    if not averages:
        raise ValueError("no 'average over recall' section")
    out = dict(zip(("sAMOTA", "AMOTA", "AMOTP"), map(float, averages[-1])))
    detail = text[text.rindex("evaluation: best results with single threshold"):]
    for key, label in _DETAIL.items():
        value = re.search(re.escape(label) + r"\s+([-\w.]+|n/a)\s*$", detail, re.M).group(1)
        out[key] = float(value) if key in FRACTIONS else int(value)
    return out


def run_ab3dmot(args, results: Path, seqs: dict[str, int], iou: float, scratch: Path) -> dict:
    """AB3DMOT's evaluation of ``results`` over ``seqs`` at 3D IoU ``iou``: ``{class: figures}``."""
    root = Path(tempfile.mkdtemp(dir=scratch))
    (root / "scripts" / "KITTI" / "label").mkdir(parents=True)
    (root / "AB3DMOT_libs").symlink_to(args.ab3dmot_code.resolve() / "AB3DMOT_libs", target_is_directory=True)
    for name in ("evaluate.py", "mailpy.py", "munkres.py", "__init__.py"):
        (root / "scripts" / "KITTI" / name).symlink_to(args.ab3dmot_code.resolve() / "scripts" / "KITTI" / name)
    (root / "scripts" / "__init__.py").touch()
    data = root / "results" / "KITTI" / "checked" / "data_0"
    data.mkdir(parents=True)
    for seq, n in seqs.items():
        (root / "scripts" / "KITTI" / "label" / f"{seq}.txt").symlink_to((args.kitti_root / "label_02" / f"{seq}.txt").resolve())
        (data / f"{seq}.txt").symlink_to((results / f"{seq}.txt").resolve())
    # the seqmap's last column is read as the last frame (the frame count less one)
    (root / "scripts" / "KITTI" / "evaluate_tracking.seqmap.val").write_text("".join(f"{s} empty 000000 {n - 1:06d}\n" for s, n in seqs.items()))
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(root), str(root / "scripts" / "KITTI"), str(args.toolbox.resolve())])}
    done = subprocess.run([str(args.python), "scripts/KITTI/evaluate.py", "checked", "1", "3D", str(iou)], cwd=root, env=env,
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"AB3DMOT's evaluation failed on {results} at {iou}:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    out = {}
    for cls in IOU_THRESHOLDS:
        summary = root / "results" / "KITTI" / "checked" / f"summary_{cls.lower()}_average_eval3D.txt"
        if summary.is_file():
            out[cls.lower()] = parse_summary(summary.read_text())
    return out


def differences(ours: dict, theirs: dict) -> dict:
    """Per figure: ours (a fraction, as AB3DMOT prints), theirs, and the difference."""
    out = {}
    for key in FRACTIONS + COUNTS:
        mine = ours[key]
        if key in FRACTIONS and mine is not None:
            mine = mine / 100.0
        out[key] = {"ours": mine, "ab3dmot": theirs[key],
                    "difference": None if mine is None else abs(mine - theirs[key])}
    return out


def main(argv=None) -> None:
    p = common.output_parser(__doc__.split("\n\n")[0])
    p.add_argument("--kitti-root", type=Path, default=os.environ.get("MOTSFUSION_KITTI_ROOT"), required=os.environ.get("MOTSFUSION_KITTI_ROOT") is None)
    p.add_argument("--seqs", default=",".join(common.TRAINING))
    p.add_argument("--ab3dmot-code", type=Path, required=True, help="a checkout of xinshuoweng/AB3DMOT")
    p.add_argument("--toolbox", type=Path, required=True, help="a checkout of xinshuoweng/Xinshuo_PyToolbox (AB3DMOT_libs imports it)")
    p.add_argument("--python", type=Path, required=True, help="a Python with AB3DMOT's evaluation's packages (see above)")
    p.add_argument("--results", nargs="+", required=True, metavar="NAME=DIR", help="result folders of KITTI tracking files with 3D boxes")
    p.add_argument("--per-sequence", default="", help="comma-separated sequences also checked alone (default none)")
    p.add_argument("--jobs", type=int, default=2, help="AB3DMOT evaluations run at once (default 2)")
    args = p.parse_args(argv)
    seqs = args.seqs.split(",")
    folders = dict(item.split("=", 1) for item in args.results)
    lengths = {s: len((args.kitti_root / "poses" / f"{s}.txt").read_text().split("\n")) - 1 for s in seqs}
    pools = {"pooled": lengths, **{s: {s: lengths[s]} for s in args.per_sequence.split(",") if s}}
    stop = common.timed("ab3dmot_eval_check")
    report, worst = {}, {"fractions": 0.0, "counts": 0}
    with tempfile.TemporaryDirectory(prefix="ab3dmot-eval-") as scratch, ThreadPoolExecutor(args.jobs) as pool:
        jobs = {(name, pool_name, iou): pool.submit(run_ab3dmot, args, Path(folder), seq_lengths, iou, Path(scratch))
                for name, folder in folders.items() for pool_name, seq_lengths in pools.items()
                for iou in sorted({i for v in IOU_THRESHOLDS.values() for i in v})}
        for name, folder in folders.items():
            for pool_name, seq_lengths in pools.items():
                ours = evaluate_boxes_3d(args.kitti_root, folder, sequences=list(seq_lengths))["per_class"]
                for cls, by_iou in ours.items():
                    for iou, figures in by_iou.items():
                        theirs = jobs[(name, pool_name, float(iou))].result().get(cls)
                        if theirs is None:
                            continue
                        d = differences(figures, theirs)
                        report.setdefault(name, {}).setdefault(pool_name, {}).setdefault(cls, {})[iou] = d
                        for key, v in d.items():
                            if v["difference"] is not None:
                                kind = "fractions" if key in FRACTIONS else "counts"
                                worst[kind] = max(worst[kind], v["difference"])
                        print(f"{name} {pool_name} {cls} {iou}: " + ", ".join(
                            f"{k} {v['ours']:.4f}/{v['ab3dmot']:.4f}" if k in FRACTIONS else f"{k} {v['ours']}/{v['ab3dmot']}"
                            for k, v in d.items() if v["ours"] is not None), flush=True)
    stop()
    print(f"largest difference: {worst['fractions']:.6f} (fractions; AB3DMOT prints 4 decimals), {worst['counts']} (counts)")
    args.out.mkdir(parents=True, exist_ok=True)
    common.save_json(args.out / "ab3dmot_eval_check.json", {"sequences": seqs, "results": folders, "largest_difference": worst,
                                                            "checks": report})
    print(f"wrote {args.out / 'ab3dmot_eval_check.json'}")


if __name__ == "__main__":
    main()
