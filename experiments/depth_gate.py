"""A depth test in stage 1's association, its bound chosen by cross-validation.

Most identity switches of the KITTI replay's pedestrians happen inside a 2D
tracklet: it takes over the detection of a neighbour it overlaps in the image.
The two masks' median measured depths tell them apart far better than the
fused 3D centres do.  ``TrackletConfig.max_depth_change`` (per class) lets a detection continue a tracklet only when
its mask's median depth is within that fraction of the tracklet's last mask's.
This script tracks every training sequence in the default mode once per
candidate bound (the output policy off), then for each fold of `common.FOLDS`
chooses the bound on the other nine sequences (HOTA + sMOTSA under the fold's
output policy from ``tune.json``, as `tune.py` chooses) and scores it on the
fold's three.

    python experiments/depth_gate.py [--sources simulated,pointrcnn] [--workers 2] [--out DIR]
"""

from __future__ import annotations

import sys

import bound_study
import common

BOUNDS = (float("inf"), 0.3, 0.15)


def variant(bound: float) -> str:
    return "full-any" if bound == float("inf") else f"full-{bound:g}"


def main(argv=None) -> int:
    args, seqs = common.fold_arguments(__doc__.split("\n\n")[0], "depth_gate.py", argv)
    return bound_study.study(
        args, seqs, name="depth_gate", title="A depth test in 2D association (cross-validated)",
        rows_note="a bound on the relative change of a tracklet's masks' median depth from one detection to the next",
        column="largest relative depth change", tag="depth-gate", bounds=BOUNDS, variant=variant,
        overrides=lambda b: {"tracklets": {"max_depth_change": b}})  # one value: both classes


if __name__ == "__main__":
    sys.exit(main())
