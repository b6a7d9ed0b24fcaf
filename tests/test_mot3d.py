"""AB3DMOT's 3D MOT evaluation (`evaluation.mot3d`): its counting rules on small hand-made cases.

The check against AB3DMOT's own script on real result files is `experiments/ab3dmot_eval_check.py` (it needs a
checkout of AB3DMOT, which is not shipped)."""

import json

import numpy as np
import pytest

from motsfusion_jax.evaluation.mot3d import Frame3d, _Sequence, clear_3d, evaluate_boxes_3d, recall_thresholds
from motsfusion_jax.front.cli import main
from motsfusion_jax.host.formats import SeqmapEntry, TrackingLabel, write_seqmap, write_tracking_labels

BOX = (100.0, 100.0, 160.0, 160.0)  # 60 px high: counted


def car(frame, tid, score=None, *, kind="Car", x=0.0, occluded=0, box=BOX):
    return TrackingLabel(frame, tid, kind, 0.0, occluded, 0.0, box, (1.5, 1.6, 4.0), (x, 1.6, 20.0), 0.0, score)


def scored(tmp_path, gt, results, frames, **kw):
    write_tracking_labels(tmp_path / "label_02" / "s.txt", gt)
    write_tracking_labels(tmp_path / "res" / "s.txt", results)
    write_seqmap(tmp_path / "map.seqmap", [SeqmapEntry("s", 0, frames)])
    return evaluate_boxes_3d(tmp_path, tmp_path / "res", seqmap=tmp_path / "map.seqmap", **kw)


def test_a_switch_between_consecutive_appearances_and_the_recall_average(tmp_path):
    r = scored(tmp_path, [car(t, 1) for t in range(4)], [car(0, 7, 1.0), car(1, 7, 1.0), car(2, 8, 1.0), car(3, 8, 1.0)], 4)
    c = r["per_class"]["car"]["0.25"]
    assert (c["TP"], c["FP"], c["FN"], c["IDS"], c["FRAG"]) == (4, 0, 0, 1, 1)
    assert c["MOTA"] == pytest.approx(75.0) and c["MOTP"] == pytest.approx(100.0, abs=1e-3)
    # four matches of equal score reach recall 1/40, 2/40 and 3/40 (the first, at recall 0, is dropped); each
    # threshold keeps everything: sMOTA clips to 1, MOTA 0.75; the 37 recalls never reached add 0
    assert c["sAMOTA"] == pytest.approx(100 * 3 / 40) and c["AMOTA"] == pytest.approx(100 * 3 * 0.75 / 40)
    assert c["AMOTP"] == pytest.approx(100 * 3 / 40, abs=1e-3)
    assert set(r["per_class"]) == {"car", "pedestrian"} and set(r["per_class"]["car"]) == {"0.25", "0.5", "0.7"}
    assert r["per_class"]["pedestrian"]["0.25"]["sAMOTA"] is None  # no ground truth: no score


def test_an_ignored_appearance_forgets_the_id_and_a_gap_is_a_fragmentation_not_a_switch(tmp_path):
    gt = [car(0, 1), car(1, 1), car(2, 1, occluded=3), car(3, 1)]
    r = scored(tmp_path, gt, [car(0, 7, 1.0), car(1, 7, 1.0), car(2, 8, 1.0), car(3, 8, 1.0)], 4)["per_class"]["car"]["0.5"]
    assert (r["TP"], r["FN"], r["IDS"]) == (4, 0, 0)  # the ignored match is a TP but not counted in MOTA's objects
    assert r["MOTA"] == pytest.approx(100.0)
    r = scored(tmp_path, [car(t, 1) for t in range(4)], [car(0, 7, 1.0), car(1, 7, 1.0), car(3, 8, 1.0)], 4)["per_class"]["car"]["0.5"]
    assert (r["TP"], r["FN"], r["IDS"], r["FRAG"]) == (3, 1, 0, 1)


def test_results_that_are_not_counted(tmp_path):
    dontcare = TrackingLabel(0, -1, "DontCare", -1, -1, -10.0, (300.0, 100.0, 400.0, 200.0), (-1000.0,) * 3, (-1000.0,) * 3, -10.0)
    gt = [car(0, 1), dontcare]
    results = [car(0, 7, 1.0), car(0, 8, 1.0, x=10.0, box=(10.0, 10.0, 50.0, 30.0)),  # 20 px high
               car(0, 9, 1.0, x=-10.0, box=(310.0, 110.0, 390.0, 190.0)),  # inside the DontCare region
               car(0, 10, 1.0, x=-20.0, kind="Van"), car(0, 11, 1.0, x=20.0)]  # a van; a false car
    r = scored(tmp_path, gt, results, 1)["per_class"]["car"]["0.7"]
    assert (r["TP"], r["FP"], r["FN"]) == (1, 1, 0)


def test_a_match_needs_the_3d_iou_threshold(tmp_path):
    # 1 m along a 4 m length: IoU 3/5 in the footprint and in volume
    r = scored(tmp_path, [car(0, 1)], [car(0, 7, 1.0, x=1.0)], 1)["per_class"]["car"]
    assert (r["0.5"]["TP"], r["0.5"]["FP"], r["0.7"]["TP"], r["0.7"]["FP"], r["0.7"]["FN"]) == (1, 0, 0, 1, 1)
    assert r["0.5"]["MOTP"] == pytest.approx(60.0, abs=1e-3)


