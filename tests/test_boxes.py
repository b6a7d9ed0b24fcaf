"""Box evidence: tracking a folder of 3D detections alone (calibration, poses, PointRCNN files), whose answer is known.

The camera drives forward at 0.5 m per frame.  Car 1 drives ahead in the right
lane at 1.2 m per frame and is not detected in frames 8-11 (an occlusion, say);
car 2 is parked on the left; pedestrian 3 crosses the road.  Stage 1 must split
car 1 at its gap, merging must join the pieces, and recovery must put boxes in
the gap where car 1 was.
"""

import math
import re

import numpy as np
import pytest

from motsfusion_jax.core.box_model import RangeBoxNoise, box_measurements, heading_to_rotation_y
from motsfusion_jax.front.cli import main
from motsfusion_jax.host.errors import FormatError
from motsfusion_jax.host.formats.kitti import (
    PointRcnnDetection,
    TrackingLabel,
    read_pointrcnn,
    read_tracking_labels,
    write_calibration,
    write_pointrcnn,
    write_poses,
    write_tracking_labels,
)
from motsfusion_jax.host.sequence import Sequence, evidence_for
from motsfusion_jax.host.validate import validate
from motsfusion_jax.scenes.synth import SYNTH_CALIB
from motsfusion_jax.tracking import load_config, track_sequence

FRAMES = 24
GAP = range(8, 12)  # frames car 1 is not detected
CAR, PEDESTRIAN = (1.5, 1.6, 3.9), (1.75, 0.6, 0.8)


def _objects(t: int) -> list[tuple]:
    """(track id, KITTI type, dims, bottom centre in the world (camera 0's frame), rotation_y) at frame t."""
    return [(1, "Car", CAR, (2.0, 1.65, 12.0 + 1.2 * t), -math.pi / 2),
            (2, "Car", CAR, (-3.5, 1.65, 20.0), -math.pi / 2),
            (3, "Pedestrian", PEDESTRIAN, (-4.0 + 0.25 * t, 1.65, 16.0), 0.0)]


def _poses() -> np.ndarray:
    poses = np.tile(np.eye(4), (FRAMES, 1, 1))
    poses[:, 2, 3] = 0.5 * np.arange(FRAMES)
    return poses


def _project(P: np.ndarray, dims, bottom, ry) -> tuple[float, float, float, float]:
    h, w, l = dims
    x = np.array([l, l, -l, -l, l, l, -l, -l]) / 2
    z = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
    y = np.array([0, 0, 0, 0, -h, -h, -h, -h], float)
    R = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    corners = (R @ np.stack([x, y, z])).T + np.asarray(bottom)
    uvw = np.c_[corners, np.ones(8)] @ P.T
    uv = uvw[:, :2] / uvw[:, 2:]
    return (float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max()))


def write_box_folder(root, name: str = "road", noise: float = 0.0, seed: int = 0) -> None:
    """The scene as a box-only sequence folder: calib/, poses/, detections/pointrcnn/{Car,Pedestrian}/, label_02/."""
    rng = np.random.default_rng(seed)
    poses = _poses()
    write_calibration(root / "calib" / f"{name}.txt", SYNTH_CALIB)
    write_poses(root / "poses" / f"{name}.txt", poses)
    dets = {"Car": [], "Pedestrian": []}
    labels = []
    for t in range(FRAMES):
        for tid, kind, dims, world, ry in _objects(t):
            bottom = np.asarray(world) - poses[t, :3, 3]  # the camera only translates
            box = _project(SYNTH_CALIB.P2, dims, bottom, ry)
            alpha = ry - math.atan2(bottom[0], bottom[2])
            labels.append(TrackingLabel(t, tid, kind, 0.0, 0, alpha, box, dims, tuple(bottom), ry))
            if tid == 1 and t in GAP:
                continue
            measured = bottom + rng.normal(0, noise, 3) * [1, 0, 1]
            dets[kind].append(PointRcnnDetection(t, 2 if kind == "Car" else 1, box, 8.0, dims, tuple(measured), ry, alpha))
    for kind, found in dets.items():
        write_pointrcnn(root / "detections" / "pointrcnn" / kind / f"{name}.txt", found)
    write_tracking_labels(root / "label_02" / f"{name}.txt", labels)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("boxes")
    write_box_folder(root)
    return root


