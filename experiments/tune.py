"""The output policy chosen by cross-validation: held-out scores on folds of the training sequences.

The twelve training sequences are split into four folds of three.  For each
fold the policy's thresholds (`ConfirmationConfig`) are chosen on the other
nine sequences, maximising HOTA + sMOTSA of the default mode (``full``), and
scored on the fold's three: first a class's minimum detections per track and
minimum mean detection score (a grid), then, with those fixed, the minimum
score of a reported detection, then the minimum pixels of a reported mask, then whether an entry model
(`confirmation.entry_inputs`: a logistic model of whether a detected entry matches an object, fitted on the
nine sequences' entries of the tracks the base reports, `labelled_entries`) replaces those two floors for
detected entries (the mask floor then holds for fills only), and at which confidence (0.4, 0.5 or 0.6), then, with those fixed, the rule for its recovered entries: either the stricter evidence of a grid (minimum
detections to fill, maximum frames from a fill to the track's nearest
detection) or the fill model, a logistic confidence fitted on the nine
sequences' audited fills (`fill_audit.fit_models`), keeping the fills more
likely right than wrong (confidence at least 0.5) or, stricter, at least 0.65 or 0.8.  Last, on top of
that choice, the online mode's own thresholds (`ConfirmationConfig.online_min_detections`,
``online_min_mean_score``), chosen on the online mode's HOTA + sMOTSA at the delay the choice gives it
(its minimum detections - 1; fewer detections wait the rest as ``online_extra_delay``): the online mode
judges a track's first detections, whose scores run lower than a whole track's.  Every sequence is held out exactly once, so
the held-out rows pool all twelve sequences, each scored with thresholds
chosen without it.  The thresholds chosen on all twelve are the defaults
(``shipped``), except that a class whose recovery did not pay on every
held-out fold (``full`` against ``nofill``: HOTA and sMOTSA not lower, FN
falling by more than FP rises) ships without fills, and one whose online
thresholds did not pay on every held-out fold (HOTA + sMOTSA of the online
mode as it ships not lower than under the offline thresholds) ships without
them (``held_out_offline_thresholds``: its online rows so).

Every pass after the first refines the choice so far (its first setting): it keeps that choice unless
its best setting beats it by more than the standard error of the difference, a jackknife over the
sequences it is chosen on (`common.best_setting`).  Pooled over nine sequences, two settings can tie within a
few tenths while one sequence swings by several HOTA between them; a refinement that pays by less
than the sequences' scatter is not taken.

``online-nofill`` is the online mode without its fills (``max_extension = 0``):
what the online mode's recovery is measured against, as ``nofill`` is for ``full``.

Every mode is tracked once with the policy off (``WORK/results/SOURCE-unconfirmed``, with ``--evidence``
other than auto ``SOURCE-EVIDENCE-unconfirmed``);
a policy is applied to those results exactly as `track_sequence` applies it
(it only drops result entries), so no policy needs a second tracking run.  One exception: the
online mode fills the gap a link closes in the frames its delay holds open, and with the policy off
its delay is 0, so the online rows here hold no such fills (they are those of forward prediction
alone); `online_gap.py` measures the online mode at the delay it ships with.  Every
setting's scores are kept beside those results (``tune-grid.pkl``); with
``--resume`` a setting scored there before is not scored again (delete the file
after changing the output policy's code).

    python experiments/tune.py [--sources simulated,pointrcnn] [--workers 2] [--out DIR]
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import sys
import typing
from pathlib import Path

import common
import fill_audit
from tqdm import tqdm

from motsfusion_jax.host.workers import worker_pool
from motsfusion_jax.tracking.config import NO_GAP_LIMIT as NO_LIMIT  # imports no JAX

MODES = ("nofill", "full", "online", "online-nofill")
#: each mode's tracking mode and settings besides the policy (off)
VARIANTS = {"nofill": ("nofill", {}), "full": ("full", {}), "online": ("online", {}),
            "online-nofill": ("online", {"recovery": {"max_extension": 0}})}
#: the mode each filling mode is measured against
WITHOUT_FILLS = {"full": "nofill", "online": "online-nofill"}
SELECT_MODE = "full"  # the default mode: the policy is chosen for it and used by every mode
FOLDS = common.FOLDS
OFF = common.POLICY_OFF
# per source; both write probabilities (the replay writes PointRCNN's sigmoid, docs/scenes.md), and PointRCNN's
# many persistent false positives want longer and more confident tracks than the simulated detector's
MIN_DETECTIONS = {"simulated": (1, 2, 3, 4, 6), "pointrcnn": (1, 2, 3, 4, 6, 8, 10)}
MIN_MEAN_SCORE = {"simulated": (0.0, 0.6, 0.7, 0.8, 0.9), "pointrcnn": (0.0, 0.6, 0.7, 0.8, 0.9, 0.95)}
MIN_DETECTIONS_TO_FILL = (1, 5, 10, 20)
MAX_FILL_GAP = (NO_LIMIT, 10, 5, 2)
MIN_DETECTION_SCORE = (0.0, 0.5, 0.7, 0.8, 0.9, 0.95)
#: a reported mask's minimum pixels (KITTI's images: 1242 x 375); a car 60 m away covers about 600
MIN_MASK_AREA = (0, 50, 100, 200, 300, 400)
CLASSES = {"simulated": ("car", "pedestrian"), "pointrcnn": ("car", "pedestrian")}
COLUMNS = ("HOTA", "DetA", "AssA", "sMOTSA", "MOTSA", "IDS", "FP", "FN")
FIELDS = ("min_detections", "min_mean_score", "min_detections_to_fill", "max_fill_gap", "fill_model", "min_fill_confidence",
          "min_detection_score", "min_mask_area", "entry_model", "min_entry_confidence", "online_min_detections",
          "online_min_mean_score", "online_extra_delay")
#: the online mode's own thresholds (`ConfirmationConfig.online_min_detections` and the rest); the offline modes ignore them
ONLINE_FIELDS = FIELDS[-3:]
#: the online mode's minimum mean scores tried (with each of the source's `MIN_DETECTIONS` that fits the delay)
ONLINE_MEAN_SCORE = {"simulated": (0.0, 0.6, 0.7, 0.8, 0.85, 0.9), "pointrcnn": (0.7, 0.8, 0.85, 0.9, 0.95)}
MIN_FILL_CONFIDENCE = 0.5  # a fill more likely right than wrong
#: the fill model's confidence floors tried: more likely right than wrong, and stricter (a fill right at IoU 0.5
#: scores less than a detection in sMOTSA, and a wrong one costs a whole false positive)
FILL_CONFIDENCES = (MIN_FILL_CONFIDENCE, 0.65, 0.8)
#: the entry model's confidence floors tried (it replaces the detection-score and mask-area floors)
ENTRY_CONFIDENCES = (0.4, 0.5, 0.6)
#: what a setting shorter than `FIELDS` (a base pair, or one of an earlier `tune.json`) means by the fields it lacks:
#: every fill, no floor, no entry model
LATER_DEFAULTS = {"min_detections_to_fill": 1, "max_fill_gap": NO_LIMIT, "fill_model": (), "min_fill_confidence": MIN_FILL_CONFIDENCE,
                  "min_detection_score": 0.0, "min_mask_area": 0, "entry_model": (), "min_entry_confidence": 0.5,
                  "online_min_detections": None, "online_min_mean_score": None, "online_extra_delay": 0}


def full_setting(setting) -> tuple:
    """``setting`` with every field of `FIELDS` (those it lacks at `LATER_DEFAULTS`), its models as tuples
    (`tune.json` stores them as lists)."""
    setting = tuple(tuple(v) if isinstance(v, list) else v for v in setting)
    return setting + tuple(LATER_DEFAULTS[name] for name in FIELDS[len(setting):])


def changed(setting: tuple, **values) -> tuple:
    """``setting`` (all of `FIELDS`) with some fields replaced."""
    out = list(full_setting(setting))
    for name, value in values.items():
        out[FIELDS.index(name)] = value
    return tuple(out)


def base_settings(source: str) -> list[tuple]:
    """The first pass: detections and mean score, fills unrestricted (the first entry: the policy off)."""
    return [unfilled(base) for base in itertools.product(MIN_DETECTIONS[source], MIN_MEAN_SCORE[source])]


def score_settings(base: tuple) -> list[tuple]:
    """The second pass on top of a chosen base: the minimum score of a reported detection (the first entry:
    the base itself)."""
    return [changed(base, min_detection_score=floor) for floor in MIN_DETECTION_SCORE]


def area_settings(base: tuple) -> list[tuple]:
    """The third pass on top of a chosen base: the minimum pixels of a reported mask (the first entry: the
    base itself)."""
    return [changed(base, min_mask_area=area) for area in MIN_MASK_AREA]


def entry_settings(base: tuple, model: tuple = ()) -> list[tuple]:
    """The fourth pass on top of a chosen base (the first entry: the base itself): the entry model (when there
    is one) in place of the base's detection-score floor and, for detected entries, its mask-area floor (which
    then holds for fills only), at each of `ENTRY_CONFIDENCES`."""
    return [full_setting(base)] + [changed(base, min_detection_score=0.0, entry_model=model, min_entry_confidence=c)
                                   for c in ENTRY_CONFIDENCES if model]


def fill_settings(base: tuple, model: tuple = ()) -> list[tuple]:
    """The last pass on top of a chosen base (the first entry: the base itself): the fill thresholds'
    grid, no fills at all (as ``nofill``), and the fill model alone (when there is one)."""
    grid = [changed(base, min_detections_to_fill=need, max_fill_gap=gap, fill_model=(), min_fill_confidence=MIN_FILL_CONFIDENCE)
            for need, gap in itertools.product(MIN_DETECTIONS_TO_FILL, MAX_FILL_GAP)]
    grid.append(no_fills(base))
    return grid + [changed(base, min_detections_to_fill=1, max_fill_gap=NO_LIMIT, fill_model=model, min_fill_confidence=confidence)
                   for confidence in FILL_CONFIDENCES if model]


def online_settings(base: tuple, source: str) -> list[tuple]:
    """The online pass on top of a chosen setting (the first entry: the setting itself, the online mode judging by
    its offline thresholds): the online mode's own minimum detections and mean score at the same delay, its
    minimum detections - 1 (each ``m`` of `MIN_DETECTIONS` up to it, waiting the rest as extra delay)."""
    delay = full_setting(base)[0] - 1
    return [full_setting(base)] + [changed(base, online_min_detections=m, online_min_mean_score=floor, online_extra_delay=delay - (m - 1))
                                   for m in MIN_DETECTIONS[source] if m - 1 <= delay for floor in ONLINE_MEAN_SCORE[source]]


def offline(setting: tuple) -> tuple:
    """The same setting without the online mode's own thresholds (what the offline modes were scored under)."""
    return changed(setting, **{name: LATER_DEFAULTS[name] for name in ONLINE_FIELDS})


