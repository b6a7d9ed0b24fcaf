"""Draws docs/layout.png, the tracker's layout (docs/tracking.md, "The layout"): python docs/layout.py [OUT.png]."""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

BOXES = {  # name: (x, y, width, height, title, lines, colour)
    "inputs": (0.0, 8.6, 4.3, 1.2, "inputs", ["a sequence folder (Sequence.load)", "or OnlineTracker.step's arrays (FrameBuffer)"], "#eeeeee"),
    "config": (4.8, 8.6, 4.3, 1.2, "TrackerConfig", ["typed sections, every default once;", "evidence.resolve: motion, depth, box models"], "#eeeeee"),
    "pipeline": (1.2, 6.6, 8.6, 1.3, "pipeline: the orchestrator", ["track_sequence (oracle, 2d, nofill, full)",
                                                                     "OnlineRun (online; what track --mode online and OnlineTracker run)"], "#cfe2f3"),
    "tracklets": (0.0, 3.9, 2.3, 1.7, "tracklets", ["stage 1:", "Hungarian on the", "evidence's costs"], "#d9ead3"),
    "fusion": (2.5, 3.9, 2.3, 1.7, "fusion", ["stage 3:", "one batched fit_se2,", "centres, motions"], "#d9ead3"),
    "merging": (5.0, 3.9, 2.3, 1.7, "merging", ["stage 4: ends, TMR,", "candidate distances;", "OnlineMerger"], "#d9ead3"),
    "recovery": (7.5, 3.9, 2.3, 1.7, "recovery", ["stage 5: the", "evidence's Recoverer,", "RecoveredTracklet"], "#d9ead3"),
    "output": (10.0, 3.9, 2.3, 1.7, "output", ["masks made disjoint,", "ids; confirmation:", "the output policy"], "#d9ead3"),
    "evidence": (0.0, 1.4, 9.8, 1.6, "evidence: DepthEvidence | BoxEvidence | BoxCentredDepthEvidence | yours",
                 ["detections, association cost  |  pair points, padding, weights, covariances, first centre  |  recoverer"], "#fce5cd"),
    "records": (10.0, 1.4, 2.3, 1.6, "records", ["Tracklet, PairToFit,", "TrackletMotion, Ends,", "FillEntry, ..."], "#fff2cc"),
    "core": (0.0, 0.0, 12.3, 0.9, "core (JAX): se(2), the camera, LOF, fit_se2, motion, depth and box models", [], "#ead1dc"),
}


def centre(name, side):
    x, y, w, h = BOXES[name][:4]
    return {"top": (x + w / 2, y + h), "bottom": (x + w / 2, y), "left": (x, y + h / 2), "right": (x + w, y + h / 2)}[side]


def main(out: str) -> None:
    fig, ax = plt.subplots(figsize=(12.5, 9.2))
    ax.set_xlim(-0.2, 12.5)
    ax.set_ylim(-0.2, 10.0)
    ax.axis("off")
    for name, (x, y, w, h, title, lines, colour) in BOXES.items():
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.05", fc=colour, ec="#444444"))
        ax.text(x + w / 2, y + h - 0.25, title, ha="center", va="top", fontsize=11, weight="bold")
        for k, line in enumerate(lines):
            ax.text(x + w / 2, y + h - 0.65 - 0.32 * k, line, ha="center", va="top", fontsize=9.5)
    arrow = lambda a, b, **kw: ax.add_patch(FancyArrowPatch(a, b, arrowstyle="-|>", mutation_scale=14, color="#333333", **kw))
    arrow(centre("inputs", "bottom"), (3.0, 7.9))
    arrow(centre("config", "bottom"), (6.9, 7.9))
    for stage in ("tracklets", "fusion", "merging", "recovery", "output"):
        x = centre(stage, "top")[0]
        arrow((min(max(x, 1.5), 9.5), 6.6), centre(stage, "top"))  # the orchestrator calls each stage
    for stage in ("tracklets", "fusion", "recovery"):
        x = centre(stage, "bottom")[0]
        arrow((x, 3.0), centre(stage, "bottom"), linestyle="--")  # a stage asks the evidence
    ax.text(6.2, 3.35, "no stage imports another: the orchestrator hands each its inputs and the sequence's evidence",
            ha="center", fontsize=9, style="italic")
    fig.savefig(out, dpi=90, bbox_inches="tight")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else str(Path(__file__).with_suffix(".png")))
