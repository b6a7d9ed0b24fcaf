"""Stage 1 (2D tracklets), the oracle, and MOTS-ready result masks."""

from collections import defaultdict

import numpy as np
import pytest

from motsfusion_jax.host.formats.mots import DetectionRecord
from motsfusion_jax.host.rle import encode_mask, rle_pixels
from motsfusion_jax.host.sequence import Depth, Detections, Flow, Sequence
from motsfusion_jax.scenes import FlowModel, SensorConfig, SimulatedDetector, generate, synth_street
from motsfusion_jax.scenes.synth import SYNTH_CALIB
from motsfusion_jax.scenes.write import occlusion_gaps
from motsfusion_jax.tracking import TrackletConfig, build_tracklets, load_config, oracle_tracklets, to_tracks
from motsfusion_jax.tracking.output import separate_masks
from motsfusion_jax.tracking.evidence.depth import flow_targets, mask_depths, warp_pixels

PERFECT = SimulatedDetector(base_miss=0, occlusion_miss=0, truncation_miss=0, distance_miss=0, small_miss=0,
                            mask_jitter_px=0, box_jitter_px=0, false_positives_per_frame=0, scripted_dropouts=False)
ALL_SCORES = TrackletConfig(score_threshold={"pedestrian": 0.0})


@pytest.fixture(scope="module")
def perfect_street():
    scene = synth_street(seed=0, num_frames=100)
    seq, source = generate(scene, SensorConfig(detector=PERFECT, flow=FlowModel(exact=True)))
    tracklets = build_tracklets(seq, ALL_SCORES)
    return scene, seq, source, tracklets


def gt_track_of(scene, source, t, detection_index):
    return scene.boxes[t][source.detection_truth[t][detection_index]].track_id


@pytest.mark.slow
def test_perfect_inputs_never_switch_identity_inside_a_tracklet(perfect_street):
    scene, seq, source, tracklets = perfect_street
    for tr in tracklets:
        owners = {gt_track_of(scene, source, t, j) for t, j in zip(tr.frames, tr.detections)}
        assert len(owners) == 1, (tr.id, owners)


def _tracklet_at(scene, source, tracklets):
    return {(gt_track_of(scene, source, t, j), t): tr.id for tr in tracklets for t, j in zip(tr.frames, tr.detections)}


@pytest.mark.slow
def test_never_occluded_objects_keep_one_tracklet_and_every_gap_starts_a_new_one(perfect_street):
    """The paper's stage 1 (no depth test); with the default depth test a never-occluded object's
    tracklet ends exactly where its mask's median depth changes by more than the bound in one frame
    (a car closing in fast within a few metres), which stage 4 then merges."""
    scene, seq, source, gated = perfect_street
    ungated = TrackletConfig(score_threshold={"pedestrian": 0.0}, max_depth_change=float("inf"))
    tracklet_at = _tracklet_at(scene, source, build_tracklets(seq, ungated))
    visible, in_view = defaultdict(dict), defaultdict(dict)
    for t in range(seq.num_frames):
        render = source.render(t)
        for k, box in enumerate(scene.boxes[t]):
            if box.kind in ("Car", "Pedestrian"):
                visible[box.track_id][t] = int(render.visible_area[k])
                in_view[box.track_id][t] = int(render.full_area[k])
    gaps = occlusion_gaps(visible, in_view)
    gapped = {g["track"] for g in gaps}
    ids_per_track = defaultdict(set)
    for (track, t), tid in tracklet_at.items():
        ids_per_track[track].add(tid)
    steady = [k for k, vis in visible.items() if k not in gapped and _continuous([t for t, v in vis.items() if v >= 20])]
    assert len(steady) >= 10
    for track in steady:
        assert len(ids_per_track[track]) == 1, track  # never occluded: IDS = 0
    new_tracklets = sum(tracklet_at[(g["track"], g["last_visible"])] != tracklet_at[(g["track"], g["reappears"])] for g in gaps)
    print(f"synthetic street (seed 0, 100 frames): {len(gaps)} full-occlusion gaps, {new_tracklets} of them start a new 2D tracklet")
    assert len(gaps) >= 10 and new_tracklets == len(gaps)
    gated_at = _tracklet_at(scene, source, gated)
    det_of = {(gt_track_of(scene, source, t, j), t): j for t in range(seq.num_frames) for j in range(len(seq.detections(t).scores))}
    for track in steady:
        frames = sorted(t for (k, t) in gated_at if k == track)
        for a, b in zip(frames, frames[1:]):
            if gated_at[(track, a)] != gated_at[(track, b)]:
                depths = [mask_depths(seq, t, [rle_pixels(seq.detections(t).masks[det_of[(track, t)]])])[0] for t in (a, b)]
                assert abs(depths[1] - depths[0]) / depths[0] > ALL_SCORES.max_depth_change.car, (track, a, depths)


