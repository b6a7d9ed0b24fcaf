"""Stages 4-5 and the online variant on scenes whose answer is known.

A static camera watches a wall (background, 9 m away) with cars passing behind
it 14 m away at 0.8 m per frame, inputs exact.  The occlusion splits a car into
two 2D tracklets; 3D merging must join them, and must not join a car that
vanishes behind the wall with a different car leaving it in the other
direction.  Recovery must fill frames where the car is visible but was not
detected and refuse frames where the wall hides it.
"""

import numpy as np
import pytest

from motsfusion_jax.core import extrapolate, mahalanobis
from motsfusion_jax.host.rle import rle_pixels
from motsfusion_jax.host.sequence import Depth, Sequence
from motsfusion_jax.scenes import Box3D, FlowModel, SensorConfig, SimulatedDetector, generate, synth_street
from motsfusion_jax.scenes.render import CAMERA_HEIGHT
from motsfusion_jax.scenes.scene import Scene
from motsfusion_jax.scenes.synth import CAR_DIMS, SYNTH_CALIB
from motsfusion_jax.tracking import (
    MergeConfig,
    TrackletConfig,
    build_tracklets,
    fuse,
    merge_tracklets,
    recover,
    track_sequence,
)
from motsfusion_jax.tracking.result import fill_entries

PERFECT = SimulatedDetector(base_miss=0, occlusion_miss=0, truncation_miss=0, distance_miss=0, small_miss=0,
                            mask_jitter_px=0, box_jitter_px=0, false_positives_per_frame=0, scripted_dropouts=True)
WALL = Box3D(-1, "Building", (4.0, 0.5, 3.5), (0.0, CAMERA_HEIGHT, 9.0), 0.0)  # x in [-1.75, 1.75], 9 m ahead
FRAMES = 28
MISSED = (3, 4, 20)  # frames where the detector misses car 1 although it is visible
SPEED = 0.8  # metres per frame


def _car(track, x, z=14.0):
    return Box3D(track, "Car", CAR_DIMS, (x, CAMERA_HEIGHT, z), 0.0)


def _scene(name, cars_at, forced_misses=None):
    boxes = [[WALL] + cars_at(t) for t in range(FRAMES)]
    return Scene(name, SYNTH_CALIB, (375, 1242), np.tile(np.eye(4), (FRAMES, 1, 1)), boxes,
                 np.full(FRAMES, CAMERA_HEIGHT), [[] for _ in range(FRAMES)], forced_misses or {})


def _exact(scene):
    seq, source = generate(scene, SensorConfig(detector=PERFECT, flow=FlowModel(exact=True)))
    n = scene.num_frames
    return Sequence.from_arrays(
        scene.name, seq.calib, seq.poses, seq.image_size,
        detections=[seq.detections(t) for t in range(n)],
        flow_forward=[seq.flow_forward(t) for t in range(n)],
        flow_backward=[seq.flow_backward(t) for t in range(n)],
        depth=[Depth(source.render(t).depth, np.ones(seq.image_size, bool)) for t in range(n)],
        ground_truth=[seq.ground_truth(t) for t in range(n)],
    )


TRACKLETS = TrackletConfig(score_threshold={"pedestrian": 0.0})


@pytest.fixture(scope="module")
def passing():
    """Car 1 drives right behind the wall and out again; missed by the detector at MISSED."""
    scene = _scene("pass", lambda t: [_car(1, -10.0 + SPEED * t)], {t: {1} for t in MISSED})
    seq = _exact(scene)
    tracklets = build_tracklets(seq, TRACKLETS)
    return seq, tracklets, fuse(seq, tracklets)


