"""Paper Fig. 5 on the KITTI replay: MOTSA and IDS of the full method against the maximum gap N.

Simulated detections, stereo depth, cars.  The 2D-tracklet level is the dashed
line.  Writes ``experiments/results/gap_ablation.md``, ``.json`` and ``.png``.

    python experiments/gap_ablation.py --kitti-root DIR [--seqs ...] [--workers 2] [--gaps 1,5,10,...]
"""

from __future__ import annotations

import sys

import common


def main(argv=None) -> int:
    p = common.parser(__doc__.split("\n\n")[0])
    p.add_argument("--gaps", default="1,5,10,15,20,25,30,40,60", help="values of N (default the paper's)")
    p.add_argument("--class", dest="cls", default="car", choices=["car", "pedestrian"])
    args = p.parse_args(argv)
    seqs = args.seqs.split(",")
    common.check_root(args.kitti_root, seqs)
    data = common.render(args, seqs, "stereo", "simulated")
    ns = [int(v) for v in args.gaps.split(",")]
    variants = [("2d", "2d", None)] + [(f"full-gap{n}", "full", {"merging": {"max_gap": n}, "recovery": {"max_extension": n}}) for n in ns]
    run = common.track(args, data, seqs, variants, f"{data.name}-gaps")
    level = common.score(data, run["results"] / "2d", seqs)["per_class"][args.cls]
    rows, points = [], []
    for n in ns:
        m = common.score(data, run["results"] / f"full-gap{n}", seqs)["per_class"][args.cls]
        rows.append([n, m["MOTSA"], m["sMOTSA"], m["IDS"], m["FP"], m["FN"]])
        points.append((n, m["MOTSA"], m["IDS"]))
    notes = [f"KITTI replay of {len(seqs)} sequences, simulated detections, stereo depth, {args.cls}s; full method.",
             f"2D tracklets: MOTSA {level['MOTSA']:.2f}, IDS {level['IDS']}.", f"Command: `{common.command_line()}`."]
    common.write_table(args.out / "gap_ablation.md", "Gap ablation (paper Fig. 5) on the KITTI replay",
                       ["N", "MOTSA", "sMOTSA", "IDS", "FP", "FN"], rows, notes)
    common.save_json(args.out / "gap_ablation.json", {"command": common.command_line(), "2d": level, "rows": rows})

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(ns, [q[1] for q in points], "o-", label="full")
    a.axhline(level["MOTSA"], ls="--", color="grey", label="2D tracklets")
    b.plot(ns, [q[2] for q in points], "o-", color="C3", label="full")
    b.axhline(level["IDS"], ls="--", color="grey", label="2D tracklets")
    for ax, name in ((a, "MOTSA"), (b, "IDS")):
        ax.set_xlabel("maximum gap N (frames)")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"Gap ablation, KITTI replay ({len(seqs)} sequences, {args.cls}s)")
    fig.savefig(args.out / "gap_ablation.png", dpi=120, bbox_inches="tight")
    return 0


if __name__ == "__main__":
    sys.exit(main())