def _continuous(frames):
    return bool(frames) and max(frames) - min(frames) + 1 == len(frames)


def test_result_masks_never_overlap_and_ids_are_renumbered(perfect_street):
    scene, seq, _, tracklets = perfect_street
    tracks = to_tracks(tracklets, seq.name, seq.num_frames, seq.image_size)
    assert tracks.track_ids() == list(range(1, len(tracklets) + 1))
    for t in (0, 40, 80):
        seen = np.concatenate([rle_pixels(r.rle) for r in tracks.frame(t)])
        assert seen.size == np.unique(seen).size


def test_contested_pixels_go_to_the_higher_score():
    h, w = 8, 10
    a, b = np.zeros((h, w), bool), np.zeros((h, w), bool)
    a[1:5, 1:6], b[3:7, 4:9] = True, True
    seq = _tiny_sequence([[(0.9, a), (0.6, b)]])
    tracks = to_tracks(build_tracklets(seq, ALL_SCORES), "tiny", 1, (h, w))
    high, low = sorted(tracks.records, key=lambda r: -r.score)
    assert rle_pixels(high.rle).size == a.sum()
    assert rle_pixels(low.rle).size == (b & ~a).sum()


def _two_masks_and_depth(near_depth: float, far_depth: float, shared_depth: float):
    """Two masks (the first scoring higher) sharing a block of pixels, and a depth map that sees each
    mask's own pixels at its depth and the shared block at ``shared_depth``."""
    h, w = 8, 12
    a, b = np.zeros((h, w), bool), np.zeros((h, w), bool)
    a[1:6, 1:6], b[2:7, 4:10] = True, True
    depth = np.full((h, w), 50.0, np.float32)
    depth[a], depth[b] = near_depth, far_depth
    depth[a & b] = shared_depth
    return a, b, Depth(depth, np.ones((h, w), bool))


@pytest.mark.parametrize("shared, winner", [(20.0, "b"), (10.0, "a")])
def test_contested_pixels_go_to_the_mask_the_depth_map_sees_there(shared, winner):
    a, b, depth = _two_masks_and_depth(10.0, 20.0, shared)
    kept = separate_masks([encode_mask(a), encode_mask(b)], a.shape, lambda t: depth)
    won = (a & b) if winner == "a" else np.zeros_like(a)
    assert np.array_equal(np.sort(kept[0]), np.flatnonzero((a & ~b | won).T.ravel()))
    assert np.array_equal(np.sort(kept[1]), np.flatnonzero((b & ~won).T.ravel()))


def test_contested_pixels_go_to_the_higher_score_without_depth_or_for_a_duplicate():
    a, b, depth = _two_masks_and_depth(10.0, 20.0, 20.0)
    for depth_of in (None, lambda t: Depth(depth.depth, np.zeros_like(depth.valid))):
        kept = separate_masks([encode_mask(a), encode_mask(b)], a.shape, depth_of)
        assert kept[0].size == a.sum() and kept[1].size == (b & ~a).sum()
    duplicate = a.copy()
    duplicate[1, 1] = False  # shares all but one of its pixels with a
    depth.depth[a] = 20.0
    depth.depth[1, 1] = 10.0  # a's one pixel of its own: by depth alone the duplicate would win the rest
    kept = separate_masks([encode_mask(a), encode_mask(duplicate)], a.shape, lambda t: depth)
    assert kept[0].size == a.sum() and kept[1].size == 0