@pytest.fixture(scope="module")
def crossing():
    """Car 1 drives right 12 m away, car 2 left 20 m away; both pass behind a wider wall at the same time."""
    wall = Box3D(-1, "Building", (4.0, 0.5, 4.0), (0.0, CAMERA_HEIGHT, 9.0), 0.0)

    def boxes(t):
        return [wall, _car(1, -10.0 + SPEED * t, 12.0), _car(2, 10.0 - SPEED * t, 20.0)]

    scene = Scene("cross", SYNTH_CALIB, (375, 1242), np.tile(np.eye(4), (FRAMES, 1, 1)), [boxes(t) for t in range(FRAMES)],
                  np.full(FRAMES, CAMERA_HEIGHT), [[] for _ in range(FRAMES)])
    seq = _exact(scene)
    tracklets = build_tracklets(seq, TRACKLETS)
    return seq, tracklets, fuse(seq, tracklets)


def _identity(seq, tr):
    """Ground-truth object id the tracklet's first mask overlaps most."""
    gt = seq.ground_truth(tr.frames[0])
    px = rle_pixels(tr.masks[0])
    overlaps = [np.intersect1d(px, rle_pixels(m)).size for m in gt.masks]
    return int(gt.obj_ids[int(np.argmax(overlaps))])


def _by_object(seq, tracklets):
    """The tracklets of each ground-truth object (instance number within its class)."""
    found = {}
    for tr in tracklets:
        found.setdefault(_identity(seq, tr) % 1000, []).append(tr)
    return found


def test_extrapolation_repeats_the_object_centric_step():
    step = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, np.pi / 2]])
    centres, turns = extrapolate(step, np.array([[2.0, 3.0], [0.0, 0.0]]), steps=4)
    np.testing.assert_allclose(centres[0, :, 0], [2, 3, 4, 5, 6], atol=1e-12)  # straight on
    np.testing.assert_allclose(centres[1, 4], [0.0, 0.0], atol=1e-12)  # four quarter turns close the square
    back, _ = extrapolate(step[:1], np.array([[2.0, 3.0]]), steps=2, backward=True)
    np.testing.assert_allclose(back[0, :, 0], [2, 1, 0], atol=1e-12)
    d = mahalanobis(np.array([3.0, 0.0]), np.eye(2) * 4, np.array([0.0, 0.0]), np.eye(2) * 5)
    assert float(d) == pytest.approx(1.0)


def test_mahalanobis_without_uncertainty_is_infinite_or_zero_with_a_zero_gradient():
    import jax

    zero = np.zeros((2, 2))
    a, b = np.array([1.0, 2.0]), np.array([0.5, 2.0])
    assert float(mahalanobis(a, zero, b, zero)) == np.inf  # apart, and certain of it
    assert float(mahalanobis(a, zero, a, zero)) == 0.0
    for other in (a, b):
        grad = jax.grad(lambda x, o=other: mahalanobis(x, zero, o, zero))(a)
        np.testing.assert_array_equal(np.asarray(grad), 0.0)
    # a covariance that is not positive definite counts as none
    assert float(mahalanobis(a, -np.eye(2), b, zero)) == np.inf


def test_occluded_then_reappearing_car_is_merged(passing):
    seq, tracklets, motions = passing
    car = _by_object(seq, tracklets)[1]
    assert len(car) == 4  # the detector's misses and the wall each break stage 1
    merge = merge_tracklets(tracklets, motions)
    assert len({merge.track_of[tr.id] for tr in car}) == 1
    assert all(link.kind == "both" for link in merge.links)  # every piece has trusted motion


def test_two_cars_crossing_behind_a_wall_keep_their_own_tracks(crossing):
    seq, tracklets, motions = crossing
    by_object = _by_object(seq, tracklets)
    assert set(by_object) == {1, 2} and len(by_object[1]) >= 2 and len(by_object[2]) >= 2  # the wall broke both
    merge = merge_tracklets(tracklets, motions)
    ones = {merge.track_of[tr.id] for tr in by_object[1]}
    twos = {merge.track_of[tr.id] for tr in by_object[2]}
    assert len(ones) == 1 and len(twos) == 1 and ones != twos
    # the wrong pairs were candidates (near in time) and were rejected on their motion
    ids1, ids2 = {t.id for t in by_object[1]}, {t.id for t in by_object[2]}
    wrong = [c for c in merge.candidates if (c.earlier in ids1 and c.later in ids2) or (c.earlier in ids2 and c.later in ids1)]
    assert wrong and all(c.distance > MergeConfig().threshold.car for c in wrong)