POLICY_OFF = {"min_detections": 1, "min_mean_score": 0.0, "min_detection_score": 0.0, "min_mask_area": 0, "entry_model": (),
              "online_min_detections": None, "online_min_mean_score": None}  # one value: both classes


def _configs(**sections):
    """The default stages with ``sections``' settings, and nothing of box evidence's own defaults on top."""
    from motsfusion_jax.tracking.config import BoxOverlay

    return load_config(None).replace(boxes=BoxOverlay(), **sections)


@pytest.fixture(scope="module")
def tracked(folder):
    seq = Sequence.load(folder, "road")
    return seq, track_sequence(seq, "full", _configs(confirmation=POLICY_OFF))


def test_a_folder_of_3d_detections_is_read_as_box_detections(folder):
    seq = Sequence.load(folder, "road")
    assert seq.inputs == {"boxes3d"} and evidence_for("auto", seq.inputs) == "boxes"
    dets = seq.detections(0)
    assert not dets.has_masks and len(dets) == 3 and sorted(dets.class_ids) == [1, 1, 2]
    assert np.allclose(dets.scores, 1 / (1 + np.exp(-8.0)))  # PointRCNN's logit as a probability
    # moved from KITTI's reference frame into the left colour camera's (the depth maps' and the poses' frame)
    offset = SYNTH_CALIB.reference_offset
    assert np.allclose(dets.boxes3d[0, 3:6], np.array(_objects(0)[0][3]) + offset)


def test_box_measurements_are_the_boxes_middles_and_headings_in_the_world():
    boxes = np.array([[1.5, 1.6, 3.9, 2.0, 1.65, 12.0, -math.pi / 2], [1.7, 0.6, 0.8, -1.0, 1.6, 30.0, 0.3]])
    T = np.tile(np.eye(4), (2, 1, 1))
    T[1, :3, :3] = [[math.cos(0.2), 0, math.sin(0.2)], [0, 1, 0], [-math.sin(0.2), 0, math.cos(0.2)]]
    T[1, :3, 3] = (5.0, 0.0, 7.0)
    found = box_measurements(RangeBoxNoise(), boxes, T, np.array([0, 0]))  # two cars
    middle = boxes[:, 3:6] - np.c_[np.zeros(2), boxes[:, 0] / 2, np.zeros(2)]
    expected = np.einsum("nij,nj->ni", T[:, :3, :3], middle) + T[:, :3, 3]
    assert np.allclose(found.centres, expected, atol=1e-5)
    # a car facing forward (rotation_y -pi/2) has its length along +z: heading pi/2 in the bird's-eye convention
    assert math.isclose(float(found.headings[0]), math.pi / 2, abs_tol=1e-5)
    assert np.allclose(heading_to_rotation_y(found.headings, T), boxes[:, 6], atol=1e-5)
    cov = np.asarray(found.covariances)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # the far box is less certain along its viewing ray than the near one
    ray = lambda c, p: np.asarray(p) / np.linalg.norm(p) @ c @ (np.asarray(p) / np.linalg.norm(p))
    assert ray(cov[1], T[1, :3, :3] @ middle[1]) > ray(cov[0], middle[0])


def test_box_evidence_splits_at_the_gap_merges_and_fills_it(tracked):
    seq, result = tracked
    assert result.measured_by == "boxes"
    car1 = [tr for tr in result.tracklets if tr.class_id == 1 and tr.boxes3d[0][3] > 0]
    assert [(tr.start, tr.end) for tr in car1] == [(0, GAP[0] - 1), (GAP[-1] + 1, FRAMES - 1)]
    assert result.merge.track_of[car1[1].id] == result.merge.track_of[car1[0].id]
    fills = {f: box for tr in result.recovered for f, box in zip(tr.frames, tr.boxes)
             if result.track_ids[tr.id] == result.track_ids[car1[0].id]}
    assert set(GAP) <= set(fills)
    offset = SYNTH_CALIB.reference_offset
    for f in GAP:  # the recovered box is where car 1 was (its projection, within a few pixels)
        bottom = np.asarray(_objects(f)[0][3]) - _poses()[f, :3, 3] + offset
        true = _project(SYNTH_CALIB.left_projection, CAR, bottom, -math.pi / 2)
        assert np.max(np.abs(np.subtract(fills[f], true))) < 6.0, (f, fills[f], true)
    # one track per object: the parked car and the pedestrian never split
    assert len({result.track_ids[tr.id] for tr in result.tracklets}) == 3