def test_a_mask_mostly_inside_another_keeps_what_the_depth_map_sees():
    h, w = 8, 12
    big, small = np.zeros((h, w), bool), np.zeros((h, w), bool)
    big[:, :8], small[2:4, 6:10] = True, True  # half of the small mask lies inside the big one
    depth = np.full((h, w), 8.0, np.float32)
    depth[small] = 30.0  # the far object seen through the near mask
    kept = separate_masks([encode_mask(big), None, encode_mask(small)], (h, w), lambda t: Depth(depth, np.ones((h, w), bool)))
    assert kept[1] is None
    assert kept[2].size == small.sum() and kept[0].size == (big & ~small).sum()


def _tiny_sequence(frames, flows=None):
    h, w = frames[0][0][1].shape
    dets = [Detections.from_records([DetectionRecord(t, (0, 0, w, h), s, 1, h, w, encode_mask(m)) for s, m in frame], (h, w)) for t, frame in enumerate(frames)]
    return Sequence.from_arrays("tiny", SYNTH_CALIB, np.tile(np.eye(4), (len(frames), 1, 1)), (h, w), detections=dets, flow_forward=flows)


def test_flow_warp_moves_the_mask_and_association_follows_it():
    h, w = 20, 30
    m0, m1, other = np.zeros((h, w), bool), np.zeros((h, w), bool), np.zeros((h, w), bool)
    m0[5:9, 2:6] = True
    m1[5:9, 14:18] = True  # moved 12 px right: no overlap without the flow
    other[12:16, 2:6] = True
    flow = Flow(np.tile(np.array([12.0, 0.0], np.float32), (h, w, 1)), np.ones((h, w), bool))
    warped = warp_pixels(rle_pixels(encode_mask(m0)), flow, h, w)
    np.testing.assert_array_equal(np.sort(warped), rle_pixels(encode_mask(m1)))
    with_flow = build_tracklets(_tiny_sequence([[(0.9, m0)], [(0.9, m1), (0.8, other)]], flows=[flow, None]), ALL_SCORES)
    without = build_tracklets(_tiny_sequence([[(0.9, m0)], [(0.9, m1), (0.8, other)]]), ALL_SCORES)
    assert sorted(len(tr.frames) for tr in with_flow) == [1, 2]
    assert sorted(len(tr.frames) for tr in without) == [1, 1, 1]


def test_flow_targets_read_any_flow_layout_alike():
    h, w = 9, 13
    rng = np.random.default_rng(3)
    uv = np.round(rng.normal(0, 3, (h, w, 2)), 1).astype(np.float32)
    uv[2, 3] = (0.5, -0.5)  # halves round to even
    valid = rng.uniform(size=(h, w)) > 0.2
    pixels = np.arange(0, h * w, 2)
    # the reference: a pixel at (row, col) goes to the nearest pixel of (row + dv, col + du)
    rows, cols = pixels % h, pixels // h
    r, c = np.rint(rows + uv[rows, cols, 1].astype(float)), np.rint(cols + uv[rows, cols, 0].astype(float))
    inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    for flow in (Flow(uv, valid), Flow(uv.astype(np.float64), valid), Flow(np.asfortranarray(uv), valid)):
        target, ok = flow_targets(pixels, flow, h, w, require_valid=True)
        np.testing.assert_array_equal(ok, inside & valid[rows, cols])
        np.testing.assert_array_equal(target[ok], (c * h + r)[ok].astype(np.int64))