@pytest.mark.slow
def test_a_stationary_motion_model_loses_the_merges_that_need_motion(crossing):
    from motsfusion_jax.core.motion_model import ConstantTurn, Stationary

    seq, tracklets, motions = crossing
    by_object = _by_object(seq, tracklets)
    tracks = lambda merge: {obj: {merge.track_of[tr.id] for tr in trs} for obj, trs in by_object.items()}
    # the same small process noise for both models: only the prediction of the motion differs
    moving = merge_tracklets(tracklets, motions, model=ConstantTurn(0.05, 1.0))
    still = merge_tracklets(tracklets, motions, model=Stationary(0.05))
    assert isinstance(still.model, Stationary) and all(c.kind == "stationary" for c in still.candidates)
    assert {k: len(v) for k, v in tracks(moving).items()} == {1: 1, 2: 1}
    # car 2, 20 m away, drives 0.8 m per frame behind the wall: not where a stationary model keeps it
    assert len(tracks(still)[2]) == 2
    pair = tuple(tr.id for tr in by_object[2])
    d_moving = {(c.earlier, c.later): c.distance for c in moving.candidates}
    d_still = {(c.earlier, c.later): c.distance for c in still.candidates}
    assert d_moving[pair] < MergeConfig().threshold.car < d_still[pair]
    # the config names the same models
    named = merge_tracklets(tracklets, motions, MergeConfig(motion_model="stationary", process_noise=0.05))
    assert [(c.earlier, c.later, c.distance) for c in named.candidates] == [(c.earlier, c.later, c.distance) for c in still.candidates]
    with pytest.raises(ValueError, match=r"unknown motion model 'constant-velocity' \(known: constant-turn, stationary, learned;"):
        merge_tracklets(tracklets, motions, MergeConfig(motion_model="constant-velocity"))


@pytest.mark.slow
def test_candidate_distances_are_differentiable_in_the_model_parameters(passing):
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from motsfusion_jax.core.motion_model import ConstantTurn, candidate_distances
    from motsfusion_jax.tracking.merging import end_states, extrapolation_steps, tracklet_ends

    seq, tracklets, motions = passing
    config = MergeConfig()
    ends = tracklet_ends(tracklets, motions, config, ConstantTurn())
    order = sorted(ends.values(), key=lambda e: e.end.frame)
    pairs = [(a, b) for a in order for b in order if 1 <= b.start.frame - a.end.frame <= config.max_gap]
    assert len(pairs) >= 3
    earlier = end_states([a.end for a, _ in pairs], len(pairs))
    later = end_states([b.start for _, b in pairs], len(pairs))
    gaps = np.array([b.start.frame - a.end.frame for a, b in pairs])
    steps = extrapolation_steps(config)

    def total(noise, turn):
        return jnp.sum(candidate_distances(ConstantTurn(noise, turn), earlier, later, gaps, steps)[0])

    grad = jax.grad(total, argnums=(0, 1))(jnp.float32(0.3), jnp.float32(1.0))
    assert all(np.isfinite(float(g)) for g in grad) and float(grad[0]) < 0  # more noise, smaller distances
    for k, x in enumerate((0.3, 1.0)):
        eps = 1e-3
        up = [0.3, 1.0]
        down = [0.3, 1.0]
        up[k] += eps
        down[k] -= eps
        fd = (float(total(*map(jnp.float32, up))) - float(total(*map(jnp.float32, down)))) / (2 * eps)
        assert float(grad[k]) == pytest.approx(fd, rel=2e-2, abs=2e-3)
    # equinox's filtered gradient reaches the module's fields
    g_model = eqx.filter_grad(lambda m: jnp.sum(candidate_distances(m, earlier, later, gaps, steps)[0]))(
        ConstantTurn(jnp.float32(0.3), jnp.float32(1.0)))
    assert float(g_model.process_noise) == pytest.approx(float(grad[0]), rel=1e-5)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_mahalanobis_has_finite_gradients_at_and_near_zero_distance(dtype):
    import jax
    import jax.numpy as jnp

    cov = np.eye(2, dtype=dtype) * dtype(0.5)
    grad = jax.grad(lambda a, b: mahalanobis(a, cov, b, cov), argnums=(0, 1))
    for offset in (0.0, 1e-20, 1e-30):  # exactly, and under the square of float32's smallest normal number
        a = np.array([2.0, 3.0], dtype)
        g = grad(jnp.asarray(a), jnp.asarray(a + dtype(offset)))
        assert all(np.all(np.isfinite(np.asarray(x))) for x in g), (offset, g)
    # away from zero: the gradient of sqrt(d^T S^-1 d), S = 1 here: the unit vector along d
    a, b = np.array([2.0, 3.0], dtype), np.array([2.3, 2.6], dtype)
    ga, gb = grad(jnp.asarray(a), jnp.asarray(b))
    d = (a - b) / np.linalg.norm(a - b)
    np.testing.assert_allclose(np.asarray(ga), d, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(gb), -d, rtol=1e-5)


