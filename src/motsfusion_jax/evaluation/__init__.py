"""Scoring tracker output (imports only `core` and `host`): loaders read files, metrics are TrackEval's.

`evaluate_mots` scores KITTI MOTS results (sMOTSA, MOTSA, MOTSP, TP, FP, FN,
IDS, HOTA, DetA, AssA, LocA, IDF1) per class, with the ground truth's ignore
regions, by feeding mask IoUs from pycocotools to TrackEval's official HOTA,
CLEAR and Identity metric classes.  `evaluate_boxes` scores KITTI MOT box
results (MOTA with KITTI's and MOTChallenge's ID switches, MOTP, HOTA).
"""

from ..host.results import write_tracking_results
from .mot import evaluate_boxes
from .mots import CLASS_NAMES, evaluate_mots, marked_without_ground_truth, summary_table

__all__ = ["CLASS_NAMES", "evaluate_boxes", "evaluate_mots", "marked_without_ground_truth", "summary_table", "write_tracking_results"]