def test_thresholds_drop_weak_and_tiny_detections():
    h, w = 20, 30
    big, tiny = np.zeros((h, w), bool), np.zeros((h, w), bool)
    big[2:10, 2:10], tiny[15:17, 20:23] = True, True
    seq = _tiny_sequence([[(0.5, big), (0.9, tiny)]])
    assert [len(tr.frames) for tr in build_tracklets(seq, TrackletConfig(score_threshold={"car": 0.6}))] == []
    assert [tr.frames for tr in build_tracklets(seq, ALL_SCORES)] == [[0]]  # the 6-pixel mask is dropped


@pytest.mark.slow
def test_oracle_follows_the_ground_truth_through_gaps(perfect_street):
    scene, seq, source, _ = perfect_street
    oracle = oracle_tracklets(seq, ALL_SCORES)
    for tr in oracle:
        owners = {gt_track_of(scene, source, t, j) for t, j in zip(tr.frames, tr.detections)}
        assert len(owners) == 1
    assert len(oracle) == len({gt_track_of(scene, source, t, j) for tr in oracle for t, j in zip(tr.frames, tr.detections)})


def test_config_file(tmp_path):
    good = tmp_path / "c.toml"
    good.write_text("[tracklets]\niou_threshold = {car = 0.1}\nmin_mask_area = 5\n[merging]\nthreshold = {car = 2.5}\nlink_rule = 'hungarian'\n")
    configs = load_config(good)
    assert configs.merging.threshold.car == 2.5 and configs.merging.link_rule == "hungarian"
    cfg = configs.tracklets
    assert cfg.iou_threshold.car == 0.1 and cfg.iou_threshold.pedestrian == TrackletConfig().iou_threshold.pedestrian
    assert cfg.min_mask_area == 5 and cfg.score_threshold[2] == 0.9289
    from motsfusion_jax.host import FormatError

    for text, message in [("[tracklets]\niou = 1\n", "has no setting 'iou'"), ("[segmentation]\n", "unknown section"),
                          ("[merging]\nlink_rule = 3\n", "must be a string"), ("[merging]\nthreshold = {car = 'x'}\n", r"threshold.car must be a float"),
                          ("[merging]\ncar_threshold = 1.0\n", r"per-class settings are tables, threshold = \{car = \.\.\.\}"),
                          ("[tracklets]\nmin_mask_area = 2.5\n", "must be a int"), ("[tracklets\n", "not valid TOML"),
                          ("[merging]\nlink_rule = 'nearst'\n",
                           r"\[merging\] link_rule must be one of 'nearest', 'hungarian', 'closest', got 'nearst'"),
                          ("[fusion.fit]\nrobust = 'tukey'\n", r"\[fusion.fit\] robust must be None \(plain least squares; \"none\" in TOML\), 'huber' or 'cauchy'"),
                          ("[fusion]\nrobust = 'huber'\n", r"\[fusion\] has no setting 'robust': it is 'robust' of the table \[fusion.fit\]")]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(FormatError, match=message):
            load_config(bad)
    # the same check when a configuration is built in Python
    from motsfusion_jax.tracking import FusionConfig, MergeConfig

    with pytest.raises(ValueError, match="point_weighting must be one of 'none', 'stereo', got 'lidar'"):
        FusionConfig(point_weighting="lidar")
    with pytest.raises(ValueError, match="end_centre must be one of"):
        MergeConfig(end_centre="mean")


def test_pixel_set_iou_equals_pycocotools_mask_iou():
    from pycocotools import mask as mask_utils

    from motsfusion_jax.host.masks import MaskStack, mask_iou
    from motsfusion_jax.host.rle import rle_object

    rng = np.random.default_rng(4)
    h, w = 30, 40
    masks = [encode_mask(rng.uniform(size=(h, w)) < p) for p in (0.1, 0.3, 0.5, 0.02)]
    ours = mask_iou([rle_pixels(m) for m in masks[:2]], [rle_pixels(m) for m in masks[2:]], MaskStack(h * w))
    theirs = np.asarray(mask_utils.iou([rle_object(m, h, w) for m in masks[:2]], [rle_object(m, h, w) for m in masks[2:]], [0, 0]))
    np.testing.assert_allclose(ours, theirs, rtol=1e-12)


