"""MOTS evaluation: equal to TrackEval's own kitti_mots evaluation, and its edge cases."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from motsfusion_jax.evaluation import evaluate_mots
from motsfusion_jax.host.formats import MotsRecord, SeqmapEntry, write_mots_txt, write_seqmap
from motsfusion_jax.host.rle import encode_mask
from motsfusion_jax.host.sequence import Sequence
from motsfusion_jax.scenes import SensorConfig, synth_street, write_sequence
from motsfusion_jax.tracking import build_tracklets, oracle_tracklets, to_tracks

trackeval = pytest.importorskip("trackeval")


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """A 24-frame street, tracked in 2D and by the oracle, results in TrackEval's tree layout."""
    root = tmp_path_factory.mktemp("street")
    write_sequence(synth_street(seed=1, num_frames=24), SensorConfig(seed=1), root, progress=False)
    seq = Sequence.load(root, "synth")
    trackers = root / "trackers"
    for name, tracklets in (("2d", build_tracklets(seq)), ("oracle", oracle_tracklets(seq))):
        to_tracks(tracklets, seq.name, seq.num_frames, seq.image_size).write_mots(trackers / name / "synth.txt")
    return root, trackers


def trackeval_kitti_mots(gt_root: Path, trackers: Path, tracker: str, out: Path) -> dict:
    from trackeval.datasets import KittiMOTS
    from trackeval.metrics import CLEAR, HOTA, Identity

    eval_config = trackeval.Evaluator.get_default_eval_config()
    eval_config.update(USE_PARALLEL=False, PRINT_RESULTS=False, PRINT_CONFIG=False, TIME_PROGRESS=False, OUTPUT_SUMMARY=False,
                       OUTPUT_DETAILED=False, PLOT_CURVES=False, DISPLAY_LESS_PROGRESS=True, OUTPUT_EMPTY_CLASSES=False)
    dataset_config = KittiMOTS.get_default_dataset_config()
    dataset_config.update(GT_FOLDER=str(gt_root), TRACKERS_FOLDER=str(trackers), TRACKERS_TO_EVAL=[tracker], TRACKER_SUB_FOLDER="",
                          # TrackEval's seqmap sniffer fails on one-line files, so the sequence is named directly
                          SEQ_INFO={"synth": 24}, GT_LOC_FORMAT="{gt_folder}/instances_txt/{seq}.txt",
                          OUTPUT_FOLDER=str(out), PRINT_CONFIG=False)
    results, _ = trackeval.Evaluator(eval_config).evaluate([KittiMOTS(dataset_config)], [HOTA(), CLEAR(), Identity()])
    return results["KittiMOTS"][tracker]["COMBINED_SEQ"]


@pytest.mark.slow
@pytest.mark.parametrize("tracker", ["2d", "oracle"])
def test_numbers_equal_trackevals_own_kitti_mots_evaluation(scored, tracker, tmp_path):
    root, trackers = scored
    ours = evaluate_mots(root, trackers / tracker)
    theirs = trackeval_kitti_mots(root, trackers, tracker, tmp_path)
    for cls in ("car", "pedestrian"):
        o, t = ours["per_class"][cls], theirs[cls]
        assert o["TP"] == t["CLEAR"]["CLR_TP"] and o["FP"] == t["CLEAR"]["CLR_FP"] and o["FN"] == t["CLEAR"]["CLR_FN"]
        assert o["IDS"] == t["CLEAR"]["IDSW"]
        for key, metric, field in (("sMOTSA", "CLEAR", "sMOTA"), ("MOTSA", "CLEAR", "MOTA"), ("MOTSP", "CLEAR", "MOTP"),
                                   ("HOTA", "HOTA", "HOTA"), ("DetA", "HOTA", "DetA"), ("AssA", "HOTA", "AssA"), ("IDF1", "Identity", "IDF1")):
            assert o[key] == pytest.approx(100 * np.mean(t[metric][field]), abs=1e-9), (cls, key)
    assert ours["per_class"]["car"]["TP"] > 50


