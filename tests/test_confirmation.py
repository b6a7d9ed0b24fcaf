"""The output policy: which tracks are reported, offline on the whole track, online with its delay."""

import dataclasses
import json

import numpy as np
import pytest

from motsfusion_jax.host.errors import FormatError
from motsfusion_jax.tracking import ConfirmationConfig, TrackEvidence, load_config, reported
from motsfusion_jax.tracking.config import NO_GAP_LIMIT, PerClass
from motsfusion_jax.tracking.confirmation import track_evidence
from motsfusion_jax.tracking.records import FILL_FEATURES, FillEntry, RecoveredTracklet, Tracklet

CAR, PED = 1, 2
OFF = ConfirmationConfig(min_detections=1, min_mean_score=0.0, min_detections_to_fill=1, max_fill_gap=NO_GAP_LIMIT, fill_model=(),
                         min_detection_score=0.0, min_mask_area=0, entry_model=(), online_min_detections=None, online_min_mean_score=None)


def policy(**thresholds) -> ConfirmationConfig:
    """The policy off, but for ``thresholds`` (``car_NAME=value``: the per-class setting NAME of one class)."""
    config = OFF
    for key, value in thresholds.items():
        cls, _, name = key.partition("_")
        config = dataclasses.replace(config, **{name: getattr(config, name).replace(cls, value)})
    return config


def _evidence():
    return {
        1: TrackEvidence(CAR, np.array([0, 1, 2, 3, 4]), np.full(5, 0.95)),  # a real car
        2: TrackEvidence(CAR, np.array([7]), np.array([0.99])),  # a one-frame blob
        3: TrackEvidence(CAR, np.array([2, 3, 4, 5]), np.array([0.5, 0.6, 0.5, 0.6])),  # long but weakly scored
        4: TrackEvidence(PED, np.array([3, 4]), np.array([0.97, 0.97])),
    }


def _entries(evidence):
    frames = np.concatenate([ev.frames for ev in evidence.values()])
    ids = np.concatenate([np.full(ev.detections, tid) for tid, ev in evidence.items()])
    return frames, ids


def test_policy_off_reports_everything():
    frames, ids = _entries(_evidence())
    assert reported(frames, ids, _evidence(), policy()).all()
    assert reported(frames, ids, _evidence(), policy(), online=True).all()


def test_offline_policy_judges_whole_tracks_per_class():
    evidence = _evidence()
    frames, ids = _entries(evidence)
    config = policy(car_min_detections=3, car_min_mean_score=0.7)
    keep = reported(frames, ids, evidence, config)
    assert set(ids[keep]) == {1, 4}  # the blob is too short, track 3 too weakly scored; pedestrians untouched
    assert keep[ids == 1].all()  # a reported track is reported whole
    keep = reported(frames, ids, evidence, policy(car_min_detections=3, pedestrian_min_detections=3))
    assert set(ids[keep]) == {1, 3}



def test_a_confirmed_track_leaves_out_its_doubtful_detections_but_not_its_fills():
    evidence = {1: TrackEvidence(CAR, np.array([0, 1, 2, 3, 4]), np.array([0.99, 0.6, 0.99, 0.95, 0.7])),
                2: TrackEvidence(PED, np.array([0, 1]), np.array([0.6, 0.6]))}
    frames = np.array([0, 1, 2, 3, 4, 5, 0, 1])  # frame 5 of track 1 is a fill
    ids = np.array([1, 1, 1, 1, 1, 1, 2, 2])
    fill = frames == 5
    config = policy(car_min_detection_score=0.9)
    keep = reported(frames, ids, evidence, config, recovered=fill)
    assert keep.tolist() == [True, False, True, True, False, True, True, True]  # the track stays confirmed
    online = reported(frames, ids, evidence, config, online=True, recovered=fill)
    assert online.tolist() == keep.tolist()
    assert reported(frames, ids, evidence, policy(car_min_detection_score=0.9, pedestrian_min_detection_score=0.7),
                    recovered=fill)[ids == 2].tolist() == [False, False]


