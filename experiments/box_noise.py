"""How far PointRCNN's boxes are from KITTI's labels: the box model's noise, fitted (core.box_model.RangeBoxNoise).

Each frame's PointRCNN detections of a class are matched one to one to the
labels of that class (Hungarian assignment on the bird's-eye distance of the
bottom centres, pairs over 2 m apart left unmatched).  A matched detection's
error is split along its viewing ray and across it; per class and direction
the standard deviation ``sigma(r) = a + b r`` of the range ``r`` is fitted by
maximum likelihood (a zero-mean normal error) to the errors under 1 m (a
detection more than 1 m off is a wrong match or a gross error, not noise).
The heading error (modulo pi: a box is symmetric) is reported too.  The fitted
``(a, b)`` pairs are `FusionConfig.box_noise` (per class).

    python experiments/box_noise.py --kitti-root DIR [--update-results]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import common
import numpy as np
from scipy.optimize import linear_sum_assignment, minimize

KINDS = {"car": ("Car", "Car"), "pedestrian": ("Pedestrian", "Pedestrian")}  # label type, PointRCNN file
BINS = (0, 10, 20, 30, 40, 50, 60, 80)
GROSS = 1.0  # metres: an error this large is not noise


def errors(root: Path, seqs: list[str], cls: str) -> np.ndarray:
    """``(range, along the ray, across it, heading)`` of every matched detection."""
    from motsfusion_jax.host.formats.kitti import read_pointrcnn, read_tracking_labels

    label_type, folder = KINDS[cls]
    rows = []
    for seq in seqs:
        labels: dict[int, list] = {}
        for lab in read_tracking_labels(root / "label_02" / f"{seq}.txt"):
            if lab.type == label_type and lab.track_id >= 0:
                labels.setdefault(lab.frame, []).append(lab)
        dets: dict[int, list] = {}
        for d in read_pointrcnn(root / "detections" / "pointrcnn" / folder / f"{seq}.txt"):
            dets.setdefault(d.frame, []).append(d)
        for t, found in dets.items():
            truth = labels.get(t, [])
            if not truth:
                continue
            D = np.array([[d.location[0], d.location[2]] for d in found])
            L = np.array([[l.location[0], l.location[2]] for l in truth])
            cost = np.linalg.norm(D[:, None] - L[None], axis=2)
            for i, j in zip(*linear_sum_assignment(cost)):
                if cost[i, j] < 2.0:
                    ray = L[j] / np.linalg.norm(L[j])
                    e = D[i] - L[j]
                    turn = (found[i].rotation_y - truth[j].rotation_y + np.pi / 2) % np.pi - np.pi / 2
                    rows.append((np.linalg.norm(L[j]), e @ ray, e @ np.array([-ray[1], ray[0]]), turn))
    return np.array(rows).reshape(-1, 4)


def fit_sigma(r: np.ndarray, e: np.ndarray) -> tuple[float, float]:
    """Maximum-likelihood ``(a, b)`` of a zero-mean normal error with ``sigma = a + b r`` (a, b >= 0)."""
    def nll(p):
        s = np.abs(p[0]) + np.abs(p[1]) * r + 1e-4
        return float(np.sum(np.log(s) + 0.5 * (e / s) ** 2))

    best = minimize(nll, x0=[0.05, 0.002], method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-6, "maxiter": 4000})
    return float(abs(best.x[0])), float(abs(best.x[1]))


def main(argv=None) -> int:
    p = common.output_parser(__doc__.split("\n\n")[0])
    p.add_argument("--kitti-root", type=Path, default=os.environ.get("MOTSFUSION_KITTI_ROOT"),
                   required=os.environ.get("MOTSFUSION_KITTI_ROOT") is None, help="KITTI tracking folder (default $MOTSFUSION_KITTI_ROOT)")
    args = p.parse_args(argv)
    seqs = list(common.TRAINING)
    common.check_root(args.kitti_root, seqs)
    report, rows, bins = {"command": common.command_line()}, [], []
    for cls in KINDS:
        a = errors(args.kitti_root, seqs, cls)
        noise = []
        for k, name in ((1, "along the ray"), (2, "across it")):
            ok = np.abs(a[:, k]) < GROSS
            fit = fit_sigma(a[ok, 0], a[ok, k])
            noise += fit
            rows.append([cls, name, int(ok.sum()), f"{100 * (1 - ok.mean()):.1f} %", f"{fit[0]:.4f}", f"{fit[1]:.5f}",
                         f"{fit[0] + 20 * fit[1]:.3f}", f"{fit[0] + 50 * fit[1]:.3f}"])
        report[cls] = {"box_noise": noise, "matched": len(a), "heading_mad": float(1.4826 * np.median(np.abs(a[:, 3])))}
        for lo, hi in zip(BINS, BINS[1:]):
            m = (a[:, 0] >= lo) & (a[:, 0] < hi) & (np.abs(a[:, 1]) < GROSS) & (np.abs(a[:, 2]) < GROSS)
            if m.sum() >= 10:
                bins.append([cls, f"{lo}-{hi} m", int(m.sum()), f"{np.std(a[m, 1]):.3f}", f"{np.std(a[m, 2]):.3f}",
                             f"{1.4826 * np.median(np.abs(a[m, 3])):.3f}"])
    notes = ["PointRCNN's 3D detections against KITTI's labels, the twelve training sequences.",
             f"Command: `{common.command_line()}`.",
             "sigma(r) = a + b r fitted by maximum likelihood to the errors under 1 m (the rest: gross errors and wrong "
             "matches); `FusionConfig.box_noise` (car, pedestrian) is (a, b) along the ray, then across it.",
             "", "| class | noise (a, b along; a, b across) | heading error (MAD, rad) |", "|---|---|---|"]
    notes += [f"| {cls} | ({', '.join(f'{v:.4f}' for v in report[cls]['box_noise'])}) | {report[cls]['heading_mad']:.3f} |" for cls in KINDS]
    extra = ["", "## Measured spread per range", "", "| class | range | matched | std along | std across | heading MAD |",
             "|---|---|---|---|---|---|"] + ["| " + " | ".join(str(v) for v in b) + " |" for b in bins]
    common.write_table(args.out / "box_noise.md", "PointRCNN's box errors against KITTI's labels",
                       ["class", "direction", "errors fitted", "gross (> 1 m)", "a (m)", "b (m per m)", "sigma at 20 m", "sigma at 50 m"],
                       rows, notes, extra)
    common.save_json(args.out / "box_noise.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