def test_oracle_has_no_identity_switches_and_beats_2d(scored):
    root, trackers = scored
    oracle, two_d = evaluate_mots(root, trackers / "oracle"), evaluate_mots(root, trackers / "2d")
    assert oracle["overall"]["IDS"] == 0
    assert oracle["overall"]["HOTA"] >= two_d["overall"]["HOTA"]
    assert oracle["overall"]["FN"] == two_d["overall"]["FN"]  # same detections


H, W = 10, 12


def _square(r0, c0, size=4):
    m = np.zeros((H, W), bool)
    m[r0:r0 + size, c0:c0 + size] = True
    return encode_mask(m)


def _case(tmp_path, gt, results, frames):
    write_mots_txt(tmp_path / "instances_txt" / "s.txt", [MotsRecord(*g, H, W, m) for g, m in gt])
    write_mots_txt(tmp_path / "res" / "s.txt", [MotsRecord(*r, H, W, m) for r, m in results])
    write_seqmap(tmp_path / "map.seqmap", [SeqmapEntry("s", 0, frames - 1)])
    return evaluate_mots(tmp_path, tmp_path / "res", seqmap=tmp_path / "map.seqmap")


def test_empty_results_count_every_object_as_missed(tmp_path):
    r = _case(tmp_path, [((0, 1001, 1), _square(0, 0)), ((1, 1001, 1), _square(0, 1))], [], 2)
    car = r["per_class"]["car"]
    assert (car["TP"], car["FP"], car["FN"], car["IDS"]) == (0, 0, 2, 0) and car["MOTSA"] == 0.0


def test_empty_ground_truth_counts_every_result_as_false(tmp_path):
    r = _case(tmp_path, [], [((0, 5, 1), _square(0, 0))], 1)
    car = r["per_class"]["car"]
    assert (car["TP"], car["FP"], car["FN"]) == (0, 1, 0)


def test_unmatched_result_over_an_ignore_region_is_not_a_false_positive(tmp_path):
    gt = [((0, 1001, 1), _square(0, 0)), ((0, 10000, 10), _square(5, 6))]
    inside = _case(tmp_path, gt, [((0, 1, 1), _square(0, 0)), ((0, 2, 1), _square(5, 6))], 1)
    assert inside["per_class"]["car"]["FP"] == 0
    outside = _case(tmp_path / "b", [gt[0]], [((0, 1, 1), _square(0, 0)), ((0, 2, 1), _square(5, 6))], 1)
    assert outside["per_class"]["car"]["FP"] == 1


def test_overlapping_results_are_refused_with_file_and_line(tmp_path):
    from motsfusion_jax.host import FormatError

    with pytest.raises(FormatError, match=r"res/s\.txt:2: mask of object 2 overlaps another mask in frame 0"):
        _case(tmp_path, [((0, 1001, 1), _square(0, 0))], [((0, 1, 1), _square(0, 0)), ((0, 2, 1), _square(1, 1))], 1)


def test_a_switch_across_a_gap_counts_as_an_mots_id_switch(tmp_path):
    # object seen in frames 0 and 2, missing in frame 1; the result changes id across the gap
    gt = [((0, 1001, 1), _square(0, 0)), ((2, 1001, 1), _square(0, 0))]
    r = _case(tmp_path, gt, [((0, 1, 1), _square(0, 0)), ((2, 2, 1), _square(0, 0))], 3)
    assert r["per_class"]["car"]["IDS"] == 1


