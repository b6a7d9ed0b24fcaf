"""Stage 3: dynamic 3D object fusion on scenes whose motion is known."""

import numpy as np
import pytest

from motsfusion_jax.core import SE2, lof_inlier_mask
from motsfusion_jax.host.sequence import Depth, Sequence
from motsfusion_jax.scenes import Box3D, FlowModel, SensorConfig, SimulatedDetector, generate
from motsfusion_jax.scenes.render import CAMERA_HEIGHT
from motsfusion_jax.scenes.scene import Scene
from motsfusion_jax.scenes.synth import CAR_DIMS, SYNTH_CALIB
from motsfusion_jax.tracking import FusionConfig, TrackletConfig, build_tracklets, fuse
from motsfusion_jax.tracking.evidence.depth import LOF_CHUNK, gather_and_filter, pad_point_sets
from motsfusion_jax.tracking.geometry import object_centric_points
from motsfusion_jax.tracking.records import PairToFit

PERFECT = SimulatedDetector(base_miss=0, occlusion_miss=0, truncation_miss=0, distance_miss=0, small_miss=0,
                            mask_jitter_px=0, box_jitter_px=0, false_positives_per_frame=0, scripted_dropouts=False)
FRAMES = 15


def turning_car_scene():
    """A static camera watching a car drive a left-hand curve 12-20 m ahead."""
    boxes = []
    for t in range(FRAMES):
        heading = 0.6 - 0.05 * t  # radians, KITTI rotation_y
        x = -4.0 + 0.55 * t
        z = 12.0 + 0.5 * t + 0.02 * t * t
        boxes.append([Box3D(1, "Car", CAR_DIMS, (x, CAMERA_HEIGHT, z), heading)])
    return Scene("turn", SYNTH_CALIB, (375, 1242), np.tile(np.eye(4), (FRAMES, 1, 1)), boxes,
                 np.full(FRAMES, CAMERA_HEIGHT), [[] for _ in range(FRAMES)])


@pytest.fixture(scope="module")
def fused():
    scene = turning_car_scene()
    seq, source = generate(scene, SensorConfig(detector=PERFECT, flow=FlowModel(exact=True)))
    exact = Sequence.from_arrays(
        "turn", seq.calib, seq.poses, seq.image_size,
        detections=[seq.detections(t) for t in range(FRAMES)],
        flow_forward=[seq.flow_forward(t) for t in range(FRAMES)],
        flow_backward=[seq.flow_backward(t) for t in range(FRAMES)],
        depth=[Depth(source.render(t).depth, np.ones(seq.image_size, bool)) for t in range(FRAMES)],
    )
    tracklets = build_tracklets(exact, TrackletConfig(score_threshold={"pedestrian": 0.0}))
    return scene, exact, tracklets, fuse(exact, tracklets)


def test_one_tracklet_with_every_pair_fitted(fused):
    scene, seq, tracklets, motions = fused
    assert len(tracklets) == 1 and len(tracklets[0].frames) == FRAMES
    motion = motions[tracklets[0].id]
    assert motion.xi.shape == (FRAMES - 1, 3) and motion.valid.all()
    assert np.all(motion.num_points >= 50) and np.all(motion.num_points <= 200)
    assert np.all(motion.rms < 0.05)  # exact inputs: only pixel rounding of the flow remains


def assert_moves_the_box(scene, motion, turn_tolerance):
    """Every fitted pair moves the car's box centre as the scene does (5 cm) and turns it alike."""
    for i in range(FRAMES - 1):
        a, b = scene.boxes[i][0], scene.boxes[i + 1][0]
        moved = np.asarray(SE2.exp(motion.xi[i]).apply(np.array(a.location)))
        np.testing.assert_allclose(moved[[0, 2]], np.array(b.location)[[0, 2]], atol=0.05)
        # KITTI's rotation_y turns the other way round than the bird's-eye theta
        assert motion.xi[i, 2] == pytest.approx(-(b.rotation_y - a.rotation_y), abs=turn_tolerance)


def test_fitted_motion_moves_the_box_as_the_scene_does(fused):
    scene, seq, tracklets, motions = fused
    assert_moves_the_box(scene, motions[tracklets[0].id], turn_tolerance=0.01)