def test_the_box_results_carry_3d_boxes_in_kittis_frame(tracked, tmp_path):
    from motsfusion_jax.host.results import write_tracking_results

    seq, result = tracked
    write_tracking_results(tmp_path / "road.txt", result.box_tracks())
    labels = read_tracking_labels(tmp_path / "road.txt", results=True)
    detected = [l for l in labels if l.frame == 0 and l.type == "Car" and l.location[0] > 0]
    assert len(detected) == 1 and np.allclose(detected[0].location, _objects(0)[0][3], atol=1e-6)
    filled = [l for l in labels if l.frame == GAP[1] and l.type == "Car" and l.location[0] > 0]
    truth = np.asarray(_objects(GAP[1])[0][3]) - _poses()[GAP[1], :3, 3]
    assert len(filled) == 1 and np.allclose(filled[0].location, truth, atol=0.3)
    assert abs(filled[0].rotation_y + math.pi / 2) < 0.05 and np.allclose(filled[0].dimensions, CAR)


def test_online_box_tracking_decides_frame_t_from_frames_up_to_t(folder):
    seq = Sequence.load(folder, "road")
    configs = _configs(confirmation=POLICY_OFF)
    full = track_sequence(seq, "online", configs).tracks
    cut = 15
    short = Sequence(seq.name, cut, seq.image_size, seq.calib, seq.poses[:cut], seq.source)
    early = track_sequence(short, "online", configs).tracks
    key = lambda r: (r.frame, r.track_id, r.box)
    assert sorted(map(key, early.records)) == sorted(key(r) for r in full.records if r.frame < cut)