def no_fills(setting: tuple) -> tuple:
    """The same setting reporting no fill (`full` then reports what `nofill` does: no track has
    ``NO_LIMIT`` detections)."""
    return changed(setting, min_detections_to_fill=NO_LIMIT, max_fill_gap=NO_LIMIT, fill_model=(), min_fill_confidence=MIN_FILL_CONFIDENCE)


def unfilled(setting: tuple) -> tuple:
    """The same setting without fill rules."""
    return changed(setting, min_detections_to_fill=1, max_fill_gap=NO_LIMIT, fill_model=(), min_fill_confidence=MIN_FILL_CONFIDENCE)


def setting_from_json(pick: list) -> tuple:
    """A setting as `tune.json` stores it back as the tuple the grids use (`full_setting`)."""
    return full_setting(pick)


def policy(cls: str, setting: tuple):
    from motsfusion_jax.tracking import ConfirmationConfig

    off = ConfirmationConfig(**OFF)
    return dataclasses.replace(off, **{name: getattr(off, name).replace(cls, value) for name, value in zip(FIELDS, full_setting(setting))})


def frame_areas(frames) -> list:
    """Pixels of every result mask of loaded frames (`evaluation.mots.load_sequence`), one array per frame."""
    import numpy as np
    from pycocotools import mask as coco

    return [np.asarray(coco.area(f.tr_masks) if f.tr_masks else np.zeros(0), float) for f in frames]