def test_object_centric_reconstruction_is_tight(fused):
    scene, seq, tracklets, motions = fused
    motion = motions[tracklets[0].id]
    box = scene.boxes[0][0]  # the reference frame's box (camera = world here)
    h, w, l = box.dimensions
    half = np.array([l / 2, h / 2, w / 2])
    for points in object_centric_points(motion, reference=0):
        local = box.to_local(points) - np.array([0.0, -h / 2, 0.0])
        surface_distance = np.max(np.abs(local) - half, axis=1)  # 0 on the surface, < 0 inside
        assert np.all(np.abs(surface_distance) < 0.2)
    world = np.concatenate(motion.points)
    assert np.ptp(world[:, 2]) > 3.0  # in the world the same points spread along the path


def test_centres_and_their_covariances(fused):
    scene, seq, tracklets, motions = fused
    motion = motions[tracklets[0].id]
    assert np.all(np.isfinite(motion.centres))
    cov = motion.centre_covariance
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    depth_sd = np.sqrt(cov[:, 2, 2])
    assert depth_sd[-1] > depth_sd[0]  # the car drives away: depth uncertainty grows


def test_sparse_depth_still_gives_motions(fused):
    scene, seq, tracklets, _ = fused
    rng = np.random.default_rng(0)
    sparse = []
    for t in range(FRAMES):
        d = seq.depth(t)
        keep = rng.uniform(size=d.valid.shape) < 0.3
        sparse.append(Depth(np.where(keep, d.depth, 0).astype(np.float32), keep))
    seq_sparse = Sequence.from_arrays("turn", seq.calib, seq.poses, seq.image_size,
                                      detections=[seq.detections(t) for t in range(FRAMES)],
                                      flow_forward=[seq.flow_forward(t) for t in range(FRAMES)], depth=sparse)
    motion = fuse(seq_sparse, tracklets, FusionConfig())[tracklets[0].id]
    assert motion.valid.all() and np.all(motion.num_points < 200)
    assert_moves_the_box(scene, motion, turn_tolerance=0.02)  # the sparse points still move the box


def test_stereo_weighted_fits_move_the_box_too(fused):
    scene, seq, tracklets, plain = fused
    motion = fuse(seq, tracklets, FusionConfig(point_weighting="stereo"))[tracklets[0].id]
    assert motion.valid.all()
    assert_moves_the_box(scene, motion, turn_tolerance=0.02)
    # exact depth: the whitened residuals are far below the stereo noise they are scaled by
    assert np.all(np.isfinite(motion.reduced_chi2)) and np.all(motion.reduced_chi2 < 0.1)
    assert np.all(plain[tracklets[0].id].reduced_chi2 < 0.05 ** 2 * 2)  # plain: squared metres


def test_an_unknown_point_weighting_is_refused():
    # refused when the configuration is built, before any work
    with pytest.raises(ValueError, match="point_weighting must be one of 'none', 'stereo', got 'lidar'"):
        FusionConfig(point_weighting="lidar")


def test_the_chunked_filter_on_its_worker_scores_each_set_as_alone():
    # more sets than two chunks, some too small to be scored, in an arbitrary order
    rng = np.random.default_rng(4)
    config = FusionConfig()
    sizes = rng.choice([40, 101, 150, 200], size=2 * LOF_CHUNK + 9)
    pairs = [PairToFit(None, 0, p, p + rng.normal(0, 0.05, p.shape)) for p in (rng.normal(0, 1, (n, 3)) for n in sizes)]
    _, src, dst, inliers = gather_and_filter(pairs, config)
    assert len(src) % 256 == 0
    want_src, want_dst, valid = pad_point_sets([(p.points_t, p.points_u) for p in pairs], len(pairs), config.max_points)
    want = np.asarray(lof_inlier_mask(want_src, want_dst, valid, **config.lof.keywords()))
    np.testing.assert_array_equal(inliers[: len(pairs)], want)
    assert not inliers[len(pairs):].any()
    small = sizes <= config.lof.min_points
    assert small.any() and (inliers[: len(pairs)][small].sum(1) == sizes[small]).all()  # small sets keep all