def test_track_on_a_box_folder_writes_boxes_and_says_why_no_mots_file(folder, tmp_path, capsys):
    out, boxes = tmp_path / "out", tmp_path / "boxes"
    assert main(["track", "--seq-root", str(folder), "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert "have 3D detections and no masks" in err and "--boxes-out" in err
    assert not out.exists()
    assert main(["track", "--seq-root", str(folder), "--out", str(out), "--boxes-out", str(boxes), "--workers", "1"]) == 0
    said = capsys.readouterr()
    assert "tracked from their 3D boxes (box evidence: they lack the masks" in said.err and "no MOTS file" in said.out
    assert (boxes / "road.txt").is_file() and (out / "details" / "road.json").is_file() and not (out / "road.txt").exists()
    assert main(["eval", "--gt", str(folder), "--results", str(boxes), "--boxes"]) == 0
    assert main(["track", "--seq-root", str(folder), "--out", str(out), "--boxes-out", str(boxes), "--resume"]) == 0
    assert "skipped (--resume)" in capsys.readouterr().out


@pytest.mark.parametrize("line, message", [
    ("0,2,10,20,30,40,5.0", "the 3D fields are absent"),
    ("0,2,10,20,30,40,5.0,1.5,1.6,3.9,2.0,1.6", "rotation_y, alpha); missing: z, rotation_y, alpha"),
    ("0,2,10,20,30,40,5.0,1.5,1.6,3.9,2.0,1.6,nan,-1.57,0.0", "column 13 (z) must be finite"),
    ("0,2,10,20,30,40,5.0,-1.5,1.6,3.9,2.0,1.6,12.0,-1.57,0.0", "column 8 (h, metres) must be in (0, 30]"),
    ("0,2,10,20,30,40,5.0,1.5,1.6,0.0,2.0,1.6,12.0,-1.57,0.0", "column 10 (l, metres) must be in (0, 30]"),
    ("0,2,10,20,30,40,5.0,1.5,1.6,3.9,2.0,1.6,-4.0,-1.57,0.0", "column 13 (z, metres) must be positive: the box's centre is behind the camera"),
    ("0,2,10,20,30,40,5.0,1.5,1.6,3.9,2.0,1.6,12.0,9.0,0.0", "column 14 (rotation_y, radians) must be within +-2 pi"),
    ("0,2,30,20,10,40,5.0,1.5,1.6,3.9,2.0,1.6,12.0,-1.57,0.0", "x1 <= x2"),
])
def test_implausible_3d_detections_are_refused_by_file_and_line(folder, tmp_path, capsys, line, message):
    import shutil

    root = tmp_path / "root"
    shutil.copytree(folder, root)
    path = root / "detections" / "pointrcnn" / "Car" / "road.txt"
    lines = path.read_text().splitlines()
    lines.insert(3, line)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=re.escape(message)) as err:
        read_pointrcnn(path)
    assert err.value.line == 4
    problems = [str(p) for p in validate([root]).problems]
    assert problems == [f"{path}:4: {err.value.message}"]
    out = tmp_path / "out"
    assert main(["track", "--seq-root", str(root), "--out", str(out), "--boxes-out", str(tmp_path / "b")]) == 2
    assert f"{path}:4: " in capsys.readouterr().err and not out.exists()


def test_box_settings_are_their_own_toml_tables(tmp_path):
    from motsfusion_jax.tracking.config import BOX_DEFAULTS

    path = tmp_path / "my.toml"
    path.write_text("[merging]\nthreshold = {car = 2.5}\nmax_gap = 15\n[boxes.merging]\nthreshold = {car = 9.0}\n"
                    "[fusion]\nbox_heading = {pedestrian = true}\n[boxes.confirmation]\nscore_average = 'mean'\n")
    configs = load_config(path)
    assert configs.merging.threshold.car == 2.5 and configs.fusion.box_heading.pedestrian is True
    boxed = configs.for_evidence("boxes")
    # the file's [boxes.merging] over box evidence's defaults over the file's [merging]
    assert boxed.merging.threshold.car == 9.0 and boxed.confirmation.score_average == "mean"
    assert boxed.merging.threshold.pedestrian == BOX_DEFAULTS["merging"]["threshold"].pedestrian != configs.merging.threshold.pedestrian
    assert boxed.merging.max_gap == 15 and boxed.fusion.box_heading[2] is True
    assert load_config(None).for_evidence("boxes").confirmation.min_detections == BOX_DEFAULTS["confirmation"]["min_detections"]
    for bad, message in (("[boxes.merge]\nthreshold = 1.0\n", r"unknown section \[boxes.merge\]"),
                         ("[boxes.merging]\ntreshold = 1.0\n", "has no setting 'treshold'"),
                         ("[fusion]\nbox_heading = {car = 1}\n", "box_heading.car must be true or false"),
                         ("[boxes.confirmation]\nscore_average = 'median'\n", "score_average must be one of")):
        path.write_text(bad)
        with pytest.raises(FormatError, match=message):
            load_config(path)


KITTI = __import__("pathlib").Path(__file__).resolve().parents[2] / "shared" / "kitti"
needs_kitti = pytest.mark.skipif(not (KITTI / "detections" / "pointrcnn").is_dir(), reason=f"real KITTI files not found at {KITTI}")


@needs_kitti
def test_a_pointrcnn_replay_gives_every_mask_its_3d_box(tmp_path):
    from motsfusion_jax.scenes import SensorConfig, replay_kitti, write_sequence

    write_sequence(replay_kitti(KITTI, "0012", frames=(10, 16)), SensorConfig(detections="pointrcnn"), tmp_path,
                   kitti_root=KITTI, progress=False)
    seq = Sequence.load(tmp_path, "0012")
    assert {"masks", "boxes3d", "depth", "flow"} <= seq.inputs and evidence_for("auto", seq.inputs) == "boxes"
    source = {(d.frame - 10, round(d.location[2], 4)) for cls in ("Car", "Pedestrian")
              for d in read_pointrcnn(KITTI / "detections" / "pointrcnn" / cls / "0012.txt") if 10 <= d.frame < 16}
    seen = 0
    for t in range(seq.num_frames):
        dets = seq.detections(t)
        assert dets.has_masks and np.all(np.isfinite(dets.boxes3d))
        z = dets.boxes3d[:, 5] - seq.calib.reference_offset[2]
        assert all((t, round(float(v), 4)) in source for v in z)
        seen += len(dets)
    assert seen > 0


def test_candidate_pairs_are_every_pair_within_the_gap():
    from motsfusion_jax.tracking.merging import candidate_pairs
    from motsfusion_jax.tracking.records import EndMotion, TrackletEnds, Tracklet

    rng = np.random.default_rng(3)
    tracklets, ends = [], {}
    for k in range(60):
        start = int(rng.integers(0, 80))
        tr = Tracklet(k + 1, int(rng.integers(1, 3)), frames=list(range(start, start + int(rng.integers(1, 8)))))
        tracklets.append(tr)
    tracklets.sort(key=lambda tr: (tr.start, tr.id))
    end = lambda f: EndMotion(f, np.zeros(2), 0.0, np.eye(2), None, None, 0.0, np.zeros((0, 3)))
    for tr in tracklets:
        ends[tr.id] = TrackletEnds(tr.id, tr.class_id, end(tr.start), end(tr.end))
    by_id = {tr.id: tr for tr in tracklets}
    config = load_config(None).merging
    found = [(a.tracklet_id, b.tracklet_id) for a, b in candidate_pairs(ends, by_id, config)]
    every = [(a.tracklet_id, b.tracklet_id) for a in ends.values() for b in ends.values()
             if a.class_id == b.class_id and by_id[a.tracklet_id].end < by_id[b.tracklet_id].start <= by_id[a.tracklet_id].end + config.max_gap]
    assert found == every and len(found) > 20


def test_scores_averaged_as_log_odds_and_the_online_delay():
    from motsfusion_jax.tracking import ConfirmationConfig, TrackEvidence, reported

    ev = TrackEvidence(1, np.arange(5), np.array([0.999, 0.99, 0.5, 0.9, 0.95]))
    logit = np.log(ev.scores / (1 - ev.scores))
    assert math.isclose(ev.average_score("logit"), 1 / (1 + math.exp(-logit.mean())), rel_tol=1e-12)
    assert ev.average_score("mean") == pytest.approx(ev.scores.mean())
    n, average = ev.known_at(np.array([1, 4]), "logit")
    assert list(n) == [2, 5] and average[1] == pytest.approx(ev.average_score("logit"))
    judged_offline = {"online_min_detections": None, "online_min_mean_score": None}  # the online mode by the offline thresholds
    config = ConfirmationConfig(min_detections={"car": 2}, min_mean_score={"car": 0.0}, online_extra_delay=3, **judged_offline)
    assert config.online_delay(1) == 4
    frames = np.arange(5)
    # online, frame t is judged on the detections up to t + 4: two detections are known for every frame
    short = TrackEvidence(1, np.array([3, 4]), np.array([0.9, 0.9]))
    boxes = np.full(5, np.nan)  # entries without masks: no minimum mask area applies
    assert reported(frames, np.ones(5, int), {1: short}, config, online=True, areas=boxes).tolist() == [True] * 5
    assert reported(frames, np.ones(5, int), {1: short}, ConfirmationConfig(min_detections={"car": 2}, min_mean_score={"car": 0.0},
                                                                            **judged_offline),
                    online=True, areas=boxes).tolist() == [False, False, False, True, True]
    with pytest.raises(ValueError, match="online_extra_delay"):
        ConfirmationConfig(online_extra_delay=-1)


def test_the_box_model_defaults_are_the_configurations():
    from motsfusion_jax.tracking.evidence import resolve

    default, configured = RangeBoxNoise(), resolve(load_config(None)).box
    assert np.allclose(default.range_sigma, configured.range_sigma) and np.allclose(default.lateral_sigma, configured.lateral_sigma)


def _rendered(boxes, size=(375, 1242)):
    from motsfusion_jax.scenes.render import PinholeCamera, render_frame

    return render_frame(boxes, PinholeCamera(SYNTH_CALIB.P2, size))


def _column_major(mask: np.ndarray) -> np.ndarray:
    return np.flatnonzero(mask.T.ravel())


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    inter = len(np.intersect1d(a, b))
    return inter / (len(a) + len(b) - inter)


def test_a_recovered_box_shows_the_visible_part_of_its_silhouette():
    """`BoxSilhouetteSegmenter` against the scene renderer's ray-cast: a car 16 m ahead, half hidden behind
    one 8 m ahead; each predicted box (at the identity pose, world = camera frame) gets the pixels where it is
    the nearest surface, and without a depth map its whole silhouette."""
    from motsfusion_jax.host.sequence import Depth
    from motsfusion_jax.scenes.render import Box3D
    from motsfusion_jax.tracking.segmenters import BoxSilhouetteSegmenter, PredictedObject

    size = (375, 1242)
    boxes = [Box3D(1, "Car", CAR, (1.0, 1.65, 16.0), 0.3), Box3D(2, "Car", CAR, (0.0, 1.65, 8.0), -math.pi / 2)]
    frame = _rendered(boxes, size)
    assert 0.2 < frame.visible_area[0] / frame.full_area[0] < 0.8  # the far car is partly hidden
    with_depth = Sequence.from_arrays("one", SYNTH_CALIB, np.eye(4)[None], size, depth=[Depth(frame.depth, np.ones(size, bool))])
    without = Sequence.from_arrays("one", SYNTH_CALIB, np.eye(4)[None], size)
    segment = BoxSilhouetteSegmenter()
    for k, box in enumerate(boxes):
        centre = np.asarray(box.location) - [0.0, box.dimensions[0] / 2, 0.0]
        found = PredictedObject(0, 1, centre, -box.rotation_y, np.zeros((0, 3)), np.inf, np.asarray(box.dimensions))
        assert _iou(segment(with_depth, 0, None, found), _column_major(frame.instance == k)) > 0.9
        alone = _rendered([box], size)
        assert _iou(segment(without, 0, None, found), _column_major(alone.instance == 0)) > 0.9
    assert segment(without, 0, None, PredictedObject(0, 1, np.zeros(3), 0.0, np.zeros((0, 3)), np.inf)) is None  # no size


def test_box_evidence_fills_the_gap_with_masks_where_the_detections_have_masks():
    """The road scene of this module with masks (each object's rendered visible part): the fills of car 1's
    gap get masks, and each is the car's visible part where it really was."""
    from motsfusion_jax.host.sequence import Depth, Detections
    from motsfusion_jax.host.rle import rle_pixels
    from motsfusion_jax.scenes.render import Box3D

    size, poses = (375, 1242), _poses()
    detections, depth, truth = [], [], []
    for t in range(FRAMES):
        objects = _objects(t)
        boxes = [Box3D(tid, kind, dims, tuple(np.asarray(world) - poses[t, :3, 3]), ry) for tid, kind, dims, world, ry in objects]
        frame = _rendered(boxes, size)
        keep = [k for k, (tid, *_) in enumerate(objects) if frame.visible_area[k] > 0 and not (tid == 1 and t in GAP)]
        detections.append(Detections.of(np.stack([frame.instance == k for k in keep]), [1 if objects[k][1] == "Car" else 2 for k in keep],
                                        [0.99] * len(keep), size,
                                        boxes3d=np.array([[*boxes[k].dimensions, *boxes[k].location, boxes[k].rotation_y] for k in keep])))
        depth.append(Depth(frame.depth, np.ones(size, bool)))
        truth.append(_column_major(frame.instance == 0))
    seq = Sequence.from_arrays("road", SYNTH_CALIB, poses, size, detections=detections, depth=depth)
    assert evidence_for("auto", seq.inputs) == "boxes"
    result = track_sequence(seq, "full", _configs(confirmation=POLICY_OFF))
    car1 = next(tr for tr in result.tracklets if tr.frames[0] == 0 and tr.class_id == 1 and tr.boxes3d[0][3] > 0)
    fills = {f: mask for tr in result.recovered if result.track_ids[tr.id] == result.track_ids[car1.id]
             for f, mask in zip(tr.frames, tr.masks)}
    assert set(GAP) <= set(fills)
    for f in GAP:
        assert fills[f] is not None and _iou(rle_pixels(fills[f]), truth[f]) > 0.8, f


def _pedestrian_boxes(centres: np.ndarray):
    """One frame's 3D detections of pedestrians whose boxes stand at ``centres`` (m, 3), the world frame being the camera's."""
    from motsfusion_jax.host.sequence import Detections

    m = len(centres)
    return Detections.of(None, np.full(m, 2), np.full(m, 0.9), (375, 1242), boxes=np.tile([0.0, 0.0, 10.0, 30.0], (m, 1)),
                         boxes3d=np.array([[1.75, 0.6, 0.8, *c, 0.0] for c in centres]).reshape(-1, 7))


def _box_tracklets(frames: list, config) -> list:
    """Stage 1 under box evidence over these frames' detections (`_pedestrian_boxes`), the camera standing still."""
    from motsfusion_jax.tracking import FusionConfig, TrackerConfig, build_tracklets

    seq = Sequence.from_arrays("walk", SYNTH_CALIB, np.tile(np.eye(4), (len(frames), 1, 1)), (375, 1242), detections=frames)
    return build_tracklets(seq, TrackerConfig(tracklets=config, fusion=FusionConfig(evidence="boxes")))


def _walker_frames(offsets: dict[int, float]) -> list:
    """A pedestrian 80 m ahead walking across at 0.12 m per frame, one box per frame; ``offsets``: frames whose
    centre the detector put that many metres too far (along the line of sight)."""
    return [_pedestrian_boxes(np.array([[0.12 * t, 0.0, 80.0 + offsets.get(t, 0.0)]])) for t in range(12)]


def test_box_tracklets_predict_at_the_mean_velocity_of_their_last_frames():
    """One far box 0.3 m off (the noise of a box at 80 m): the velocity of the last two frames alone (the default)
    carries it twice into the next prediction, 0.6 m off, beyond the pedestrians' 0.5 m; the mean over five does not."""
    from motsfusion_jax.tracking.config import TrackletConfig

    frames = _walker_frames({6: 0.3})
    spans = lambda config: [(tr.start, tr.end) for tr in _box_tracklets(frames, config)]
    assert spans(TrackletConfig()) == spans(TrackletConfig(box_velocity_frames=2)) == [(0, 6), (7, 11)]
    assert spans(TrackletConfig(box_velocity_frames=5)) == [(0, 11)]
    with pytest.raises(ValueError, match="box_velocity_frames must be a whole number of frames, at least 2"):
        TrackletConfig(box_velocity_frames=1)


def test_a_missed_box_tracklet_claims_its_detections_against_its_neighbour():
    """Two pedestrians 12 m ahead walk side by side 0.45 m apart, each missed in turn (frame 6 the far one, 7 the
    near one): without claims the near one's tracklet takes the far one's detections from 7 on; with a claim of one
    frame (the default) every tracklet stays on one pedestrian, the far one's continued by a new tracklet at 7 (merging joins them)."""
    from motsfusion_jax.tracking.config import TrackletConfig

    missed = {6: 1, 7: 0}
    frames = [_pedestrian_boxes(np.array([[0.12 * t, 0.0, 12.0 + 0.45 * k] for k in (0, 1) if missed.get(t) != k]))
              for t in range(12)]

    def tracklets(config):
        return {(tr.start, tr.end): {round(float(b[5]), 2) for b in tr.boxes3d} for tr in _box_tracklets(frames, config)}

    assert tracklets(TrackletConfig(box_claim_frames=0)) == {(0, 11): {12.0, 12.45}, (0, 5): {12.45}, (8, 11): {12.0}}
    assert tracklets(TrackletConfig()) == tracklets(TrackletConfig(box_claim_frames=1)) == {
        (0, 6): {12.0}, (0, 5): {12.45}, (7, 11): {12.45}, (8, 11): {12.0}}
    with pytest.raises(ValueError, match="box_claim_frames must be a whole number of frames, at least 0"):
        TrackletConfig(box_claim_frames=-1)


def test_modes_sharing_a_cache_each_track_as_alone(folder):
    """Several modes and settings on one sequence with one cache (as the demo and the experiments run them) give what
    each gives alone: a stage reused from the cache is the same, and no run inherits another's per-tracklet state."""
    seq = Sequence.load(folder, "road")
    alone = {mode: track_sequence(seq, mode, _configs(confirmation=POLICY_OFF)) for mode in ("online", "full")}
    cache: dict = {}
    for _ in range(2):
        for mode in ("2d", "online", "nofill", "online", "full"):
            shared = track_sequence(seq, mode, _configs(confirmation=POLICY_OFF), cache=cache)
            if mode in alone:
                assert shared.tracks.records == alone[mode].tracks.records, mode