class Loaded(typing.NamedTuple):
    """One mode's unconfirmed result on one sequence as the policy reads it: the loaded frames
    (`evaluation.mots.load_sequence`) and, per result entry in their order, its frame, track id,
    whether it is a fill (with its `FILL_FEATURES` row) and its mask's pixels; each track's evidence."""

    frames: list
    at: object
    ids: object
    evidence: dict
    recovered: object
    features: object
    areas: object


def load_result(data: str, results: str, seq: str, mode: str) -> Loaded:
    import numpy as np

    from motsfusion_jax.evaluation.mots import load_sequence
    from motsfusion_jax.host.formats.kitti import read_poses
    from motsfusion_jax.tracking import TrackEvidence
    from motsfusion_jax.tracking.confirmation import fill_rows

    n = len(read_poses(Path(data) / "poses" / f"{seq}.txt"))
    frames = load_sequence(Path(data) / "instances_txt" / f"{seq}.txt", Path(results) / mode / f"{seq}.txt", n)
    tracks = json.loads((Path(results) / mode / "details" / f"{seq}.json").read_text())["tracks"]
    evidence = {int(tid): TrackEvidence(t["class_id"], np.asarray(t["frames"], int), np.asarray(t["scores"], float),
                                        np.array([np.nan if a is None else a for a in t["areas"]], float))
                for tid, t in tracks.items()}
    fills = {(int(row[0]), int(tid)): row[1:] for tid, t in tracks.items() for row in t["fills"]}
    at = np.concatenate([np.full(len(f.tr_ids), t) for t, f in enumerate(frames)]).astype(int)
    ids = np.concatenate([f.tr_ids for f in frames]).astype(int)
    recovered, features = fill_rows(list(zip(at.tolist(), ids.tolist())), fills)
    return Loaded(frames, at, ids, evidence, recovered, features, np.concatenate(frame_areas(frames)))