def test_candidate_distances_have_finite_model_gradients_when_ends_coincide():
    import equinox as eqx
    import jax.numpy as jnp

    from motsfusion_jax.core.motion_model import ConstantTurn, MotionState, candidate_distances

    # two ends at the same place, one moving (a motion of zero) and one standing: every distance is zero
    centre = np.zeros((2, 2), np.float32)
    cov = np.tile(np.eye(2, dtype=np.float32) * 0.1, (2, 1, 1))
    earlier = MotionState(centre, cov, np.zeros((2, 3), np.float32), np.array([True, False]))
    later = MotionState(centre, cov, np.zeros((2, 3), np.float32), np.array([True, False]))
    total = lambda m: jnp.sum(candidate_distances(m, earlier, later, np.array([1, 3]), 8)[0])
    g = eqx.filter_grad(total)(ConstantTurn(jnp.float32(0.3), jnp.float32(1.0)))
    assert np.isfinite(float(g.process_noise)) and np.isfinite(float(g.turn_weight))
    assert float(total(ConstantTurn(0.3, 1.0))) == 0.0


def test_whitened_fits_with_the_chi2_test_merge_and_separate_the_same(passing, crossing):
    from motsfusion_jax.tracking import FusionConfig

    whitened, chi2 = FusionConfig(point_weighting="stereo"), MergeConfig(residual_measure="chi2")
    seq, tracklets, _ = passing
    merge = merge_tracklets(tracklets, fuse(seq, tracklets, whitened), chi2)
    car = _by_object(seq, tracklets)[1]
    assert len({merge.track_of[tr.id] for tr in car}) == 1 and all(link.kind == "both" for link in merge.links)
    seq, tracklets, _ = crossing
    merge = merge_tracklets(tracklets, fuse(seq, tracklets, whitened), chi2)
    tracks = {obj: {merge.track_of[tr.id] for tr in trs} for obj, trs in _by_object(seq, tracklets).items()}
    assert len(tracks[1]) == 1 and len(tracks[2]) == 1 and tracks[1] != tracks[2]


def test_recovery_fills_visible_frames_and_refuses_occluded_ones(passing):
    seq, tracklets, motions = passing
    merge = merge_tracklets(tracklets, motions)
    recovered = recover(seq, tracklets, merge)
    filled = sorted(f for tr in recovered for f in tr.frames)
    assert set(MISSED) <= set(filled)
    for f in filled:
        gt = seq.ground_truth(f)
        car = [m for o, m in zip(gt.obj_ids, gt.masks) if o % 1000 == 1]
        assert car, f"frame {f} was filled although the wall hides the car completely"
    # every filled mask overlaps the car's true visible mask well
    for tr in recovered:
        for f, mask in zip(tr.frames, tr.masks):
            gt = seq.ground_truth(f)
            truth = rle_pixels(next(m for o, m in zip(gt.obj_ids, gt.masks) if o % 1000 == 1))
            ours = rle_pixels(mask)
            inter = np.intersect1d(ours, truth).size
            assert inter / (ours.size + truth.size - inter) > 0.5, f"frame {f}"
    hidden = [f for f in range(FRAMES) if not any(o % 1000 == 1 for o in seq.ground_truth(f).obj_ids)]
    assert hidden and not set(hidden) & set(filled)


