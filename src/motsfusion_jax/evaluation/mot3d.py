"""KITTI 3D MOT evaluation as AB3DMOT defines it: sAMOTA, AMOTA, AMOTP, and MOTA / MOTP at the best threshold.

Weng et al., "3D Multi-Object Tracking: A Baseline and New Evaluation Metrics"
(IROS 2020), on the rules of KITTI's tracking devkit, with 3D box IoU in place
of 2D box IoU:

* per frame, ground truth and results of a class are matched by Hungarian
  assignment on ``1 - IoU_3d``, pairs with IoU below the threshold (0.25, 0.5
  or 0.7) excluded; each match is a true positive, and its IoU counts into MOTP;
* a class's neighbour (vans for cars, sitting persons for pedestrians) and
  ground truth occluded more than level 2 or truncated at all are not counted,
  matched or not; an unmatched result of the neighbour class, under 25 px high
  (its 2D box), or more than half inside a DontCare region is not counted;
* an identity switch is a ground-truth object matched in consecutive
  appearances of its own (none ignored between) to different result ids;
* every result's score is replaced by the mean score of its track, and the
  recall-sampled metrics score the results of each track whose mean is at least
  a threshold.  The thresholds are the matched scores, in descending order, at
  which the recall (``TP / (TP + FN)`` of all results) first reaches each of
  1/40 .. 40/40; ``sMOTA`` at recall ``r`` is ``1 - (FN + FP + IDS - (1 - r) *
  GT) / (r * GT)`` clipped to [0, 1], and sAMOTA, AMOTA and AMOTP are sMOTA,
  MOTA and MOTP summed over those thresholds and divided by 40 (a recall that is
  never reached adds 0);
* MOTA and MOTP are reported at the threshold that maximises MOTA (every
  result if none makes MOTA positive).

Sequences pool their counts (the thresholds come from all of them); a
sequence's own row is it scored alone.  The reader (`read_sequence_3d`) only
reads; the IoUs are one batched call into the core (`core.overlap`) per
sequence; the metric (`clear_3d`) is a function of arrays.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..host.errors import FormatError
from ..host.formats.kitti import TrackingLabel, read_tracking_labels
from ..host.textfile import check_strict_lines, lines
from .mot import box_sequence_lengths
from .mots import check_results_present

#: 3D IoU thresholds reported per class (AB3DMOT's KITTI tables)
IOU_THRESHOLDS = {"Car": (0.25, 0.5, 0.7), "Pedestrian": (0.25, 0.5)}
#: the class whose objects are neither counted nor missed (KITTI's devkit)
NEIGHBOUR = {"Car": "Van", "Pedestrian": "Person_sitting"}
RECALL_STEPS = 40  # recall is sampled at 1/40 .. 40/40 (AB3DMOT's 41 points, 0 left out)
MAX_TRUNCATION = 0  # ground truth truncated more is not counted
MAX_OCCLUSION = 2  # ground truth occluded more is not counted
MIN_HEIGHT = 25.0  # px; unmatched results this high or less are not counted
DONTCARE_OVERLAP = 0.5  # unmatched results more than this fraction inside a DontCare region are not counted
_GATED = 1e9  # the assignment cost of a pair below the IoU threshold
REPORTED_3D = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG", "TP", "FP", "FN")


@dataclass(frozen=True)
class Frame3d:
    """One frame of one class, ready to score: ids, the flags of the devkit's rules and the 3D IoUs."""

    gt_ids: np.ndarray  # (g,) int
    gt_ignored: np.ndarray  # (g,) bool: neither counted nor missed (neighbour class, occluded or truncated)
    tr_ids: np.ndarray  # (t,) int
    tr_scores: np.ndarray  # (t,) the result's own score
    tr_ignorable: np.ndarray  # (t,) bool: not counted when unmatched (neighbour class, low, or in a DontCare region)
    iou: np.ndarray  # (g, t) 3D IoU


@dataclass(frozen=True)
class Boxes3d:
    """One sequence's ground truth and results of one class as read (`read_sequence_3d`), one list entry per frame."""

    gt: list[list[TrackingLabel]]
    dontcare: list[list[TrackingLabel]]
    results: list[list[TrackingLabel]]