def policy_results(data: str, results: str, seq: str, mode: str):
    """One mode's unconfirmed result on one sequence, and a function giving it under a class's policy setting.

    ``apply(cls, setting)`` returns the loaded frames with only the entries the
    policy reports, exactly as `track_sequence` would have written them."""
    import numpy as np

    from motsfusion_jax.evaluation.mots import selected
    from motsfusion_jax.tracking import reported

    r = load_result(data, results, seq, mode)
    splits = np.cumsum([len(f.tr_ids) for f in r.frames])[:-1]

    def apply(cls: str, setting: tuple):
        keep = reported(r.at, r.ids, r.evidence, policy(cls, setting), online=mode.startswith("online"), recovered=r.recovered,
                        features=r.features, areas=r.areas)
        return selected(r.frames, np.split(keep, splits))

    return r.frames, apply


def labelled_entries(data: str, results: str, seq: str) -> dict:
    """Every entry of the default mode's unconfirmed result on one sequence, as an entry model is fitted on
    them: its class, its track's detections and mean score, whether it is a fill, its mask's pixels, its
    `ENTRY_INPUTS` row (`confirmation.entry_rows`) and its label against the ground truth: 1 where it
    matches an object of its class (mask IoU >= 0.5), -1 where it does not but lies more than half in an
    ignore region (TrackEval then drops it: neither right nor wrong), else 0 (a false positive)."""
    import numpy as np
    from pycocotools import mask as coco

    from motsfusion_jax.tracking import ConfirmationConfig
    from motsfusion_jax.tracking.confirmation import entry_rows

    r = load_result(data, results, seq, SELECT_MODE)
    label = []
    for f in r.frames:
        same = f.gt_classes[:, None] == f.tr_classes[None, :]
        best = np.where(same, f.similarity, 0.0).max(axis=0) if len(f.gt_ids) else np.zeros(len(f.tr_ids))
        ignored = (np.asarray(coco.iou(f.tr_masks, [f.ignore], [1]), float).reshape(-1) > 0.5 if f.ignore and f.tr_masks
                   else np.zeros(len(f.tr_ids), bool))
        label.append(np.where(best >= 0.5, 1, np.where(ignored, -1, 0)))
    ev = [r.evidence[int(i)] for i in r.ids]
    return {"class": np.concatenate([f.tr_classes for f in r.frames]).astype(int), "fill": r.recovered, "areas": r.areas,
            "detections": np.array([e.detections for e in ev]), "mean_score": np.array([e.mean_score for e in ev]),
            "rows": entry_rows(r.at, r.ids, r.evidence, ConfirmationConfig(**OFF), r.areas), "label": np.concatenate(label)}


def fit_entry_model(entries: dict[str, dict], seqs: list[str], cls: str, base: tuple) -> tuple:
    """The entry model (`confirmation.fit_fill_model`, a logistic regression) of a class fitted on the detected
    entries with masks of ``seqs`` in the tracks ``base`` reports (its minimum detections and mean score),
    right against wrong (entries in ignore regions left out); () where there are none."""
    import numpy as np

    from motsfusion_jax.evaluation.mots import CLASS_NAMES
    from motsfusion_jax.tracking.confirmation import fit_fill_model

    cid = {name: c for c, name in CLASS_NAMES.items()}[cls]
    rows, right = [], []
    for s in seqs:
        e = entries[s]
        use = ((e["class"] == cid) & ~e["fill"] & np.isfinite(e["areas"]) & (e["label"] >= 0)
               & (e["detections"] >= base[0]) & (e["mean_score"] >= base[1]))
        rows.append(e["rows"][use])
        right.append(e["label"][use] == 1)
    rows, right = np.concatenate(rows), np.concatenate(right)
    return fit_fill_model(rows, right) if len(right) and 0 < right.sum() < len(right) else ()