def test_no_mask_smaller_than_the_minimum_area_is_reported_detected_or_filled():
    evidence = {1: TrackEvidence(CAR, np.array([0, 1, 2]), np.full(3, 0.99)), 2: TrackEvidence(PED, np.array([0, 1]), np.full(2, 0.9))}
    frames, ids = np.array([0, 1, 2, 3, 0, 1]), np.array([1, 1, 1, 1, 2, 2])
    areas = np.array([500.0, 120.0, np.nan, 80.0, 90.0, 600.0])  # frame 2 of the car is a box without a mask
    fill = frames == 3
    config = policy(car_min_mask_area=100)
    for online in (False, True):
        keep = reported(frames, ids, evidence, config, online=online, recovered=fill, areas=areas)
        assert keep.tolist() == [True, True, True, False, True, True]  # the car's fill is too small; pedestrians untouched
    assert reported(frames, ids, evidence, policy(car_min_mask_area=100, pedestrian_min_mask_area=100), areas=areas,
                    recovered=fill)[ids == 2].tolist() == [False, True]
    with pytest.raises(ValueError, match="mask areas"):
        reported(frames, ids, evidence, config, recovered=fill)
    with pytest.raises(ValueError, match="min_mask_area's car must be at least 0"):
        policy(car_min_mask_area=-1)


def test_an_entry_model_judges_each_detected_entry_with_a_mask():
    """The entry model's inputs are what `reported` judges (`entry_rows`): here a model that reads only the share
    of its detection's mask an entry kept drops the one that lost most of it; a box without a mask, a fill and
    the other class are not judged; online, the track's far end is its last detection known by then."""
    from motsfusion_jax.tracking.confirmation import ENTRY_INPUTS, entry_rows

    evidence = {1: TrackEvidence(CAR, np.arange(10), np.full(10, 0.95), np.full(10, 1000.0)),
                2: TrackEvidence(PED, np.array([0, 1]), np.full(2, 0.9), np.full(2, 500.0))}
    frames, ids = np.array([*range(11), 0, 1]), np.array([1] * 11 + [2, 2])
    areas = np.array([1000.0] * 11 + [100.0, 100.0])
    areas[4], areas[6], areas[10] = 400.0, np.nan, 50.0  # frame 4 lost 60 % of its mask, 6 is a box, 10 a fill
    fill = frames == 10
    fill[11:] = False
    config = policy(car_entry_model=(-2.0, 0.0, 0.0, 4.0, 0.0, 0.0, 0.0))
    for online in (False, True):
        keep = reported(frames, ids, evidence, config, online=online, recovered=fill, areas=areas)
        assert keep.tolist() == [t != 4 for t in range(11)] + [True, True]
    rows = entry_rows(frames[:10], ids[:10], evidence, config, areas[:10])
    assert rows.shape == (10, len(ENTRY_INPUTS))
    assert rows[4, 2] == pytest.approx(0.4) and rows[6, 2] == 1.0 and rows[0, 1] == pytest.approx(np.log(1000) / 3)
    assert rows[:, 5] == pytest.approx(np.log1p(np.minimum(np.arange(10), 9 - np.arange(10))) / 2)
    online = entry_rows(frames[:10], ids[:10], evidence, policy(car_min_detections=3), areas[:10], online=True)  # delay 2
    assert online[:, 5] == pytest.approx(np.log1p(np.minimum(np.arange(10), np.minimum(np.arange(10) + 2, 9) - np.arange(10))) / 2)
    # under a model, which weighs a detected mask's size itself, the mask floor holds for fills only
    evidence[1].areas[2] = areas[2] = 300.0  # a small mask, kept whole
    floored = dataclasses.replace(config, min_mask_area=PerClass(600, 0))
    keep = reported(frames, ids, evidence, floored, recovered=fill, areas=areas)
    assert keep.tolist() == [t not in (4, 10) for t in range(11)] + [True, True]
    with pytest.raises(ValueError, match="entry model needs the entries' mask areas"):
        reported(frames, ids, evidence, config)
    with pytest.raises(ValueError, match="entry_model's car must hold 7 weights"):
        policy(car_entry_model=(1.0, 2.0))