def test_a_gap_is_bridged_only_when_the_same_result_id_holds_both_sides(tmp_path):
    from motsfusion_jax.evaluation.merges import bridged_gaps
    from motsfusion_jax.evaluation.mots import load_sequence

    # car 1001 hidden in frame 1, car 1002 hidden in frames 1-2, pedestrian 2003 hidden in frame 1
    gt = [((0, 1001, 1), _square(0, 0)), ((2, 1001, 1), _square(0, 0)),
          ((0, 1002, 1), _square(5, 6)), ((3, 1002, 1), _square(5, 6)),
          ((0, 2003, 2), _square(0, 7, 3)), ((2, 2003, 2), _square(0, 7, 3))]
    results = [((0, 1, 1), _square(0, 0)), ((2, 1, 1), _square(0, 0)),  # the same id across the gap
               ((0, 2, 1), _square(5, 6)), ((3, 3, 1), _square(5, 6)),  # a new id after it
               ((0, 4, 2), _square(0, 7, 3))]  # the pedestrian is not found after its gap
    write_mots_txt(tmp_path / "gt.txt", [MotsRecord(*g, H, W, m) for g, m in gt])
    write_mots_txt(tmp_path / "res.txt", [MotsRecord(*r, H, W, m) for r, m in results])
    frames = load_sequence(tmp_path / "gt.txt", tmp_path / "res.txt", 4)
    gaps = [{"track": 1, "last_visible": 0, "reappears": 2, "length": 1},
            {"track": 2, "last_visible": 0, "reappears": 3, "length": 2},
            {"track": 3, "last_visible": 0, "reappears": 2, "length": 1}]
    assert bridged_gaps(frames, gaps) == {"gaps": 3, "detected_both_sides": 2, "bridged": 1}
    assert bridged_gaps(frames, gaps, class_id=1) == {"gaps": 2, "detected_both_sides": 2, "bridged": 1}
    assert bridged_gaps(frames, gaps, class_id=2) == {"gaps": 1, "detected_both_sides": 0, "bridged": 0}


def test_a_class_without_ground_truth_is_reported_as_such_not_as_a_score(tmp_path, capsys):
    from motsfusion_jax.evaluation import marked_without_ground_truth, summary_table
    from motsfusion_jax.front.cli import main

    # cars only in the ground truth; one false pedestrian
    r = _case(tmp_path, [((0, 1001, 1), _square(0, 0))], [((0, 1, 1), _square(0, 0)), ((0, 2002, 2), _square(10, 10))], 1)
    assert r["per_class"]["pedestrian"]["sMOTSA"] < 0  # TrackEval's number: minus the false positives
    marked = marked_without_ground_truth(r)
    ped, car = marked["per_class"]["pedestrian"], marked["per_class"]["car"]
    assert ped["HOTA"] is None and ped["sMOTSA"] is None and ped["LocA"] is None and (ped["FP"], ped["TP"]) == (1, 0)
    assert car == r["per_class"]["car"] and marked["per_sequence"]["pedestrian"]["s"]["HOTA"] is None
    table = summary_table(r)
    assert "pedestrian    no ground truth in these sequences (1 false positives)" in table and "-100.00" not in table
    out = tmp_path / "m.json"
    assert main(["eval", "--gt", str(tmp_path), "--results", str(tmp_path / "res"), "--seqmap", str(tmp_path / "map.seqmap"),
                 "--json", str(out)]) == 0
    assert "no ground truth" in capsys.readouterr().out
    assert json.loads(out.read_text())["per_class"]["pedestrian"]["HOTA"] is None