def _score_sequence(data: str, results: str, seq: str, wanted: dict) -> tuple[str, dict]:
    """Raw TrackEval results on one sequence of every ``wanted[(mode, class)]`` setting."""
    from motsfusion_jax.evaluation.mots import CLASS_NAMES, sequence_metrics

    class_ids = {name: cid for cid, name in CLASS_NAMES.items()}
    out: dict = {}
    for mode in sorted({mode for mode, _ in wanted}):
        _, apply = policy_results(data, results, seq, mode)
        for (m, cls), settings in wanted.items():
            if m != mode:
                continue
            for setting in settings:
                out[(mode, cls, setting)] = sequence_metrics(apply(cls, setting), class_ids[cls])
    return seq, out


GRID = "tune-grid.pkl"  # beside the unconfirmed results: every setting scored on them so far (`score`)


def load_grid(results: Path, tracked: list[str]) -> dict:
    """The scores an earlier run kept of these results (`score`), less those of the sequences tracked again."""
    import pickle

    path = results / GRID
    grid = pickle.loads(path.read_bytes()) if path.is_file() else {}
    return {s: raw for s, raw in grid.items() if s not in tracked}


def score(args, data: Path, results: Path, seqs: list[str], wanted: dict, grid: dict, label: str) -> None:
    """Add the raw results of ``wanted`` to ``grid[seq]``, one worker per sequence; a setting already in
    the grid is not scored again.  The grid is kept beside the results (`load_grid`), so a run stopped
    half-way resumes where it was."""
    import pickle

    todo = {s: {k: [x for x in v if (k[0], k[1], x) not in grid.get(s, {})] for k, v in wanted.items()} for s in seqs}
    todo = {s: {k: v for k, v in w.items() if v} for s, w in todo.items()}
    todo = {s: w for s, w in todo.items() if w}
    with worker_pool(args.workers) as pool:
        jobs = [pool.submit(_score_sequence, str(data), str(results), s, w) for s, w in todo.items()]
        for job in tqdm(jobs, desc=label, unit="seq"):
            seq, raw = job.result()
            grid.setdefault(seq, {}).update(raw)
    if todo:
        tmp = results / (GRID + ".tmp")
        tmp.write_bytes(pickle.dumps(grid))
        tmp.replace(results / GRID)


def choose(grid: dict, seqs: list[str], cls: str, settings: list[tuple], refines: bool = True) -> tuple:
    """The best of ``settings`` on ``seqs`` in `SELECT_MODE`; where they ``refine`` their first (the choice so
    far), that first unless the best beats it by more than the standard error (`common.best_setting`)."""
    return common.best_setting(grid, seqs, settings, lambda setting: (SELECT_MODE, cls, setting), keep_first=refines)


def describe(setting: tuple) -> str:
    (need, floor, fill_need, gap, model, confidence, detection, area, entry, entry_confidence, online_need, online_floor,
     extra) = full_setting(setting)
    if model:
        rule = f"model >= {confidence:g}"
    elif fill_need >= NO_LIMIT:
        rule = "no fills"
    else:
        rule = f"{fill_need} / {'-' if gap >= NO_LIMIT else gap}"
    floors = f"entry model >= {entry_confidence:g} (fills: {area})" if entry else f"{detection:g} / {area}"
    online = "" if online_need is None else f" / online: {online_need} / {online_floor:g} (+{extra} frames)"
    return f"{need} / {floor:g} / {floors} / {rule}{online}"


def _labelled(data: str, results: str, seq: str) -> tuple[str, list]:
    return seq, fill_audit.labelled_fills(Path(data), Path(results), seq)


def _entries(data: str, results: str, seq: str) -> tuple[str, dict]:
    return seq, labelled_entries(data, results, seq)