def test_evidence_keeps_each_detections_mask_pixels():
    from motsfusion_jax.host.rle import pixels_to_rle

    real = Tracklet(1, CAR, frames=[3, 4], scores=[0.8, 0.6], masks=[pixels_to_rle(np.arange(n), 4, 4) for n in (1, 2)])
    ev = track_evidence([real], {1: 7})[7]
    assert ev.areas_at(np.array([3, 4, 5])) == pytest.approx([1.0, 2.0, np.nan], nan_ok=True)
    boxes = track_evidence([Tracklet(2, CAR, frames=[3], scores=[0.8])], {2: 8})[8]  # no masks: unknown
    assert np.isnan(boxes.areas_at(np.array([3]))).all()


def test_online_policy_waits_its_delay_and_never_looks_further():
    evidence = {1: TrackEvidence(CAR, np.array([5, 6, 7, 8, 20]), np.full(5, 0.9)),
                2: TrackEvidence(CAR, np.array([10, 12, 14]), np.full(3, 0.9))}
    config = policy(car_min_detections=3)
    assert config.online_delay(CAR) == 2
    frames = np.array([5, 6, 7, 8, 20, 10, 12, 14])
    ids = np.array([1, 1, 1, 1, 1, 2, 2, 2])
    keep = reported(frames, ids, evidence, config, online=True)
    # consecutive detections: reported from the first frame once frame 7 has been seen
    assert keep[:5].all()
    # detections every other frame: at frame 10 + 2 only two are known; frame 12 + 2 confirms it
    assert keep[5:].tolist() == [False, True, True]
    # the same entries judged offline: the whole track counts
    assert reported(frames, ids, evidence, config).all()


def test_online_mean_score_counts_only_known_detections():
    ev = TrackEvidence(CAR, np.array([0, 1, 2, 3]), np.array([0.9, 0.9, 0.1, 0.1]))
    n, mean = ev.known_at(np.array([-1, 0, 1, 3]))
    assert n.tolist() == [0, 1, 2, 4]
    np.testing.assert_allclose(mean, [0.0, 0.9, 0.9, 0.5])


def test_the_online_mode_judges_by_its_own_thresholds_at_its_own_delay(tmp_path):
    # a track whose first detections score lower than its later ones, with a miss at frame 2
    ev = {1: TrackEvidence(CAR, np.array([0, 1, 3, 4, 5, 6, 7, 8]), np.array([0.7, 0.75, 0.8, 0.95, 0.95, 0.95, 0.95, 0.95]))}
    frames, ids = ev[1].frames, np.ones(8, int)
    offline = policy(car_min_detections=4, car_min_mean_score=0.85)
    assert offline.online_delay(CAR) == 3 and offline.thresholds(CAR, online=True) == (4, 0.85)
    # judged at t + 3 on the detections known then: frames 0 and 1 never reach a mean of 0.85 in time
    assert reported(frames, ids, ev, offline, online=True).tolist() == [False, False] + [True] * 6
    own = dataclasses.replace(offline, online_min_detections=PerClass(3, None), online_min_mean_score={"car": 0.74},
                              online_extra_delay={"car": 1})
    assert own.online_delay(CAR) == 3 and own.online_delay(2) == offline.online_delay(2)  # pedestrians: the offline ones
    # three of the detections up to t + 3 with a mean of 0.74 or more: every frame
    assert reported(frames, ids, ev, own, online=True).all()
    assert reported(frames, ids, ev, own).tolist() == reported(frames, ids, ev, offline).tolist()  # offline: unchanged
    with pytest.raises(ValueError, match="online_min_detections's car must be a whole number, at least 1"):
        dataclasses.replace(own, online_min_detections={"car": 0})
    with pytest.raises(ValueError, match="online_extra_delay's pedestrian must be a whole number"):
        dataclasses.replace(own, online_extra_delay={"pedestrian": -2})
    # in Python as in TOML, "offline" is the offline threshold (None)
    assert dataclasses.replace(own, online_min_mean_score={"car": "offline"}).thresholds(CAR, online=True) == (3, 0.85)
    with pytest.raises(ValueError, match="online_min_mean_score's car must be a number"):
        dataclasses.replace(own, online_min_mean_score={"car": "later"})
    # unset stays unset through a configuration file: `config --print` writes what reads back the same

    path = tmp_path / "online.toml"
    path.write_text("[confirmation]\nonline_min_detections = {car = 6}\nonline_min_mean_score = 0.85\nonline_extra_delay = {car = 4}\n")
    loaded = load_config(path)
    config = loaded.confirmation
    assert (config.online_min_detections, config.online_min_mean_score) == (PerClass(6, None), PerClass(0.85, 0.85))
    assert config.online_extra_delay == PerClass(4, 0) and config.online_delay(CAR) == 9
    path.write_text(loaded.toml())
    assert load_config(path) == loaded and 'online_min_detections = {car = 6, pedestrian = "offline"}' in path.read_text()
    path.write_text("[confirmation]\nonline_min_detections = {car = 6.5}\n")
    with pytest.raises(FormatError, match="online_min_detections's car must be a whole number"):
        load_config(path)
    # "offline" is the offline threshold (None), in a file and in what config --print writes
    path.write_text('[confirmation]\nonline_min_mean_score = {car = "offline"}\n')
    loaded = load_config(path)
    assert loaded.confirmation.thresholds(CAR, online=True) == (3, 0.9)
    path.write_text(loaded.toml())
    assert load_config(path) == loaded and 'online_min_mean_score = {car = "offline", pedestrian = "offline"}' in path.read_text()
    path.write_text('[confirmation]\nonline_min_mean_score = "later"\n')
    with pytest.raises(FormatError, match='online_min_mean_score must be a number or "offline", got \'later\''):
        load_config(path)