def read_sequence_3d(gt_file: Path, results_file: Path, num_frames: int, cls: str) -> Boxes3d:
    """Ground truth and results of class ``cls`` (and its neighbour) in one sequence, frame by frame.

    Both files are checked by our readers (a broken line is named); a result of the class without a
    3D box (KITTI's -1000 placeholders, as a 2D tracker writes) is a FormatError naming its line."""
    return _of_class(*_read_files(gt_file, results_file, num_frames), num_frames, cls)


def _read_files(gt_file: Path, results_file: Path, num_frames: int) -> tuple:
    labels = read_tracking_labels(gt_file, results=False, num_frames=num_frames)
    results = read_tracking_labels(results_file, results=True, num_frames=num_frames)
    check_strict_lines(gt_file)
    check_strict_lines(results_file)
    numbers = [number for number, _ in lines(results_file)]  # one label per non-blank line
    return labels, results, numbers, results_file


def _of_class(labels: list[TrackingLabel], results: list[TrackingLabel], numbers: list[int], results_file: Path,
              num_frames: int, cls: str) -> Boxes3d:
    kinds = (cls, NEIGHBOUR[cls])
    gt, dontcare, found = ([[] for _ in range(num_frames)] for _ in range(3))
    for lab in labels:
        if lab.type == "DontCare":
            dontcare[lab.frame].append(lab)
        elif lab.type in kinds and lab.track_id >= 0:
            gt[lab.frame].append(lab)
    # a result line of type DontCare is a result like any other, as in AB3DMOT's evaluation
    for number, res in zip(numbers, results):
        if (res.type in kinds or res.type == "DontCare") and res.track_id >= 0:
            if all(v == -1000 for v in res.location):
                raise FormatError(results_file, f"a {res.type} without a 3D box (x y z = -1000): 3D scoring needs the "
                                                "results' 3D boxes (leave out --3d to score 2D boxes)", number)
            found[res.frame].append(res)
    return Boxes3d(gt, dontcare, found)