def test_eval_command_prints_and_writes_json(scored, tmp_path):
    root, trackers = scored
    out = tmp_path / "m.json"
    done = subprocess.run([sys.executable, "-m", "motsfusion_jax", "eval", "--gt", str(root), "--results", str(trackers / "2d"), "--json", str(out)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "sMOTSA" in done.stdout and "pedestrian" in done.stdout and "overall" in done.stdout
    data = json.loads(out.read_text())
    for cls in ("car", "pedestrian"):
        assert set(("HOTA", "DetA", "AssA", "sMOTSA", "MOTSA", "IDS", "FP", "FN", "TP", "IDF1")) <= set(data["per_class"][cls])
        assert isinstance(data["per_class"][cls]["IDS"], int)
    missing = subprocess.run([sys.executable, "-m", "motsfusion_jax", "eval", "--gt", str(root), "--results", str(tmp_path / "none")],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "missing: no result file for 1 of 1 sequence(s): synth.txt" in missing.stderr


# ----------------------------------------------------------------- boxes (MOT)

from motsfusion_jax.evaluation import evaluate_boxes, write_tracking_results  # noqa: E402
from motsfusion_jax.host.formats import TrackingLabel, write_tracking_labels  # noqa: E402


@pytest.fixture(scope="module")
def scored_boxes(scored, tmp_path_factory):
    root, _ = scored
    seq = Sequence.load(root, "synth")
    trackers = tmp_path_factory.mktemp("box_trackers")
    for name, tracklets in (("2d", build_tracklets(seq)), ("oracle", oracle_tracklets(seq))):
        write_tracking_results(trackers / name / "data" / "synth.txt", to_tracks(tracklets, seq.name, seq.num_frames, seq.image_size))
    # KITTI tracking seqmaps give the frame count as END (MOTS seqmaps: the last frame)
    write_seqmap(root / "evaluate_tracking.seqmap.training", [SeqmapEntry("synth", 0, 24)])
    return root, trackers


def trackeval_kitti_boxes(gt_root, trackers, tracker, out):
    from trackeval.datasets import Kitti2DBox
    from trackeval.metrics import CLEAR, HOTA

    eval_config = trackeval.Evaluator.get_default_eval_config()
    eval_config.update(USE_PARALLEL=False, PRINT_RESULTS=False, PRINT_CONFIG=False, TIME_PROGRESS=False, OUTPUT_SUMMARY=False,
                       OUTPUT_DETAILED=False, PLOT_CURVES=False, DISPLAY_LESS_PROGRESS=True, OUTPUT_EMPTY_CLASSES=False)
    config = Kitti2DBox.get_default_dataset_config()
    config.update(GT_FOLDER=str(gt_root), TRACKERS_FOLDER=str(trackers), TRACKERS_TO_EVAL=[tracker], SPLIT_TO_EVAL="training",
                  OUTPUT_FOLDER=str(out), PRINT_CONFIG=False)
    results, _ = trackeval.Evaluator(eval_config).evaluate([Kitti2DBox(config)], [HOTA(), CLEAR()])
    return results["Kitti2DBox"][tracker]["COMBINED_SEQ"]


@pytest.mark.parametrize("tracker", ["2d", "oracle"])
def test_box_numbers_equal_trackevals_kitti_2d_box_evaluation(scored_boxes, tracker, tmp_path):
    root, trackers = scored_boxes
    ours = evaluate_boxes(root, trackers / tracker / "data", sequences=["synth"])
    theirs = trackeval_kitti_boxes(root, trackers, tracker, tmp_path)
    for cls in ("car", "pedestrian"):
        o, t = ours["per_class"][cls], theirs[cls]
        assert (o["TP"], o["FP"], o["FN"], o["IDS*"]) == (t["CLEAR"]["CLR_TP"], t["CLEAR"]["CLR_FP"], t["CLEAR"]["CLR_FN"], t["CLEAR"]["IDSW"])
        assert o["MOTA*"] == pytest.approx(100 * t["CLEAR"]["MOTA"], abs=1e-9)
        assert o["HOTA"] == pytest.approx(100 * np.mean(t["HOTA"]["HOTA"]), abs=1e-9)
        assert o["IDS"] <= o["IDS*"]
    assert ours["per_class"]["car"]["TP"] > 50


def test_box_switch_across_a_gap_counts_in_ids_star_not_in_kittis_ids(tmp_path):
    car = lambda frame, tid, score=None: TrackingLabel(frame, tid, "Car", 0.0, 0, 0.0, (10.0, 10.0, 60.0, 50.0), (1.5, 1.6, 3.9), (0.0, 1.6, 20.0), 0.0, score)
    write_tracking_labels(tmp_path / "label_02" / "s.txt", [car(0, 1), car(1, 1), car(2, 1), car(3, 1)])
    # result: id 7 in frames 0-1, nothing in frame 2 (a gap), id 8 in frame 3: one switch across the gap
    write_tracking_labels(tmp_path / "res" / "s.txt", [car(0, 7, 1.0), car(1, 7, 1.0), car(3, 8, 1.0)])
    write_seqmap(tmp_path / "map.seqmap", [SeqmapEntry("s", 0, 3)])
    gap = evaluate_boxes(tmp_path, tmp_path / "res", seqmap=tmp_path / "map.seqmap")["per_class"]["car"]
    assert (gap["IDS"], gap["IDS*"], gap["FN"], gap["TP"]) == (0, 1, 1, 3)
    write_tracking_labels(tmp_path / "res" / "s.txt", [car(0, 7, 1.0), car(1, 7, 1.0), car(2, 8, 1.0), car(3, 8, 1.0)])
    direct = evaluate_boxes(tmp_path, tmp_path / "res", seqmap=tmp_path / "map.seqmap")["per_class"]["car"]
    assert (direct["IDS"], direct["IDS*"]) == (1, 1)
    assert direct["MOTA"] == pytest.approx(100 * (1 - 1 / 4))


def test_the_association_audit_counts_a_track_life_where_it_is_lost(load_experiment):
    """experiments/assa_audit.py's counts on a hand-made life: one object found late, switched once to a
    new id (a fragment), lost a frame inside and at the end; then switched to its neighbour's id (a swap)."""
    from types import SimpleNamespace

    audit = load_experiment("assa_audit")

    def frame(gt, tr, iou):
        return SimpleNamespace(gt_ids=np.array(gt), gt_classes=np.ones(len(gt), int), tr_ids=np.array(tr),
                               tr_classes=np.ones(len(tr), int), similarity=np.array(iou, float).reshape(len(gt), len(tr)))

    frames = [frame([7], [], []), frame([7], [1], [[0.9]]), frame([7], [1], [[0.3]]), frame([7], [2], [[0.8]]),
              frame([7, 8], [2, 3], [[0.6, 0.0], [0.0, 0.9]]), frame([7, 8], [3], [[0.0], [0.7]]), frame([8], [3], [[0.1]])]
    # object 7: missed at 0 (start), 1 matched id 1, 2 missed (inside), 3-4 id 2 (a switch), 5 missed (end)
    # object 8: 4-5 id 3, 6 missed (end); id 3 covers only 8, so nothing is shared
    counts = audit.track_lives(frames, 1)
    assert counts == {"gt_tracks": 2, "gt_frames": 9, "matched": 5, "start": 1, "end": 2, "inside": 1, "switches": 1,
                      "fragments": 1, "swaps": 0, "shared": 0}  # id 2 holds only object 7: its track was cut
    frames[5] = frame([7, 8], [3], [[0.7], [0.0]])  # id 3 on object 7 at frame 5: one id over two objects
    swapped = audit.track_lives(frames, 1)
    assert (swapped["shared"], swapped["switches"], swapped["fragments"], swapped["swaps"]) == (1, 2, 1, 1)


def test_a_refinement_is_chosen_only_where_it_pays_beyond_the_sequences_scatter(monkeypatch, load_experiment):
    """experiments/common.py's selection: the jackknife standard error of a pooled difference is the
    textbook one for a mean; with ``keep_first`` the first setting stays unless the best beats it by
    more than that error."""
    import motsfusion_jax.evaluation.mots as mots

    common = load_experiment("common")

    d = np.array([1.0, -2.0, 4.0, 0.5, 3.0])
    seqs = [f"s{i}" for i in range(len(d))]
    error = common.difference_error(lambda over: float(np.mean([d[seqs.index(s)] for s in over])), seqs)
    assert error == pytest.approx(np.std(d, ddof=1) / np.sqrt(len(d)))
    assert common.difference_error(lambda over: 1.0, seqs) == 0.0

    # a stand-in for TrackEval's pooling: the mean of per-sequence numbers, as HOTA and sMOTSA halves
    monkeypatch.setattr(mots, "combined", lambda raw: {"HOTA": float(np.mean(list(raw.values()))) / 2,
                                                       "sMOTSA": float(np.mean(list(raw.values()))) / 2})
    scattered = {s: {"first": 10.0, "better": 10.0 + v} for s, v in zip(seqs, d)}  # mean +1.3, error 1.1
    noisy = {s: {"first": 10.0, "better": 10.0 + v} for s, v in zip(seqs, 3 * d)}  # mean +3.9, error 3.4
    steady = {s: {"first": 10.0, "better": 10.2} for s in seqs}  # +0.2 everywhere: error 0
    tied = {s: {"first": 10.0, "better": 10.0 + v} for s, v in zip(seqs, d - d.mean() + 0.5)}  # +0.5, error 1.1
    pick = lambda grid, keep: common.best_setting(grid, seqs, ["first", "better"], lambda name: name, keep_first=keep)
    assert pick(steady, True) == pick(scattered, True) == pick(noisy, True) == "better"
    assert pick(tied, True) == "first"
    assert pick(tied, False) == "better"