def test_full_mode_result_has_one_track_for_the_car(passing):
    seq, _, _ = passing
    result = track_sequence(seq, "full", cache={})
    ids = {r.track_id for r in result.tracks.records}
    assert len(ids) == 1
    assert {f for tr in result.recovered for f in tr.frames} >= set(MISSED)
    fills = fill_entries(result.recovered, result.track_ids)
    reported_fills = [r for r in result.tracks.records if (r.frame, r.track_id) in fills]
    assert reported_fills and len(result.box_tracks().records) == len(result.tracks.records) - len(reported_fills)


def test_every_fill_records_what_the_tracker_knew(passing):
    """Stage 5 records each fill's `FILL_FEATURES`: the misses at 3 and 4 lie a frame from a detection (2 and 5),
    the car drives (an extrapolated motion), its mask covers part of its box, the depth check passed."""
    from motsfusion_jax.tracking.records import FILL_FEATURES

    seq, _, _ = passing
    result = track_sequence(seq, "full", cache={})
    fills = {f: dict(zip(FILL_FEATURES, x)) for tr in result.recovered for f, x in zip(tr.frames, tr.fill_features)}
    assert set(fills) == {f for tr in result.recovered for f in tr.frames} >= set(MISSED)
    for f in (3, 4):
        x = fills[f]
        assert x["gap"] == 1 and x["moving"] == 1.0 and 0 < x["sigma"] < 2.0 and x["reach"] < 3 * SPEED
        assert 0.2 < x["visible"] <= 1.0 and 0.0 <= x["check"] < 1.0 and x["agreement"] > 0.3
    assert all(x["gap"] >= 1 for x in fills.values())
    # the shipped fill model trusts these two: a frame from a detection of a long, well-scored track
    from motsfusion_jax.tracking import ConfirmationConfig
    from motsfusion_jax.tracking.confirmation import fill_confidence, fill_inputs

    ev = next(iter(result.evidence.values()))
    rows = np.array([[fills[f][k] for k in FILL_FEATURES] for f in (3, 4)])
    p = fill_confidence(ConfirmationConfig().fill_model.car, fill_inputs(rows, np.full(2, ev.mean_score), np.full(2, ev.detections)))
    assert (p > 0.5).all(), p
    reported = {r.frame for r in result.tracks.records}
    assert {3, 4} <= reported


def _truncated(seq, n):
    keep = range(n)
    return Sequence.from_arrays(
        seq.name, seq.calib, seq.poses[:n], seq.image_size,
        detections=[seq.detections(t) for t in keep], flow_forward=[seq.flow_forward(t) if t < n - 1 else None for t in keep],
        flow_backward=[seq.flow_backward(t) for t in keep], depth=[seq.depth(t) for t in keep],
        ground_truth=[seq.ground_truth(t) for t in keep],
    )


@pytest.mark.slow
def test_online_mode_never_reads_a_future_frame():
    """What the online mode reports for frame t depends on frames up to t + its confirmation delay alone."""
    from motsfusion_jax.tracking import load_config

    delay = max(load_config(None).confirmation.online_delay(c) for c in (1, 2))
    street = _exact(synth_street(seed=0, num_frames=30))
    full = track_sequence(street, "online")
    for cut in (14, 22):
        part = track_sequence(_truncated(street, cut), "online")
        before = [(r.frame, r.track_id, r.rle) for r in full.tracks.records if r.frame < cut - delay]
        assert [(r.frame, r.track_id, r.rle) for r in part.tracks.records if r.frame < cut - delay] == before
    assert full.merge.links  # the street has occlusions: the online tracker did merge