def counting_depth_reads(seq):
    """The same sequence, and a Counter of how often each frame's depth is asked of its source."""
    from collections import Counter

    reads = Counter()

    class Counting:
        def __getattr__(self, name):
            return getattr(seq.source, name)

        def depth(self, t):
            reads[t] += 1
            return seq.source.depth(t)

    return Sequence(seq.name, seq.num_frames, seq.image_size, seq.calib, seq.poses, Counting()), reads


def test_fusion_reads_each_frames_depth_once_also_for_one_frame_tracklets(fused):
    from motsfusion_jax.tracking.records import Tracklet

    _, seq, tracklets, motions = fused
    counted, reads = counting_depth_reads(seq)
    whole = tracklets[0]
    blob = Tracklet(whole.id + 1, whole.class_id)  # a one-frame tracklet early in the sequence
    for field in ("frames", "boxes", "scores", "detections", "masks"):
        getattr(blob, field).append(getattr(whole, field)[2])
    out = fuse(counted, [whole, blob])
    assert set(reads.values()) == {1} and len(reads) == FRAMES  # more frames than the sequence keeps decoded
    assert len(out[blob.id].points[0]) > 0
    np.testing.assert_array_equal(out[whole.id].xi, motions[whole.id].xi)


def test_world_points_use_two_call_sizes_and_equal_one_unpadded_call(monkeypatch):
    from motsfusion_jax.core import pixels_to_world
    from motsfusion_jax.tracking import geometry as fusion

    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 0, 3] = [0.0, 1.0, 2.0]  # a different pose per frame
    seq = Sequence.from_arrays("d", SYNTH_CALIB, poses, (60, 1200),
                               depth=[Depth(np.full((60, 1200), 10.0 + t, np.float32), np.ones((60, 1200), bool)) for t in range(3)])
    sizes = []
    monkeypatch.setattr(fusion, "pixels_to_world", lambda uv, *rest: sizes.append(len(uv)) or pixels_to_world(uv, *rest))
    rng = np.random.default_rng(3)
    for n in (10, 5000, 70000):
        frames = [0, 2, 1]
        pixels = [np.sort(rng.choice(60 * 1200, size=n, replace=False)) for _ in frames]
        got = fusion.world_points_of(seq, frames, pixels)
        for t, px, (world, ok) in zip(frames, pixels, got):
            cols, rows = np.divmod(px, 60)
            want = pixels_to_world(np.stack([cols, rows], -1).astype(np.float32), np.full(len(px), 10.0 + t, np.float32),
                                   seq.calib.K.astype(np.float32), seq.poses[t].astype(np.float32))
            np.testing.assert_array_equal(world, np.asarray(want, np.float64))
            assert ok.all()
    assert set(sizes) == set(fusion.WORLD_CALL_POINTS)


@pytest.mark.slow
def test_stages_1_and_3_together_equal_them_in_turn_and_read_each_depth_map_once():
    from motsfusion_jax.scenes import synth_street
    from motsfusion_jax.tracking.pipeline import fuse_with_tracklets

    memory = generate(synth_street(seed=1, num_frames=30), SensorConfig())[0].in_memory()
    counted, reads = counting_depth_reads(memory)
    config = TrackletConfig()
    apart = build_tracklets(memory, config)
    apart_motions = fuse(memory, apart, FusionConfig())
    together, motions, first, third = fuse_with_tracklets(counted, config, FusionConfig())
    assert set(reads.values()) == {1} and len(reads) == memory.num_frames  # stage 1's read of a frame serves fusion too
    assert first > 0 and third > 0
    assert any(len(tr.frames) == 1 for tr in apart) and len(apart) > 10
    assert [(tr.id, tr.class_id, tr.frames, tr.masks) for tr in together] == [(tr.id, tr.class_id, tr.frames, tr.masks) for tr in apart]
    assert motions.keys() == apart_motions.keys()
    for k, mo in motions.items():
        other = apart_motions[k]
        for name in ("xi", "valid", "centres", "cumulative", "covariance", "centre_covariance"):
            np.testing.assert_array_equal(getattr(mo, name), getattr(other, name), err_msg=f"{k} {name}")
        for a, b in zip(mo.points, other.points):
            np.testing.assert_array_equal(a, b)