@pytest.mark.slow
def test_config_print_round_trips_and_track_resumes(tmp_path):
    import subprocess
    import sys

    from motsfusion_jax.scenes import write_sequence

    run = lambda *a: subprocess.run([sys.executable, "-m", "motsfusion_jax", *a], capture_output=True, text=True)
    printed = run("config", "--print")
    assert printed.returncode == 0 and "[tracklets]" in printed.stdout
    (tmp_path / "defaults.toml").write_text(printed.stdout)
    assert load_config(tmp_path / "defaults.toml").tracklets == TrackletConfig()

    write_sequence(synth_street(seed=2, num_frames=3), SensorConfig(seed=2), tmp_path / "root", progress=False)
    first = run("track", "--seq-root", str(tmp_path / "root"), "--out", str(tmp_path / "res"), "--config", str(tmp_path / "defaults.toml"))
    assert first.returncode == 0, first.stderr
    result = tmp_path / "res" / "synth.txt"
    result.write_text("")  # a finished file is kept as it is by --resume
    again = run("track", "--seq-root", str(tmp_path / "root"), "--out", str(tmp_path / "res"), "--resume")
    assert again.returncode == 0 and "skipped (--resume)" in again.stdout and result.read_text() == ""


def test_a_depth_test_keeps_a_tracklet_from_taking_over_a_neighbour_behind_it():
    """Frame 0: a pedestrian 10 m away; frame 1: it is missed and a second one, 20 m away, stands where
    the first one's mask lands. Without a depth test the tracklet takes the second one's detection;
    with one (the default's), the second starts its own tracklet (a missing depth passes the test)."""
    from motsfusion_jax.host.sequence import Depth

    h, w = 60, 80
    mask = np.zeros((h, w), bool)
    mask[20:50, 30:40] = True
    near, far = np.full((h, w), 10.0, np.float32), np.full((h, w), 20.0, np.float32)
    det = lambda: Detections(np.array([2]), np.array([0.99]), np.array([[30.0, 20.0, 40.0, 50.0]]), (encode_mask(mask),), (h, w))
    still = Flow(np.zeros((h, w, 2), np.float32), np.ones((h, w), bool))
    depths = [Depth(near, np.ones((h, w), bool)), Depth(far, np.ones((h, w), bool))]
    seq = Sequence.from_arrays("behind", SYNTH_CALIB, np.tile(np.eye(4), (2, 1, 1)), (h, w), detections=[det(), det()],
                               flow_forward=[still, None], flow_backward=[None, still], depth=depths)
    ungated = TrackletConfig(score_threshold={"pedestrian": 0.0}, max_depth_change={"pedestrian": float("inf")})
    assert [tr.frames for tr in build_tracklets(seq, ungated)] == [[0, 1]]
    assert [tr.frames for tr in build_tracklets(seq, ALL_SCORES)] == [[0], [1]]
    gated = TrackletConfig(score_threshold={"pedestrian": 0.0}, max_depth_change={"pedestrian": 0.3})
    # 20 % deeper passes a 30 % test; a frame without depth passes it too
    depths[1] = Depth(np.full((h, w), 12.0, np.float32), np.ones((h, w), bool))
    seq = Sequence.from_arrays("closer", SYNTH_CALIB, np.tile(np.eye(4), (2, 1, 1)), (h, w), detections=[det(), det()],
                               flow_forward=[still, None], flow_backward=[None, still], depth=depths)
    assert [tr.frames for tr in build_tracklets(seq, gated)] == [[0, 1]]
    seq = Sequence.from_arrays("unmeasured", SYNTH_CALIB, np.tile(np.eye(4), (2, 1, 1)), (h, w), detections=[det(), det()],
                               flow_forward=[still, None], flow_backward=[None, still], depth=[None, None])
    assert [tr.frames for tr in build_tracklets(seq, gated)] == [[0, 1]]