def test_online_merges_the_reappearing_car(passing):
    from motsfusion_jax.tracking import TrackerConfig

    seq, tracklets, _ = passing
    result = track_sequence(seq, "online", TrackerConfig(tracklets=TRACKLETS))
    merge, recovered = result.merge, result.recovered
    assert [tr.frames for tr in result.tracklets] == [tr.frames for tr in tracklets]
    car = _by_object(seq, result.tracklets)[1]
    assert len({merge.track_of[tr.id] for tr in car}) == 1
    # forward filling of the current frame only: the miss at frame 20 comes after enough detections
    # to trust the track; the misses at 3-4 come after only three, and the hidden frames are refused
    filled = {f for tr in recovered for f in tr.frames}
    hidden = {f for f in range(FRAMES) if not any(o % 1000 == 1 for o in seq.ground_truth(f).obj_ids)}
    assert 20 in filled and not filled & hidden and not filled & {3, 4}


def test_an_online_track_keeps_its_motion_through_a_one_frame_tracklet():
    """A car at 1.5 m per frame: a long tracklet, a missed frame, one frame seen, then a tracklet from the next
    frame on.  The one-frame tracklet has no motion of its own, and held in place it does not reach the next
    tracklet; the online mode predicts it with the track's motion since its last tracklet with one."""
    from motsfusion_jax.core.motion_model import ConstantTurn
    from motsfusion_jax.tracking import RecoveryConfig
    from motsfusion_jax.tracking.merging import OnlineMerger, carried_end, extrapolation_steps, score_candidates
    from motsfusion_jax.tracking.records import EndMotion, MergeResult, TrackletEnds, Tracklet

    speed, cov = 1.5, np.eye(2) * 0.05**2

    def end(frame, moving=False):
        step = np.array([speed, 0.0, 0.0]) if moving else None
        return EndMotion(frame, np.array([speed * frame, 20.0]), 1.0, cov, step, None, 0.5, np.zeros((0, 3)))

    tracklets = [Tracklet(1, 1, list(range(0, 10))), Tracklet(2, 1, [11]), Tracklet(3, 1, list(range(12, 20)))]
    # as the online mode knows them: starts from their first frame, ends from their motion
    ends = {1: TrackletEnds(1, 1, end(0), end(9, True)), 2: TrackletEnds(2, 1, end(11), end(11)),
            3: TrackletEnds(3, 1, end(12), end(19, True))}
    config = MergeConfig()
    model = ConstantTurn()
    still = score_candidates([(ends[2], ends[3])], config, extrapolation_steps(config), model)[0]
    assert still.kind == "stationary" and still.distance > config.threshold[1]
    merge = MergeResult(ends=ends, model=model)
    merger = OnlineMerger(merge, config, RecoveryConfig(), None, fill=False)
    for t in range(20):
        merger.step(t, [tr for tr in tracklets if tr.start == t])
    assert [(link.earlier, link.later, link.kind) for link in merge.links] == [(1, 2, "earlier"), (2, 3, "earlier")]
    assert merge.links[1].distance < 0.5 and len(set(merge.track_of.values())) == 1
    # a motion more than max_gap frames old is not carried: the third one-frame tracklet is held in place
    tracklets = [tracklets[0], Tracklet(2, 1, [11]), Tracklet(4, 1, [13]), Tracklet(5, 1, list(range(15, 20)))]
    ends = {1: ends[1], 2: ends[2], 4: TrackletEnds(4, 1, end(13), end(13)), 5: TrackletEnds(5, 1, end(15), end(19, True))}
    merge = MergeResult(ends=ends, model=model)
    merger = OnlineMerger(merge, MergeConfig(max_gap=3), RecoveryConfig(), None, fill=False)
    for t in range(20):
        merger.step(t, [tr for tr in tracklets if tr.start == t])
    assert [(link.earlier, link.later) for link in merge.links] == [(1, 2), (2, 4)]
    # the step carried: the earlier one turned on (depth evidence), or the displacement since (whole centres)

    turning = EndMotion(9, np.array([0.0, 20.0]), 1.0, cov, np.array([1.0, 0.0, 0.1]), None, 0.5, np.zeros((0, 3)))
    latest = end(11)
    np.testing.assert_allclose(carried_end(turning, latest).step, [np.cos(0.2), np.sin(0.2), 0.1])
    np.testing.assert_allclose(carried_end(turning, latest, whole_centres=True).step, [speed * 11 / 2, 0.0, 0.1])
    assert carried_end(turning, latest).frame == 11 and carried_end(turning, latest).centre is latest.centre