def test_fills_need_the_stricter_evidence():
    """A track detected at 0-3 and 10-11, filled at 4-9 (between) and 12-14 (after)."""
    ev = {1: TrackEvidence(CAR, np.array([0, 1, 2, 3, 10, 11]), np.full(6, 0.9))}
    frames = np.arange(15)
    ids = np.ones(15, int)
    filled = ~np.isin(frames, ev[1].frames)
    assert reported(frames, ids, ev, policy(), recovered=filled).all()
    keep = reported(frames, ids, ev, policy(car_max_fill_gap=2), recovered=filled)
    # nearest detection at most 2 frames away: 4, 5 (after 3), 8, 9 (before 10), 12, 13 (after 11)
    assert frames[keep & filled].tolist() == [4, 5, 8, 9, 12, 13] and keep[~filled].all()
    keep = reported(frames, ids, ev, policy(car_max_fill_gap=2), online=True, recovered=filled)
    assert frames[keep & filled].tolist() == [4, 5, 12, 13]  # online: only the detections so far count
    keep = reported(frames, ids, ev, policy(car_min_detections_to_fill=7), recovered=filled)
    assert keep.tolist() == (~filled).tolist()  # six detections: no fill, every detection
    # the pipeline hands its fills over: a track stays, its fills go
    from motsfusion_jax.host.sequence import TrackRecord, Tracks
    from motsfusion_jax.tracking import confirmed_tracks

    records = tuple(TrackRecord(int(f), 1, CAR, 0.9, (0, 0, 1, 1), "", (375, 1242)) for f in frames)
    kept = confirmed_tracks(Tracks("s", 15, records), ev, policy(car_min_detections_to_fill=7),
                            recovered={(int(f), 1) for f in frames[filled]})
    assert [r.frame for r in kept.records] == [0, 1, 2, 3, 10, 11]


def test_the_fill_model_is_a_logistic_regression_fitted_by_newton():
    """`fit_fill_model` recovers the weights of data drawn from a known logistic model, and
    `fill_confidence` is that model's probability (1 without a model)."""
    from motsfusion_jax.tracking.confirmation import FILL_INPUTS, fill_confidence, fit_fill_model

    rng = np.random.default_rng(0)
    x = rng.normal(size=(20000, len(FILL_INPUTS)))
    true = np.concatenate([[0.5], np.linspace(-2, 2, len(FILL_INPUTS))])
    y = rng.random(len(x)) < fill_confidence(tuple(true), x)
    model = fit_fill_model(x, y, ridge=1e-3)
    np.testing.assert_allclose(model, true, atol=0.1)
    assert (fill_confidence((), x) == 1).all()
    with pytest.raises(ValueError, match="fill_model's car must hold 10 weights"):
        ConfirmationConfig(fill_model={"car": (1.0, 2.0)})


