"""How long a link between two tracklets without trusted motion may bridge, chosen by cross-validation.

A link whose two ends both lack a Trusted Motion Region compares the ends as
stationary objects (`merging`, kind ``stationary``), and the prediction's
covariance grows with the gap, so over a long gap such a link reaches any
object near the end: in the KITTI replay most wrong pedestrian links are of
that kind.  ``MergeConfig.max_stationary_gap`` (per class) bounds the frames such a link may bridge.
This script tracks every training sequence in the default mode once per
candidate bound (the output policy off, stages 1-3 shared), then for each fold
of `common.FOLDS` chooses the bound on the other nine sequences (HOTA + sMOTSA
under the fold's output policy from ``tune.json``, as `tune.py` chooses) and
scores it on the fold's three.

    python experiments/link_rule.py [--sources simulated,pointrcnn] [--workers 2] [--out DIR]
"""

from __future__ import annotations

import sys

import bound_study
import common

from motsfusion_jax.tracking.config import NO_GAP_LIMIT as NO_LIMIT  # imports no JAX

BOUNDS = (NO_LIMIT, 12, 8, 5, 3)


def variant(bound: int) -> str:
    return "full-any" if bound >= NO_LIMIT else f"full-{bound}"


def main(argv=None) -> int:
    args, seqs = common.fold_arguments(__doc__.split("\n\n")[0], "link_rule.py", argv)
    return bound_study.study(
        args, seqs, name="link_rule", title="Stationary links: how long a gap they may bridge (cross-validated)",
        rows_note="a bound on the frames a link between two ends without trusted motion (`stationary` kind) may bridge",
        column="stationary links bridge at most", tag="link-rule", bounds=BOUNDS, variant=variant,
        overrides=lambda b: {"merging": {"max_stationary_gap": b}})  # one value: both classes


if __name__ == "__main__":
    sys.exit(main())