def test_a_link_fills_the_gap_it_closes_in_the_frames_not_yet_reported():
    """The online merger's link over a gap: the frames of the gap from ``open_from`` on (the online mode's frames
    not yet reported) that forward prediction did not fill are filled between the two tracklets (the
    recoverer's ``fill_between``), the frames already reported are left as they were, and a frame already
    filled is not filled twice."""
    from motsfusion_jax.core.motion_model import ConstantTurn
    from motsfusion_jax.tracking import RecoveryConfig
    from motsfusion_jax.tracking.confirmation import FILL_FEATURES
    from motsfusion_jax.tracking.merging import OnlineMerger
    from motsfusion_jax.tracking.records import EndMotion, FillEntry, MergeResult, TrackletEnds, Tracklet

    speed, cov = 1.5, np.eye(2) * 0.05**2

    def end(frame, moving=False):
        step = np.array([speed, 0.0, 0.0]) if moving else None
        return EndMotion(frame, np.array([speed * frame, 20.0]), 1.0, cov, step, None, 0.5, np.zeros((0, 3)))

    def entry(frame):
        return FillEntry(frame, (0.0, 0.0, 1.0, 1.0), None, np.zeros(3), np.zeros(len(FILL_FEATURES)))

    class Stub:  # forward prediction fills frame 10 alone; a gap is filled wherever asked
        def __init__(self):
            self.asked = []

        def extend_one(self, tracklet, frame_from, frame_to, prev_box, reference_box):
            return entry(frame_to) if frame_to == 10 else None

        def fill_between(self, earlier, later, frames):
            self.asked.append((earlier.id, later.id, frames))
            return [entry(f) for f in frames]

    def run(delay):
        tracklets = [Tracklet(1, 1, list(range(10)), boxes=[(0.0, 0.0, 1.0, 1.0)] * 10), Tracklet(3, 1, list(range(14, 20)))]
        merge = MergeResult(ends={1: TrackletEnds(1, 1, end(0), end(9, True)), 3: TrackletEnds(3, 1, end(14), end(19, True))},
                            model=ConstantTurn())
        stub = Stub()
        merger = OnlineMerger(merge, MergeConfig(), RecoveryConfig(), stub)
        made = {t: [fill.frame for _, fill in merger.step(t, [tr for tr in tracklets if tr.start == t],
                                                          None if delay is None else max(t - delay, 0))] for t in range(20)}
        return merge, merger, stub, made

    merge, merger, stub, made = run(2)
    assert [(link.earlier, link.later) for link in merge.links] == [(1, 3)]
    assert stub.asked == [(1, 3, range(12, 14))] and made[14] == [12, 13] and made[10] == [10]
    assert sorted(e.frame for e in merger.active[1].fills) == [10, 12, 13]
    _, merger, stub, made = run(4)  # the window reaches the forward fill: frame 10 is not filled twice
    assert stub.asked == [(1, 3, range(10, 14))] and made[14] == [11, 12, 13]
    _, merger, stub, made = run(None)  # no window: forward prediction alone
    assert stub.asked == [] and sorted(e.frame for e in merger.active[1].fills) == [10]