def test_results_without_3d_boxes_are_refused_naming_the_line(tmp_path):
    flat = TrackingLabel(0, 7, "Car", 0.0, 0, 0.0, BOX, (-1.0, -1.0, -1.0), (-1000.0, -1000.0, -1000.0), -10.0, 1.0)
    with pytest.raises(Exception, match=r"s\.txt.*2.*without a 3D box"):
        scored(tmp_path, [car(0, 1)], [car(0, 6, 1.0), flat], 1)


def _walk(g, ign):
    """IDS and FRAG of one trajectory, appearance by appearance (the reference for `_Sequence.switches`)."""
    ids = frag = 0
    last = g[0]
    for f in range(1, len(g)):
        if ign[f]:
            last = -1
            continue
        if last != g[f] and last != -1 and g[f] != -1 and g[f - 1] != -1:
            ids += 1
        if f < len(g) - 1 and g[f - 1] != g[f] and last != -1 and g[f] != -1 and g[f + 1] != -1:
            frag += 1
        if g[f] != -1:
            last = g[f]
    if len(g) > 1 and g[-2] != g[-1] and last != -1 and g[-1] != -1 and not ign[-1]:
        frag += 1
    return ids, frag


def test_switches_equal_a_walk_along_each_trajectory():
    rng = np.random.default_rng(0)
    for _ in range(50):
        frames = []
        for t in range(30):
            present = np.flatnonzero(rng.random(4) < 0.7)
            frames.append(Frame3d(gt_ids=present, gt_ignored=rng.random(len(present)) < 0.15, tr_ids=np.zeros(0, int),
                                  tr_scores=np.zeros(0), tr_ignorable=np.zeros(0, bool), iou=np.zeros((len(present), 0))))
        matches = [np.where(rng.random(len(f.gt_ids)) < 0.3, -1, rng.integers(0, 3, len(f.gt_ids))) for f in frames]
        seq = _Sequence(frames, 0.5)
        expected = np.zeros(2, int)
        for obj in range(4):
            g = [int(m[f.gt_ids == obj][0]) for f, m in zip(frames, matches) if obj in f.gt_ids]
            ign = [bool(f.gt_ignored[f.gt_ids == obj][0]) for f in frames if obj in f.gt_ids]
            if g:
                expected += _walk(g, ign)
        assert seq.switches(np.concatenate(matches)) == tuple(expected)


def test_recall_thresholds_step_by_a_fortieth():
    thresholds, recalls = recall_thresholds(np.linspace(1, 0, 80), 80)
    assert len(thresholds) == 40 and recalls[0] == pytest.approx(1 / 40) and recalls[-1] == pytest.approx(1.0)
    assert thresholds == sorted(thresholds, reverse=True)
    assert recall_thresholds(np.ones(1), 120) == ([], [])
    # the last match always takes the next recall step, here 1/40 for a recall of 2/120
    assert recall_thresholds(np.ones(2), 120) == ([1.0], [1 / 40])


def test_track_means_drift_as_in_ab3dmots_script_and_not_by_definition():
    """AB3DMOT's script re-averages its averaged scores at every threshold: six copies of this track's mean
    0.41333333333333333 sum (in order) to a total whose sixth is 0.4133333333333333, so at the threshold equal
    to its own mean the script drops the track, which the definition keeps."""
    scores = [0.44, 0.6, 0.38, 0.58, 0.29, 0.19]
    frames = [Frame3d(gt_ids=np.array([1]), gt_ignored=np.array([False]), tr_ids=np.array([5]), tr_scores=np.array([v]),
                      tr_ignorable=np.array([False]), iou=np.array([[0.9]])) for v in scores]
    seq = _Sequence(frames, 0.5)
    m0 = sum(scores) / 6
    m1 = sum([m0] * 6) / 6
    assert seq.track_means(0)[0] == m0 and seq.track_means(1)[0] == m1 < m0
    def matched(quirks):
        seq.reset()
        seq.score(1, m0, quirks)
        return int(seq.counts[:, 0].sum())

    assert (matched(False), matched(True)) == (6, 0)
    assert clear_3d({"s": frames}, 0.5, quirks=False)["TP"] == 6


def test_eval_command_scores_3d_boxes(tmp_path, capsys):
    scored(tmp_path, [car(t, 1) for t in range(3)], [car(t, 7, 2.0) for t in range(3)], 3)
    out = tmp_path / "m.json"
    args = ["eval", "--boxes", "--3d", "--gt", str(tmp_path), "--results", str(tmp_path / "res"), "--seqmap", str(tmp_path / "map.seqmap")]
    assert main([*args, "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "sAMOTA" in printed and "HOTA" in printed
    data = json.loads(out.read_text())
    assert data["3d"]["per_class"]["car"]["0.7"]["MOTA"] == pytest.approx(100.0) and "s" in data["3d"]["per_sequence"]["car"]["0.5"]
    assert main(["eval", "--3d", "--gt", str(tmp_path), "--results", str(tmp_path / "res")]) == 2
    assert "--3d scores 3D boxes: give --boxes" in capsys.readouterr().err
