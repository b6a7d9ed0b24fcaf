"""Stage 1: short tracklets, online (MOTSFusion paper, Sec. III "2D Tracklet Generation"; docs/tracking.md).

Frame by frame and per class: the evidence (`evidence.Evidence`) gives the frame's usable detections and the
cost of continuing each tracklet with each of them (depth evidence: flow-warped mask IoU; box evidence: the
bird's-eye distance to the predicted centre); one Hungarian assignment links them, pairs the evidence does
not accept left apart.  Unassigned detections start tracklets; an unassigned tracklet ends, and for the
evidence's ``claim_frames`` frames after it still takes part in the assignment (box evidence): a detection it
wins starts a new tracklet (merging joins the two) rather than being taken over by a neighbour.  Frame t reads
only frames t-1 and t.
"""

from __future__ import annotations

from scipy.optimize import linear_sum_assignment

from ..host.progress import Progress, steps
from .records import CLASSES, Tracklet


class TrackletBuilder:
    """Stage 1 one frame at a time: `step` frames 0, 1, ... in turn, then `finish`.

    The whole-sequence modes and the online mode drive it alike (`pipeline`); ``evidence`` is the sequence's
    `evidence.Evidence`."""

    def __init__(self, evidence):
        self.evidence = evidence
        self.finished: list[Tracklet] = []
        self.active: list[Tracklet] = []  # the tracklets that reached the last frame stepped
        self.claiming: list[Tracklet] = []  # missed in the last ``claim_frames`` frames
        self.next_id = 1

    def step(self, t: int) -> None:
        """Associate frame t's detections (frames 0 .. t-1 stepped before)."""
        evidence = self.evidence
        detections = evidence.detections(t)
        still: list[Tracklet] = []
        won: set[int] = set()  # claiming tracklets whose detection started a new tracklet
        for c in CLASSES:
            tracks = [tr for tr in self.active if tr.class_id == c]
            claims = [tr for tr in self.claiming if tr.class_id == c]
            rows = tracks + claims
            dets = [d for d in detections if d.class_id == c]
            matched: dict[int, int] = {}
            if rows and dets:
                cost, accept = evidence.association(t, rows, dets)
                r, k = linear_sum_assignment(cost)
                matched = {int(i): int(j) for i, j in zip(r, k) if accept[i, j]}
            for i, tr in enumerate(tracks):
                if i in matched:
                    self._add(tr, t, dets[matched[i]])
                    still.append(tr)
                else:
                    self.finished.append(tr)
                    if evidence.claim_frames > 0:
                        self.claiming.append(tr)
                    else:
                        evidence.released(tr)
            won.update(claims[i - len(tracks)].id for i in matched if i >= len(tracks))
            taken = {j for i, j in matched.items() if i < len(tracks)}
            for j, d in enumerate(dets):
                if j not in taken:
                    tr = Tracklet(self.next_id, c)
                    self.next_id += 1
                    self._add(tr, t, d)
                    still.append(tr)
        # missed at tr.end + 1, a tracklet claims up to frame tr.end + 1 + claim_frames
        kept = []
        for tr in self.claiming:
            if tr.id in won or t - tr.end > evidence.claim_frames:
                evidence.released(tr)
            else:
                kept.append(tr)
        self.claiming = kept
        self.active = still

    def _add(self, tracklet: Tracklet, t: int, detection) -> None:
        tracklet.add(t, detection)
        self.evidence.added(tracklet, t, detection)

    def finish(self) -> list[Tracklet]:
        """Every tracklet, in order of its first frame."""
        for tr in self.active + self.claiming:
            self.evidence.released(tr)
        self.finished.extend(self.active)
        self.active, self.claiming = [], []
        return sorted(self.finished, key=lambda tr: (tr.start, tr.id))


def build(evidence, num_frames: int, *, progress: Progress = False, name: str = "") -> list[Tracklet]:
    """Stage 1 over a whole sequence of ``num_frames`` frames; tracklets in order of their first frame
    (``progress``: `host.progress.steps`)."""
    builder = TrackletBuilder(evidence)
    for t in steps(range(num_frames), desc=f"tracklets {name}", unit="frame", progress=progress):
        builder.step(t)
    return builder.finish()