@pytest.mark.slow
def test_a_track_of_one_frame_tracklets_is_not_filled():
    """A parked car detected only every other frame: one-frame tracklets, chained by the stationary
    fall-back.  Such chains are what false-positive blobs on the background make, so they are not filled
    (min_tracklet_length); with the rule off, the same chain is filled."""
    from motsfusion_jax.tracking import RecoveryConfig

    scene = _scene("flicker", lambda t: [_car(1, 6.0)], {t: {1} for t in range(1, FRAMES, 2)})
    seq = _exact(scene)
    tracklets = build_tracklets(seq, TRACKLETS)
    assert tracklets and all(len(tr.frames) == 1 for tr in tracklets)
    merge = merge_tracklets(tracklets, fuse(seq, tracklets))
    assert len(set(merge.track_of.values())) == 1 and all(link.kind == "stationary" for link in merge.links)
    assert not recover(seq, tracklets, merge)
    filled = recover(seq, tracklets, merge, RecoveryConfig(min_tracklet_length=1))
    assert {f for tr in filled for f in tr.frames} >= set(range(1, FRAMES - 1, 2))


def test_recovery_jobs_run_in_one_sweep_over_the_frames_with_each_jobs_own_result():
    from motsfusion_jax.tracking.evidence.depth import run_in_frame_order

    visits = []

    def job(name, frames):
        for f in frames:
            yield f
            visits.append(f)
        return [name, len(frames)]

    results = run_in_frame_order([job("a", [5, 6, 7]), job("b", [1, 2, 6, 9]), job("c", [])])
    assert results == [["a", 3], ["b", 4], ["c", 0]]
    assert visits == sorted(visits)  # one sweep up the frames
    down = []

    def back(frames):
        for f in frames:
            yield f
            down.append(f)
        return len(frames)

    assert run_in_frame_order([back([9, 8]), back([10, 9, 3])], descending=True) == [2, 3]
    assert down == sorted(down, reverse=True)


def test_a_bound_on_stationary_links_keeps_a_long_unexplained_gap_apart():
    """A parked car seen for two frames, missed for eight, seen for two again: neither tracklet has a
    trusted motion, so the link compares them as standing still (kind ``stationary``).  It bridges the
    gap unless the car's ``max_stationary_gap`` is shorter than it, offline and online alike."""
    scene = _scene("parked", lambda t: [_car(1, 6.0)], {t: {1} for t in [*range(2, 10), *range(12, FRAMES)]})
    seq = _exact(scene)
    tracklets = build_tracklets(seq, TRACKLETS)
    assert [(tr.start, tr.end) for tr in tracklets] == [(0, 1), (10, 11)]
    motions = fuse(seq, tracklets)
    gap = tracklets[1].start - tracklets[0].end
    for bound, merged in ((None, True), (gap, True), (gap - 1, False)):
        config = MergeConfig() if bound is None else MergeConfig(max_stationary_gap={"car": bound})
        from motsfusion_jax.tracking import TrackerConfig

        offline = merge_tracklets(tracklets, motions, config)
        online = track_sequence(seq, "online", TrackerConfig(tracklets=TRACKLETS, merging=config)).merge
        for merge in (offline, online):
            assert (len(set(merge.track_of.values())) == 1) == merged, (bound, merge.links)
            assert all(link.kind == "stationary" for link in merge.links)
    # the pedestrians' bound leaves cars alone
    assert len(set(merge_tracklets(tracklets, motions, MergeConfig(max_stationary_gap={"pedestrian": 1})).track_of.values())) == 1


def test_a_motion_model_object_stands_where_its_name_would(passing):
    from motsfusion_jax.core.motion_model import ConstantTurn

    seq, tracklets, motions = passing
    named = merge_tracklets(tracklets, motions, MergeConfig(process_noise=0.2, turn_weight=0.5))
    given = merge_tracklets(tracklets, motions, MergeConfig(motion_model=ConstantTurn(0.2, 0.5)))
    assert [(c.earlier, c.later, c.distance) for c in given.candidates] == [(c.earlier, c.later, c.distance) for c in named.candidates]
    result = track_sequence(seq, "nofill", model=ConstantTurn(0.2, 0.5))
    assert result.merge.model == ConstantTurn(0.2, 0.5)
    with pytest.raises(ValueError, match="motion_model must be a name, a file or a MotionModel"):
        merge_tracklets(tracklets, motions, MergeConfig(motion_model=3))
