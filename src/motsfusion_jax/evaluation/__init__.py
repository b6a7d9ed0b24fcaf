"""Scoring tracker output (host layer): loaders read files, metrics are TrackEval's.

`evaluate_mots` scores KITTI MOTS results (sMOTSA, MOTSA, MOTSP, TP, FP, FN,
IDS, HOTA, DetA, AssA, LocA, IDF1) per class, with the ground truth's ignore
regions, by feeding mask IoUs from pycocotools to TrackEval's official HOTA,
CLEAR and Identity metric classes.
"""

from .mots import CLASS_NAMES, evaluate_mots, summary_table

__all__ = ["CLASS_NAMES", "evaluate_mots", "summary_table"]