def _box_arrays(labels: list[TrackingLabel]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Middles (x, y, z), headings and (h, w, l) of KITTI boxes (bottom centre, ``rotation_y``) in the core's terms."""
    dims = np.array([lab.dimensions for lab in labels], np.float64).reshape(-1, 3)
    loc = np.array([lab.location for lab in labels], np.float64).reshape(-1, 3)
    middle = loc - np.c_[np.zeros(len(loc)), dims[:, 0] / 2, np.zeros(len(loc))]
    heading = -np.array([lab.rotation_y for lab in labels], np.float64)  # the length axis is (cos ry, -sin ry) in (x, z)
    return middle, heading, dims


def _ious_of_sequence(boxes: Boxes3d) -> list[np.ndarray]:
    """Every frame's (g, t) 3D IoU matrix, all frames' pairs in one core call."""
    import jax

    from ..core import bucket
    from ..core.overlap import box_overlaps_batched

    pairs_a, pairs_b, shapes = [], [], []
    for gt, res in zip(boxes.gt, boxes.results):
        shapes.append((len(gt), len(res)))
        if gt and res:
            pairs_a.extend(gt[i] for i in range(len(gt)) for _ in range(len(res)))
            pairs_b.extend(res[j] for _ in range(len(gt)) for j in range(len(res)))
    n = len(pairs_a)
    out_flat = np.zeros(0)
    if n:
        size = bucket(n, 1024)
        a, b = _box_arrays(pairs_a), _box_arrays(pairs_b)
        padded = []
        for arr in (*a, *b):
            full = np.ones((size, *arr.shape[1:]), np.float64)  # padding: unit boxes at the origin
            full[:n] = arr
            padded.append(full)
        # in float64, as AB3DMOT's evaluation computes them: an IoU at a threshold (0.7 to 1e-7) is matched
        # or not as there
        with jax.enable_x64(True):
            out_flat = np.asarray(box_overlaps_batched(*padded)[0], np.float64)[:n]
    out, k = [], 0
    for g, t in shapes:
        m = g * t if g and t else 0
        out.append(out_flat[k:k + m].reshape(g, t) if m else np.zeros((g, t)))
        k += m
    return out


def _inside_fraction(box: tuple, regions: np.ndarray) -> np.ndarray:
    """The fraction of a 2D box (x1, y1, x2, y2) inside each region, 0 where they do not overlap."""
    if len(regions) == 0:
        return np.zeros(0)
    w = np.minimum(box[2], regions[:, 2]) - np.maximum(box[0], regions[:, 0])
    h = np.minimum(box[3], regions[:, 3]) - np.maximum(box[1], regions[:, 1])
    area = (box[2] - box[0]) * (box[3] - box[1])
    overlapping = (w > 0) & (h > 0)
    return np.where(overlapping, w * h / np.where(overlapping, area, 1.0), 0.0)


def frames_3d(boxes: Boxes3d, cls: str) -> list[Frame3d]:
    """The sequence's frames ready to score (`Frame3d`): the devkit's flags and the 3D IoUs."""
    neighbour = NEIGHBOUR[cls]
    out = []
    for gt, dc, res, iou in zip(boxes.gt, boxes.dontcare, boxes.results, _ious_of_sequence(boxes)):
        regions = np.array([lab.box for lab in dc], np.float64).reshape(-1, 4)
        ignorable = [r.type == neighbour or abs(r.box[1] - r.box[3]) <= MIN_HEIGHT
                     or bool(np.any(_inside_fraction(r.box, regions) > DONTCARE_OVERLAP)) for r in res]
        out.append(Frame3d(
            gt_ids=np.array([g.track_id for g in gt], int),
            gt_ignored=np.array([g.type == neighbour or g.occluded > MAX_OCCLUSION or int(g.truncated) > MAX_TRUNCATION for g in gt], bool),
            tr_ids=np.array([r.track_id for r in res], int), tr_scores=np.array([r.score for r in res], np.float64),
            tr_ignorable=np.array(ignorable, bool), iou=iou))
    return out


# ------------------------------------------------------------------ the metric


@dataclass(frozen=True)
class _Matched:
    """One frame matched with a subset of its results (those of the tracks whose mean score passes)."""

    keep: np.ndarray  # the results taken (indices into the frame's)
    matched: np.ndarray  # (len(keep),) bool: matched to ground truth
    tp: int  # matches, ignored ground truth included
    iou_sum: float
    fn: int  # counted ground truth unmatched
    counted_gt: int
    gt_match: np.ndarray  # (g,) the matched result's id, -1 for none
    scores: np.ndarray  # the matched results' track means


class _Sequence:
    """One sequence's frames, each result's track and the track means, a cache of matchings per subset of a
    frame's results, and the per-frame counts of the last scoring (`score` redoes only the frames whose
    subset changed)."""

    def __init__(self, frames: list[Frame3d], min_overlap: float):
        self.frames, self.min_overlap = frames, min_overlap
        ids = sorted({i for f in frames for i in f.tr_ids.tolist()})
        index = {i: k for k, i in enumerate(ids)}
        self.track_of = [np.array([index[i] for i in f.tr_ids.tolist()], int) for f in frames]
        sums, self.lengths = [0.0] * len(ids), np.zeros(len(ids), int)
        for f, tracks in zip(frames, self.track_of):
            for k, s in zip(tracks.tolist(), f.tr_scores.tolist()):
                sums[k] += s  # in the order of the file, as the devkit sums
                self.lengths[k] += 1
        self.means = [np.array([s / n for s, n in zip(sums, self.lengths)], np.float64)]
        self._cache: dict[tuple[int, bytes], _Matched] = {}
        # every result of every frame in one array, frame after frame
        self.entry_track = np.concatenate([np.zeros(0, int), *self.track_of])
        self.entry_start = np.r_[0, np.cumsum([len(f.tr_ids) for f in frames])].astype(int)
        self.gt_start = np.r_[0, np.cumsum([len(f.gt_ids) for f in frames])].astype(int)
        # each ground-truth object's appearances in frame order (its trajectory), as positions into the
        # concatenation of the frames' ground truth
        gt_ids = np.concatenate([np.zeros(0, int), *[f.gt_ids for f in frames]])
        frame_of = np.repeat(np.arange(len(frames)), np.diff(self.gt_start))
        self.order = np.lexsort((frame_of, gt_ids))
        sorted_ids = gt_ids[self.order]
        self.starts = np.r_[True, sorted_ids[1:] != sorted_ids[:-1]][: len(sorted_ids)]
        self.ends = np.r_[self.starts[1:], True][: len(sorted_ids)]
        self.ignored = np.concatenate([np.zeros(0, bool), *[f.gt_ignored for f in frames]])[self.order]
        self.reset()

    def reset(self) -> None:
        """Forget the scorings so far (the matchings stay cached): the next `score` is a first call."""
        n = len(self.frames)
        self.kept = None  # the results kept by the last scoring, one bool per entry
        self.ever_matched = np.zeros(len(self.entry_track), bool)
        self.counts = np.zeros((n, 4), int)  # per frame: TP, FN, counted ground truth, FP
        self.iou_sums = np.zeros(n)
        self.gt_match = np.full(self.gt_start[-1], -1, int)
        self.last: list[_Matched | None] = [None] * n

    def track_means(self, call: int) -> np.ndarray:
        """Each track's mean score as AB3DMOT's evaluation has it in its ``call``-th scoring (0: the first).

        Its first scoring replaces every result's score by its track's mean, and each later one averages
        those again, so the mean drifts by a rounding now and then (n additions of m, divided by n, need not
        give m back); a threshold that is a track's own mean can then drop that track."""
        while len(self.means) <= call:
            m = self.means[-1]
            self.means.append(np.array([np.add.accumulate(np.full(n, v))[-1] / n for v, n in zip(m.tolist(), self.lengths)], np.float64))
        return self.means[call]

    def _match(self, frame: Frame3d, keep: np.ndarray, means: np.ndarray) -> _Matched:
        g = len(frame.gt_ids)
        cost = 1.0 - frame.iou[:, keep]
        allowed = cost <= 1.0 - self.min_overlap
        rows_any, cols_any = np.flatnonzero(allowed.any(axis=1)), np.flatnonzero(allowed.any(axis=0))
        gt_match = np.full(g, -1, int)
        matched = np.zeros(len(keep), bool)
        iou_sum, scores = 0.0, np.zeros(0)
        if len(rows_any) and len(cols_any):
            # Hungarian on the rows and columns with an allowed pair; a pair below the threshold costs so much
            # that the most matches win first (as the devkit's assignment does on the whole matrix)
            sub = np.where(allowed[np.ix_(rows_any, cols_any)], cost[np.ix_(rows_any, cols_any)], _GATED)
            r, c = linear_sum_assignment(sub)
            ok = sub[r, c] < _GATED
            rows, cols = rows_any[r[ok]], cols_any[c[ok]]
            gt_match[rows] = frame.tr_ids[keep[cols]]
            matched[cols] = True
            iou_sum = float(np.sum(1.0 - cost[rows, cols]))
            scores = means[keep[cols]]
        unmatched = gt_match < 0
        return _Matched(keep=keep, matched=matched, tp=int(np.sum(~unmatched)), iou_sum=iou_sum,
                        fn=int(np.sum(unmatched & ~frame.gt_ignored)), counted_gt=int(np.sum(~frame.gt_ignored)),
                        gt_match=gt_match, scores=scores)

    def score(self, call: int, threshold: float, quirks: bool) -> None:
        """Match every frame with the results of the tracks whose mean is at least ``threshold`` and count its
        false positives: the unmatched results, less those not counted.  Only the frames whose kept results
        changed since the last call are matched again (an unchanged frame's counts are the same, the
        matched-before marks included).

        With ``quirks`` (AB3DMOT's script): the means drift from call to call (`track_means`), and an unmatched
        result that was matched in an earlier call is counted although its class, height or DontCare region
        would not count it (the script's "valid" mark is never cleared)."""
        means = self.track_means(call if quirks else 0)
        kept = means[self.entry_track] >= threshold
        if self.kept is None:
            changed = range(len(self.frames))
        else:
            differ = np.flatnonzero(kept != self.kept)
            changed = np.unique(np.searchsorted(self.entry_start, differ, side="right") - 1).tolist()
        self.kept = kept
        for t in changed:
            a, b = self.entry_start[t], self.entry_start[t + 1]
            keep = np.flatnonzero(kept[a:b])
            key = (t, keep.tobytes())
            m = self._cache.get(key)
            if m is None:
                m = self._cache[key] = self._match(self.frames[t], keep, means[self.track_of[t]])
            matched_before = self.ever_matched[a:b][keep] if quirks else False
            counted = m.matched | matched_before
            if quirks:
                self.ever_matched[a + keep[m.matched]] = True
            ignored = int(np.sum(~counted & self.frames[t].tr_ignorable[keep]))
            self.counts[t] = (m.tp, m.fn, m.counted_gt, len(keep) - m.tp - ignored)
            self.iou_sums[t] = m.iou_sum
            self.gt_match[self.gt_start[t]:self.gt_start[t + 1]] = m.gt_match
            self.last[t] = m

    def matched_scores(self) -> np.ndarray:
        """The track means of the results matched in the last scoring."""
        return np.concatenate([np.zeros(0), *[m.scores for m in self.last if m is not None]])

    def switches(self, gt_match: np.ndarray) -> tuple[int, int]:
        """``(IDS, FRAG)`` over the ground truth's trajectories, given each appearance's matched id (-1: none).

        Walking one trajectory, the id last matched is forgotten at an ignored appearance; an appearance
        (not its first, not ignored) matched to another id than that one, right after a matched one, is
        a switch; a fragmentation is a change of id (or from a match to none) before a matched appearance."""
        g = gt_match[self.order]
        if len(g) == 0:
            return 0, 0
        start, end, ign = self.starts, self.ends, self.ignored
        setter = start | ign | (g != -1)
        value = np.where(start, g, np.where(ign, -1, g))
        last_setter = np.maximum.accumulate(np.where(setter, np.arange(len(g)), 0))
        after = value[last_setter]  # the id remembered after each appearance
        before = np.r_[-1, after[:-1]]
        prev_g, next_g = np.r_[-1, g[:-1]], np.r_[g[1:], -1]
        inner = ~start & ~ign
        ids = inner & (before != g) & (before != -1) & (g != -1) & (prev_g != -1)
        frag = inner & ~end & (prev_g != g) & (before != -1) & (g != -1) & (next_g != -1)
        frag_last = ~start & end & (prev_g != g) & (after != -1) & (g != -1) & ~ign
        return int(np.sum(ids)), int(np.sum(frag) + np.sum(frag_last))


def _clear(sequences: list[_Sequence], call: int, threshold: float, recall: float, quirks: bool) -> dict:
    """CLEAR MOT counts and scores of the results whose track mean is at least ``threshold``; sMOTA at ``recall``."""
    tp = fn = fp = gt = ids = frag = 0
    iou_sum, scores = 0.0, []
    for seq in sequences:
        seq.score(call, threshold, quirks)
        s_tp, s_fn, s_gt, s_fp = (int(v) for v in seq.counts.sum(axis=0))
        tp, fn, gt, fp = tp + s_tp, fn + s_fn, gt + s_gt, fp + s_fp
        iou_sum += float(np.sum(seq.iou_sums))
        if call == 0:
            scores.append(seq.matched_scores())
        i, f = seq.switches(seq.gt_match)
        ids, frag = ids + i, frag + f
    errors = fn + fp + ids
    if gt == 0:
        mota = smota = -np.inf
    else:
        mota = 1.0 - errors / float(gt)
        smota = min(1.0, max(0.0, 1.0 - (errors - (1.0 - recall) * gt) / float(recall * gt)))
    return {"MOTA": mota, "sMOTA": smota, "MOTP": iou_sum / float(tp) if tp else 0.0, "IDS": ids, "FRAG": frag,
            "TP": tp, "FP": fp, "FN": fn, "GT": gt, "scores": np.concatenate([np.zeros(0), *scores])}


def recall_thresholds(scores: np.ndarray, num_gt: int, steps: int = RECALL_STEPS) -> tuple[list[float], list[float]]:
    """The score thresholds at which the recall first comes nearest to 1/steps, 2/steps, ... (descending matched
    scores; ``num_gt`` the matches plus the missed), with those recalls.  The last match takes the next step
    whatever recall it reaches; the steps after it have no threshold (AB3DMOT's sampling)."""
    ordered = np.sort(np.asarray(scores, np.float64))[::-1]
    current, thresholds, recalls = 0.0, [], []
    n = len(ordered)
    for i, score in enumerate(ordered.tolist()):
        left = (i + 1) / float(num_gt)
        right = (i + 2) / float(num_gt) if i < n - 1 else left
        if (right - current) < (current - left) and i < n - 1:
            continue  # the next match comes nearer to the recall sought
        thresholds.append(score)
        recalls.append(current)
        current += 1 / float(steps)
    return thresholds[1:], recalls[1:]


def clear_3d(frames: dict[str, list[Frame3d]], min_overlap: float, *, quirks: bool = True) -> dict:
    """AB3DMOT's 3D MOT scores of one class over sequences (``{name: frames_3d(...)}``) at one 3D IoU threshold.

    Fractions in [0, 1] for sAMOTA, AMOTA, AMOTP, MOTA, MOTP; counts at the best threshold; ``None`` for the
    scores where no ground truth is counted.  ``quirks``: as AB3DMOT's script computes them, the numbers
    papers publish (`_Sequence.score` says where it departs from the definitions); False: the definitions."""
    return _scores_3d([_Sequence(f, min_overlap) for f in frames.values()], quirks)


def _scores_3d(sequences: list[_Sequence], quirks: bool) -> dict:
    """`clear_3d` of sequences already built (their matchings cached from earlier scorings)."""
    for seq in sequences:
        seq.reset()
    every = _clear(sequences, 0, -np.inf, 1.0, quirks)
    sums = {"sMOTA": 0.0, "MOTA": 0.0, "MOTP": 0.0}
    best_mota, best_threshold = 0.0, -np.inf
    thresholds, recalls = recall_thresholds(every["scores"], every["TP"] + every["FN"])
    for call, (threshold, recall) in enumerate(zip(thresholds, recalls), start=1):
        at = _clear(sequences, call, threshold, recall, quirks)
        for k in sums:
            sums[k] += at[k]
        if at["MOTA"] > best_mota:
            best_mota, best_threshold = at["MOTA"], threshold
    best = _clear(sequences, len(thresholds) + 1, best_threshold, 1.0, quirks)
    counts = {k: int(best[k]) for k in ("IDS", "FRAG", "TP", "FP", "FN")}
    if best["GT"] == 0:
        return {"sAMOTA": None, "AMOTA": None, "AMOTP": None, "MOTA": None, "MOTP": None, **counts}
    return {"sAMOTA": sums["sMOTA"] / RECALL_STEPS, "AMOTA": sums["MOTA"] / RECALL_STEPS, "AMOTP": sums["MOTP"] / RECALL_STEPS,
            "MOTA": float(best["MOTA"]), "MOTP": float(best["MOTP"]), **counts}


def evaluate_boxes_3d(gt_root: str | Path, results_dir: str | Path, *, sequences: list[str] | None = None,
                      seqmap: str | Path | None = None, classes: tuple[str, ...] = ("Car", "Pedestrian")) -> dict:
    """AB3DMOT's 3D MOT scores per class and 3D IoU threshold, over all sequences and per sequence.

    Ground truth at ``gt_root/label_02/SEQ.txt`` (KITTI tracking labels with their 3D boxes), results at
    ``results_dir/SEQ.txt`` (KITTI tracking results with 3D boxes and a score).  Returns ``{"sequences":
    {name: frames}, "per_class": {cls: {iou: scores}}, "per_sequence": {cls: {iou: {name: scores}}}}``,
    scores as percentages (counts as integers)."""
    gt_root, results_dir = Path(gt_root), Path(results_dir)
    lengths = box_sequence_lengths(gt_root, sequences, seqmap)
    check_results_present(results_dir, lengths)
    files = {name: _read_files(gt_root / "label_02" / f"{name}.txt", results_dir / f"{name}.txt", n) for name, n in lengths.items()}
    per_class, per_sequence = {}, {}
    for cls in classes:
        frames = {name: frames_3d(_of_class(*read, n, cls), cls) for (name, n), read in zip(lengths.items(), files.values())}
        for iou in IOU_THRESHOLDS[cls]:
            sequences = {name: _Sequence(f, iou) for name, f in frames.items()}  # each frame matched once per subset
            per_class.setdefault(cls.lower(), {})[f"{iou:g}"] = _percent(_scores_3d(list(sequences.values()), quirks=True))
            per_sequence.setdefault(cls.lower(), {})[f"{iou:g}"] = {name: _percent(_scores_3d([seq], quirks=True))
                                                                     for name, seq in sequences.items()}
    return {"sequences": lengths, "per_class": per_class, "per_sequence": per_sequence}


def _percent(scores: dict) -> dict:
    return {k: (100.0 * v if isinstance(v, float) else v) for k, v in scores.items()}


def summary_table_3d(result: dict) -> str:
    """The table a person reads: one row per class and 3D IoU threshold (percentages, counts)."""
    rows = [f"{'class':<12}{'3D IoU':>7}" + "".join(f"{k:>8}" for k in REPORTED_3D)]
    for cls, by_iou in result["per_class"].items():
        for iou, r in by_iou.items():
            if r["sAMOTA"] is None:
                rows.append(f"{cls:<12}{iou:>7}  no ground truth in these sequences ({r['FP']} false positives)")
                continue
            rows.append(f"{cls:<12}{iou:>7}" + "".join(f"{r[k]:>8.2f}" if isinstance(r[k], float) else f"{r[k]:>8d}" for k in REPORTED_3D))
    return "\n".join(rows)