def test_a_confident_fill_is_kept_and_an_unconfident_one_is_not():
    """One track filled twice: a frame after its last detection, predicted tightly, well seen and agreeing boxes;
    and far from it (long gap, wide covariance, mostly occluded, boxes disagreeing).  The shipped car model
    keeps the first (confidence over 0.5) and drops the second; without a model both stay."""
    from motsfusion_jax.tracking.confirmation import FILL_FEATURES, fill_confidence, fill_inputs

    config = ConfirmationConfig()
    assert len(config.fill_model.car) == 10 and config.fill_model[CAR] == config.fill_model.car
    ev = {1: TrackEvidence(CAR, np.arange(30), np.full(30, 0.97))}
    confident = dict(gap=1, reach=1.0, sigma=0.4, moving=1.0, visible=0.7, check=0.2, agreement=0.8)
    unsure = dict(gap=18, reach=15.0, sigma=5.0, moving=0.0, visible=0.1, check=0.9, agreement=0.05)
    features = np.array([[x[k] for k in FILL_FEATURES] for x in (confident, unsure)])
    p = fill_confidence(config.fill_model.car, fill_inputs(features, np.full(2, 0.97), np.full(2, 30)))
    assert p[0] > 0.5 > p[1]
    frames, ids = np.array([30, 47]), np.ones(2, int)
    areas = np.full(2, 1000.0)  # above the default minimum mask area
    keep = reported(frames, ids, ev, dataclasses.replace(config, max_fill_gap=NO_GAP_LIMIT), recovered=np.ones(2, bool),
                    features=features, areas=areas)
    assert keep.tolist() == [True, False]
    off = dataclasses.replace(config, fill_model=config.fill_model.replace(CAR, ()), max_fill_gap=NO_GAP_LIMIT)
    assert reported(frames, ids, ev, off, recovered=np.ones(2, bool), features=features, areas=areas).all()
    with pytest.raises(ValueError, match="needs the fills' features"):
        reported(frames, ids, ev, config, recovered=np.ones(2, bool), areas=areas)


def test_evidence_ignores_recovered_entries():
    real = Tracklet(1, CAR, frames=[3, 4], scores=[0.8, 0.6])
    later = Tracklet(2, CAR, frames=[8], scores=[1.0])
    filled = RecoveredTracklet.of(3, CAR, [FillEntry(f, (0, 0, 1, 1), None, np.zeros(3), np.zeros(len(FILL_FEATURES))) for f in (5, 6, 7)])
    ev = track_evidence([later, real, filled], {1: 7, 2: 7, 3: 7})[7]
    assert ev.frames.tolist() == [3, 4, 8] and ev.detections == 3
    assert ev.mean_score == pytest.approx(0.8)


def test_config_reads_a_fill_model_as_a_list(tmp_path):
    path = tmp_path / "model.toml"
    path.write_text("[confirmation]\nfill_model = {car = [1, 0, 0, 0, 0, 0, 0, 0, 0, -1.5]}\n")
    config = load_config(path).confirmation
    assert config.fill_model.car == (1.0,) + (0.0,) * 8 + (-1.5,) and config.fill_model.pedestrian == ConfirmationConfig().fill_model.pedestrian
    path.write_text("[confirmation]\nfill_model = {car = 0.5}\n")
    with pytest.raises(FormatError, match=r"fill_model.car must be a list of numbers"):
        load_config(path)
    path.write_text("[confirmation]\nfill_model = {car = [1, 2]}\n")
    with pytest.raises(FormatError, match=r"fill_model's car must hold 10 weights"):
        load_config(path)
    path.write_text("[confirmation]\nfill_model = {truck = []}\n")
    with pytest.raises(FormatError, match=r"fill_model has values for car and pedestrian only, got truck"):
        load_config(path)
    path.write_text("[confirmation]\ncar_fill_model = []\n")
    with pytest.raises(FormatError, match=r"has no setting 'car_fill_model': per-class settings are tables, fill_model = \{car = \.\.\.\}"):
        load_config(path)