def entries(args, data: Path, results: Path, seqs: list[str], label: str) -> dict[str, dict]:
    """`labelled_entries` of every sequence, one worker per sequence."""
    with worker_pool(args.workers) as pool:
        jobs = [pool.submit(_entries, str(data), str(results), s) for s in seqs]
        return dict(job.result() for job in tqdm(jobs, desc=label, unit="seq"))


def labelled(args, data: Path, results: Path, seqs: list[str], label: str) -> dict[str, list]:
    """`fill_audit.labelled_fills` of every sequence, one worker per sequence."""
    with worker_pool(args.workers) as pool:
        jobs = [pool.submit(_labelled, str(data), str(results), s) for s in seqs]
        return dict(job.result() for job in tqdm(jobs, desc=label, unit="seq"))


def main(argv=None) -> int:
    from motsfusion_jax.evaluation.mots import combined

    args, seqs = common.fold_arguments(__doc__.split("\n\n")[0], "tune.py", argv)
    common.check_root(args.kitti_root, seqs)
    report = {"command": common.command_line(), "folds": [list(f) for f in FOLDS], "select_mode": SELECT_MODE,
              "setting": list(FIELDS)}
    rows, fold_rows, chosen_rows, pay_rows, online_rows = [], [], [], [], []
    for source in args.sources.split(","):
        data = common.render(args, seqs, "stereo", source)
        variants = [(mode, VARIANTS[mode][0], {"confirmation": OFF, "fusion": {"evidence": args.evidence}, **VARIANTS[mode][1]})
                    for mode in MODES]
        run = common.track(args, data, seqs, variants, common.unconfirmed_tag(data, args.evidence))
        classes = CLASSES[source]
        grid = load_grid(run["results"], list(run["timings"])) if args.resume else {}
        base = base_settings(source)
        score(args, data, run["results"], seqs, {(m, c): base for m in MODES for c in classes}, grid, f"policies ({source})")
        # each fold's base pick (and the all-twelve one), then the fill thresholds on top of it
        trains = [[s for s in seqs if s not in fold] for fold in FOLDS] + [seqs]
        bases = {c: [choose(grid, train, c, base, refines=False) for train in trains] for c in classes}
        # then each base's minimum detection score
        floors = {c: [score_settings(b) for b in bases[c]] for c in classes}
        score(args, data, run["results"], seqs, {(m, c): sorted({f for o in floors[c] for f in o}, key=repr) for m in MODES for c in classes},
              grid, f"detection-score policies ({source})")
        bases = {c: [choose(grid, train, c, o) for train, o in zip(trains, floors[c])] for c in classes}
        # then each base's minimum mask area
        areas = {c: [area_settings(b) for b in bases[c]] for c in classes}
        score(args, data, run["results"], seqs, {(m, c): sorted({a for o in areas[c] for a in o}, key=repr) for m in MODES for c in classes},
              grid, f"mask-area policies ({source})")
        bases = {c: [choose(grid, train, c, o) for train, o in zip(trains, areas[c])] for c in classes}
        # then each base's entry model, fitted on its nine sequences' full-mode entries (and the all-twelve one)
        entries_of = entries(args, data, run["results"], seqs, f"labelling entries ({source})")
        entry_models = {c: [fit_entry_model(entries_of, train, c, b) for train, b in zip(trains, bases[c])] for c in classes}
        judged = {c: [entry_settings(b, m) for b, m in zip(bases[c], entry_models[c])] for c in classes}
        score(args, data, run["results"], seqs, {(m, c): sorted({j for o in judged[c] for j in o}, key=repr) for m in MODES for c in classes},
              grid, f"entry-model policies ({source})")
        bases = {c: [choose(grid, train, c, o) for train, o in zip(trains, judged[c])] for c in classes}
        # each fold's fill model, fitted on its nine sequences' full-mode fills under its base (and the all-twelve one)
        fills_of = labelled(args, data, run["results"] / SELECT_MODE, seqs, f"auditing fills ({source})")
        models = {c: [fill_audit.fit_models(fills_of, train, c, b[0], b[1]) for train, b in zip(trains, bases[c])] for c in classes}
        options = {c: [fill_settings(b, m) for b, m in zip(bases[c], models[c])] for c in classes}
        # the modes without fills score a fill setting as its base (`unfilled`)
        wanted = {(m, c): sorted({f for o in options[c] for f in o}, key=repr) for m in MODES if m in WITHOUT_FILLS for c in classes}
        score(args, data, run["results"], seqs, wanted, grid, f"fill policies ({source})")
        # then the online mode's own thresholds on top of each choice, chosen on the online mode at the same delay
        chosen = {c: [choose(grid, train, c, o) for train, o in zip(trains, options[c])] for c in classes}
        online = {c: [online_settings(b, source) for b in chosen[c]] for c in classes}
        score(args, data, run["results"], seqs, {("online", c): sorted({o for opts in online[c] for o in opts[1:]}, key=repr) for c in classes},
              grid, f"online policies ({source})")
        online_picks = {c: [common.best_setting(grid, train, o, lambda setting, c=c: ("online", c, setting), keep_first=True)
                            for train, o in zip(trains, online[c])]
                        for c in classes}
        score(args, data, run["results"], seqs, {("online-nofill", c): sorted({unfilled(p) for p in online_picks[c]}, key=repr) for c in classes},
              grid, f"online policies without fills ({source})")
        report[source] = {"chosen": {}, "held_out": {}, "in_sample_default": {}, "unconfirmed": {}, "per_fold": {}, "recovery_pays": {},
                          "online_pays": {}, "held_out_offline_thresholds": {}, "shipped_modes": {}, "as_shipped": {}}
        for cls in classes:
            *picks, default = online_picks[cls]
            report[source]["chosen"][cls] = {"per_fold": picks, "all_twelve": default}

            def key(setting, mode, cls=cls):
                """A setting's key into the grid in a mode: the offline modes scored it without its online
                thresholds, the modes without fills without its fill rules."""
                setting = setting if mode.startswith("online") else offline(setting)
                return mode, cls, setting if mode in WITHOUT_FILLS else unfilled(setting)

            for mode in MODES:
                m_held = common.held_out(grid, picks, lambda setting, mode=mode: key(setting, mode))
                m_off = combined({s: grid[s][key(base[0], mode)] for s in seqs})
                report[source]["held_out"].setdefault(cls, {})[mode] = m_held
                report[source]["unconfirmed"].setdefault(cls, {})[mode] = m_off
                report[source]["in_sample_default"].setdefault(cls, {})[mode] = combined({s: grid[s][key(default, mode)] for s in seqs})
                rows.append([source, cls, mode, "every track reported (policy off)"] + [m_off[k] for k in COLUMNS])
                rows.append([source, cls, mode, "policy chosen without the sequence"] + [m_held[k] for k in COLUMNS])
                print(" | ".join(str(v) for v in rows[-2]), "\n" + " | ".join(str(v) for v in rows[-1]), flush=True)
                for k, (fold, pick) in enumerate(zip(FOLDS, picks)):
                    m_fold = combined({s: grid[s][key(pick, mode)] for s in fold})
                    report[source]["per_fold"].setdefault(cls, {}).setdefault(mode, []).append(m_fold)
                    fold_rows.append([source, cls, mode, k, ",".join(fold)] + [m_fold[c] for c in ("HOTA", "sMOTSA", "IDS", "FP", "FN")])
            for mode, base_mode in WITHOUT_FILLS.items():
                for k, fold in enumerate(FOLDS):
                    with_, without = (report[source]["per_fold"][cls][m][k] for m in (mode, base_mode))
                    d = {c: with_[c] - without[c] for c in ("HOTA", "sMOTSA", "FP", "FN")}
                    # unchanged FP and FN (no fill kept) pays if the scores hold
                    pays = d["HOTA"] >= 0 and d["sMOTSA"] >= 0 and (-d["FN"] > d["FP"] or d["FP"] == d["FN"] == 0)
                    report[source]["recovery_pays"].setdefault(cls, {}).setdefault(mode, []).append({**d, "pays": pays})
                    pay_rows.append([source, cls, f"{mode} - {base_mode}", k, ",".join(fold), f"{d['HOTA']:+.2f}", f"{d['sMOTSA']:+.2f}",
                                     f"{int(d['FP']):+d}", f"{int(d['FN']):+d}", "yes" if pays else "no"])
            # the shipped policy: the all-twelve choice, without fills unless they paid on every held-out fold
            pays_everywhere = all(r["pays"] for r in report[source]["recovery_pays"][cls][SELECT_MODE])
            shipped = default if pays_everywhere else no_fills(default)
            # and without the online mode's own thresholds unless they paid on every held-out fold: HOTA + sMOTSA
            # of the online mode as it ships (with fills or without) not lower than judged by the offline thresholds
            online_mode = "online" if pays_everywhere else "online-nofill"
            report[source]["held_out_offline_thresholds"][cls] = {mode: common.held_out(grid, picks, lambda s, mode=mode: key(offline(s), mode))
                                                                  for mode in ("online", "online-nofill")}
            for k, (fold, pick) in enumerate(zip(FOLDS, picks)):
                own = report[source]["per_fold"][cls][online_mode][k]
                judged = combined({s: grid[s][key(offline(pick), online_mode)] for s in fold})
                d = {c: own[c] - judged[c] for c in ("HOTA", "sMOTSA")}
                pays = d["HOTA"] + d["sMOTSA"] >= 0
                report[source]["online_pays"].setdefault(cls, []).append({**d, "mode": online_mode, "pays": pays})
                online_rows.append([source, cls, online_mode, k, ",".join(fold), f"{d['HOTA']:+.2f}", f"{d['sMOTSA']:+.2f}", "yes" if pays else "no"])
            own = all(r["pays"] for r in report[source]["online_pays"][cls])
            if not own:
                shipped = offline(shipped)
            report[source]["chosen"][cls]["shipped"] = shipped
            # how the class ships (its default and online mode, with fills or not, the online mode's own thresholds or not)
            # and those modes' held-out rows, which `peers.py` and `benchmarks/report.py` read
            default_mode = SELECT_MODE if pays_everywhere else WITHOUT_FILLS[SELECT_MODE]
            report[source]["shipped_modes"][cls] = {"default": default_mode, "online": online_mode, "fills": pays_everywhere,
                                                   "online_thresholds": own}
            online_rows_of = report[source]["held_out"] if own else report[source]["held_out_offline_thresholds"]
            report[source]["as_shipped"][cls] = {"default": report[source]["held_out"][cls][default_mode],
                                                 "online": online_rows_of[cls][online_mode]}
            chosen_rows.append([source, cls] + [describe(s) for s in picks] + [describe(default), describe(shipped)])
    notes = [f"KITTI replay of the twelve training sequences, stereo depth; folds {', '.join('/'.join(f) for f in FOLDS)}.",
             f"Command: `{common.command_line()}`.",
             f"Thresholds chosen per fold on the other nine sequences (best HOTA + sMOTSA of `{SELECT_MODE}`), "
             "applied to every mode; the held-out rows pool the twelve sequences, each scored with the thresholds "
             "of the fold that held it out. Each pass after the first keeps the choice so far unless its best "
             "setting beats it by more than the standard error of the difference (jackknife over the sequences it is chosen on)."]
    extra = ["", "## Thresholds chosen (min detections / min mean score / min detection score / min mask area, or the entry model / fill rule: "
             "min detections to fill / max fill gap, or the fill model / where set, the online mode's own: min detections / "
             "min mean score, and its extra frames of delay)", "",
             "| detections | class | " + " | ".join(f"without fold {k}" for k in range(len(FOLDS))) + " | all twelve | shipped |",
             "|" + "---|" * (4 + len(FOLDS))]
    extra += ["| " + " | ".join(str(v) for v in r) + " |" for r in chosen_rows]
    extra += ["", "## Each fold held out", "", "| detections | class | mode | fold | sequences | HOTA | sMOTSA | IDS | FP | FN |",
              "|" + "---|" * 10]
    extra += ["| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r) + " |" for r in fold_rows]
    extra += ["", "## Does recovery pay held out? Each fold, the mode with fills minus the same mode without", "",
              "Pays: HOTA and sMOTSA not lower, and FN falls by more than FP rises.", "",
              "| detections | class | modes | fold | sequences | HOTA | sMOTSA | FP | FN | pays |", "|" + "---|" * 10]
    extra += ["| " + " | ".join(str(v) for v in r) + " |" for r in pay_rows]
    extra += ["", "## Do the online mode's own thresholds pay held out? Each fold, the online mode as it ships (with or without fills) "
              "minus the same judged by the offline thresholds", "",
              "Pays: HOTA + sMOTSA not lower. A class ships them only where they pay on every fold.", "",
              "| detections | class | mode | fold | sequences | HOTA | sMOTSA | pays |", "|" + "---|" * 8]
    extra += ["| " + " | ".join(str(v) for v in r) + " |" for r in online_rows]
    common.write_table(args.out / "tune.md", "Output policy by cross-validation on the KITTI replay",
                       ["detections", "class", "mode", "policy", *COLUMNS], rows, notes, extra)
    common.save_json(args.out / "tune.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