def test_the_printed_defaults_read_back_as_the_defaults(tmp_path):
    """`defaults_toml` writes the fill models as TOML lists that `load_config` reads back unchanged."""
    from motsfusion_jax.tracking.config import defaults_toml

    path = tmp_path / "defaults.toml"
    path.write_text(defaults_toml())
    assert load_config(path) == load_config(None)


def test_config_rejects_a_policy_without_detections(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[confirmation]\nmin_detections = {car = 0}\n")
    with pytest.raises(FormatError, match=r"bad.toml.*\[confirmation\] min_detections's car must be at least 1"):
        load_config(path)
    path.write_text("[confirmation]\nmin_mean_score = {pedestrian = 0.5}\n")
    assert load_config(path).confirmation.min_mean_score == PerClass(ConfirmationConfig().min_mean_score.car, 0.5)
    path.write_text("[confirmation]\nmin_mean_score = 0.25\n")  # one value: both classes
    assert load_config(path).confirmation.min_mean_score == PerClass(0.25, 0.25)


@pytest.mark.slow
def test_track_reports_only_confirmed_tracks_and_tuning_scores_them_as_track_would(tmp_path, load_experiment):
    """End to end on a short street: the policy drops tracks from the result file, details name them,
    and the tuning experiment's score of that policy (applied to the unconfirmed result) is the score
    of the result `track` writes with it."""
    from motsfusion_jax.evaluation import evaluate_mots
    from motsfusion_jax.evaluation.mots import combined
    from motsfusion_jax.front.cli import main
    from motsfusion_jax.scenes import SensorConfig, synth_street, write_sequence

    write_sequence(synth_street(seed=0, num_frames=24), SensorConfig(), tmp_path / "data", progress=False)
    strict = tmp_path / "strict.toml"
    strict.write_text("[confirmation]\nmin_detections = 6\nmin_mean_score = {car = 0.8, pedestrian = 0.8}\nmin_mask_area = 100\n"
                      "entry_model = []\n")
    off = tmp_path / "off.toml"
    off.write_text("[confirmation]\nmin_detections = 1\nmin_mean_score = 0.0\nmax_fill_gap = 1000000\nmin_detection_score = 0.0\n"
                   "min_mask_area = 0\nentry_model = []\n")
    judged = tmp_path / "judged.toml"  # an entry model that drops small masks and those that lost pixels to others
    judged.write_text("[confirmation]\nmin_detections = 6\nmin_mean_score = {car = 0.8, pedestrian = 0.8}\nmin_mask_area = 0\n"
                      "entry_model = [-7.0, 0.0, 3.0, 2.5, 0.0, 0.0, 0.3]\nmin_entry_confidence = 0.5\n")
    runs = {"off": tmp_path / "off" / "nofill", "strict": tmp_path / "strict", "judged": tmp_path / "judged"}
    for name, extra in (("off", ["--config", str(off)]), ("strict", ["--config", str(strict)]), ("judged", ["--config", str(judged)])):
        assert main(["track", "--seq-root", str(tmp_path / "data"), "--out", str(runs[name]), "--mode", "nofill", *extra]) == 0
    ids = {name: {int(line.split()[1]) for line in (out / "synth.txt").read_text().splitlines()} for name, out in runs.items()}
    details = json.loads((runs["strict"] / "details" / "synth.json").read_text())["tracks"]
    kept = {int(t) for t, d in details.items() if d["reported"]}
    assert ids["strict"] == kept and kept < ids["off"]
    for t, d in details.items():
        confirmed = len(d["frames"]) >= 6 and np.mean(d["scores"]) >= 0.8
        assert d["reported"] == confirmed, t

    tune = load_experiment("tune")
    off, six = tune.unfilled((1, 0.0)), tune.area_settings(tune.unfilled((6, 0.8)))[tune.MIN_MASK_AREA.index(100)]
    model = tune.entry_settings(tune.unfilled((6, 0.8)), (-7.0, 0.0, 3.0, 2.5, 0.0, 0.0, 0.3))[tune.ENTRY_CONFIDENCES.index(0.5) + 1]
    wanted = {("nofill", cls): [off, six, model, tune.unfilled((6, 0.8))] for cls in ("car", "pedestrian")}
    _, raw = tune._score_sequence(str(tmp_path / "data"), str(tmp_path / "off"), "synth", wanted)
    scores = {name: evaluate_mots(tmp_path / "data", out)["per_class"] for name, out in runs.items()}
    for cls in ("car", "pedestrian"):
        assert combined({"synth": raw[("nofill", cls, six)]}) == scores["strict"][cls]
        assert combined({"synth": raw[("nofill", cls, off)]}) == scores["off"][cls]
        assert combined({"synth": raw[("nofill", cls, model)]}) == scores["judged"][cls]
    assert scores["strict"]["car"]["FP"] < scores["off"]["car"]["FP"]
    # the model judged entries one by one: some dropped from the tracks the same thresholds report in full
    entries = lambda setting: sum(combined({"synth": raw[("nofill", cls, setting)]})[k] for cls in ("car", "pedestrian") for k in ("TP", "FP"))
    assert 0 < entries(model) < entries(tune.unfilled((6, 0.8)))


def test_folds_hold_each_training_sequence_out_exactly_once(monkeypatch, load_experiment):
    common = load_experiment("common")
    flat = [s for fold in common.FOLDS for s in fold]
    assert sorted(flat) == sorted(common.TRAINING) and len(flat) == len(set(flat)) == 12
    # a held-out score uses, for each sequence, the setting picked without that sequence's fold
    import motsfusion_jax.evaluation.mots as mots

    monkeypatch.setattr(mots, "combined", lambda per_sequence: dict(per_sequence))
    per_sequence = {s: {k: (s, k) for k in range(4)} for s in common.TRAINING}
    pooled = common.held_out(per_sequence, [0, 1, 2, 3], lambda k: k)
    assert all(pooled[s] == (s, k) for k, fold in enumerate(common.FOLDS) for s in fold)


def _assert_same_setting(shipped: list, chosen: list, cls: str) -> None:
    """A shipped policy setting against tune.json's: thresholds exactly, a fitted fill model to 1e-5 (its
    Newton iterations differ in the last digits from run to run)."""
    assert len(shipped) == len(chosen), cls
    for value, pick in zip(shipped, chosen):
        if isinstance(value, tuple):
            assert list(value) == pytest.approx(pick, rel=1e-5, abs=1e-6), cls
        else:
            assert value == pick, cls


def test_defaults_are_the_cross_validated_choice():
    """The shipped policy is what experiments/tune.py chose on all twelve training sequences (simulated detections)."""
    from pathlib import Path

    chosen = json.loads((Path(__file__).resolve().parents[1] / "experiments" / "results" / "tune.json").read_text())
    config = ConfirmationConfig()
    for cls, picks in chosen["simulated"]["chosen"].items():
        fields = chosen["setting"]
        _assert_same_setting([getattr(getattr(config, name), cls) for name in fields], picks["shipped"], cls)


def test_the_shipped_pointrcnn_policy_is_tunes_choice_for_pointrcnn():
    """configs/pointrcnn.toml holds what experiments/tune.py chose on all twelve sequences for PointRCNN: under
    [boxes.confirmation] for the evidence it is tracked from by default (its boxes), under [confirmation] for depth."""
    from pathlib import Path

    from motsfusion_jax.tracking import load_config

    root = Path(__file__).resolve().parents[1]
    configs = load_config(root / "configs" / "pointrcnn.toml")
    for results, config in (("tune.json", configs.for_evidence("boxes").confirmation), ("tune_depth.json", configs.confirmation)):
        chosen = json.loads((root / "experiments" / "results" / results).read_text())
        assert config.score_average == "mean"  # what tune.py scores its settings with
        for cls, picks in chosen["pointrcnn"]["chosen"].items():
            _assert_same_setting([getattr(getattr(config, name), cls) for name in chosen["setting"]], picks["shipped"], cls)
