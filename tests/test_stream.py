"""The streaming tracker: frames in as plain arrays, the online mode's records out, frame by frame."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from motsfusion_jax import OnlineTracker
from motsfusion_jax.host.formats.mots import mots_text
from motsfusion_jax.host.sequence import Tracks
from motsfusion_jax.scenes import SensorConfig, generate, synth_street, write_sequence
from motsfusion_jax.tracking import load_config, track_sequence
from motsfusion_jax.tracking.config import PerClass

ROOT = Path(__file__).resolve().parents[1]
FRAMES = 40


def frame_arrays(seq, t: int) -> tuple[tuple, dict]:
    """``step``'s arguments for frame t of a sequence, as plain arrays (NaN where a depth or flow is unknown)."""
    dets, depth = seq.detections(t), seq.depth(t)
    flow = seq.flow_forward(t - 1) if t > 0 else None
    back = seq.flow_backward(t) if t > 0 else None
    nan_where = lambda f: None if f is None else np.where(f.valid[..., None], f.uv, np.nan)
    return (list(dets.masks), dets.class_ids, dets.scores, seq.poses[t]), {
        "boxes": dets.boxes, "depth": None if depth is None else np.where(depth.valid, depth.depth, np.nan),
        "flow": nan_where(flow), "flow_backward": nan_where(back)}


@pytest.fixture(scope="module")
def street():
    """The street, its flow unknown in a few bands (the rendered flow is known everywhere): the trackers must
    read unknown flow as the stream's NaN says it."""
    from motsfusion_jax.host.sequence import Flow, Sequence

    seq = generate(synth_street(num_frames=FRAMES), SensorConfig())[0].in_memory()
    h, w = seq.image_size
    known = (np.arange(h)[:, None] % 40 >= 6) & (np.arange(w)[None, :] % 90 >= 10)
    holes = lambda f: None if f is None else Flow(np.where((f.valid & known)[..., None], f.uv, 0).astype(np.float32), f.valid & known)
    n = seq.num_frames
    return Sequence.from_arrays(seq.name, seq.calib, seq.poses, seq.image_size, detections=[seq.detections(t) for t in range(n)],
                                flow_forward=[holes(seq.flow_forward(t)) for t in range(n)],
                                flow_backward=[holes(seq.flow_backward(t)) for t in range(n)], depth=[seq.depth(t) for t in range(n)])


@pytest.mark.slow
def test_the_stream_reports_what_the_online_mode_does_frame_by_frame(street):
    # every rule of the output policy at work: a minimum mask area (pedestrians; the cars keep their small far
    # masks, one of which starts a track from its first frame though its fused points give no centre) and an
    # entry model (pedestrians), which reads each detection's own mask's pixels against what it kept of them
    configs = load_config(None).replace(confirmation={"min_mask_area": PerClass(0, 300),
                                                      "entry_model": PerClass((), (-7.0, 0.0, 3.0, 2.5, 0.0, 0.0, 0.3))})
    batch = track_sequence(street, "online", configs)
    unjudged = dataclasses.replace(configs.confirmation, entry_model=PerClass((), (50.0,) + (0.0,) * 6))  # keeps every entry
    assert len(batch.tracks.records) < len(track_sequence(street, "online", configs.replace(confirmation=unjudged)).tracks.records)
    tracker = OnlineTracker(street.calib, street.image_size, configs, name=street.name)
    records, seen, buffers = [], [], {}
    for t in range(street.num_frames):
        args, kwargs = frame_arrays(street, t)
        for name in ("depth", "flow", "flow_backward"):  # one buffer per input, refilled every frame, as a program's
            if kwargs[name] is not None:
                buffer = buffers.setdefault(name, np.empty_like(kwargs[name]))
                np.copyto(buffer, kwargs[name])
                kwargs[name] = buffer
        out = tracker.step(*args, **kwargs)
        assert all(r.frame <= t - tracker.delay for r in out)  # a frame is reported once d more are seen
        seen += sorted({r.frame for r in out})
        records += out
    records += tracker.finish()
    assert tracker.delay >= 1 and seen == sorted(seen)
    expected = mots_text(batch.tracks.to_mots_records())
    assert mots_text(Tracks(street.name, FRAMES, tuple(records)).to_mots_records()) == expected
    assert len(expected.splitlines()) > 100 and batch.recovered  # the street has merges and fills to get right
    with pytest.raises(ValueError, match="frame 40: the tracker has finished"):
        tracker.step(*frame_arrays(street, 0)[0])


KITTI = ROOT.parent / "shared" / "kitti"


def _example_and_track(root: Path, name: str, out: Path, flag: str) -> tuple[bytes, bytes]:
    """What ``examples/online_stream.py`` writes for a sequence, and what ``track --mode online`` writes (``flag``:
    ``--out`` for KITTI MOTS files, ``--boxes-out`` for KITTI tracking files)."""
    from motsfusion_jax.front.cli import main

    assert main(["track", "--seq-root", str(root), flag, str(out / "track"), "--mode", "online", "--workers", "1"]) == 0
    done = subprocess.run([sys.executable, str(ROOT / "examples" / "online_stream.py"), str(root), name, str(out / "stream")],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return (out / "stream" / f"{name}.txt").read_bytes(), (out / "track" / f"{name}.txt").read_bytes()


@pytest.mark.slow
def test_the_example_writes_the_file_track_writes_for_masks_with_depth(tmp_path):
    write_sequence(synth_street(num_frames=12), SensorConfig(), tmp_path / "data", progress=False)
    stream, track = _example_and_track(tmp_path / "data", "synth", tmp_path, "--out")
    assert stream == track and len(track.splitlines()) > 20


@pytest.mark.slow
def test_the_example_writes_the_file_track_writes_for_3d_boxes_alone(tmp_path):
    from test_boxes import write_box_folder

    write_box_folder(tmp_path / "data")
    stream, track = _example_and_track(tmp_path / "data", "road", tmp_path, "--boxes-out")
    assert stream == track and len(track.splitlines()) > 20
    assert all(float(line.split()[15]) > 0 for line in track.decode().splitlines())  # every record carries its 3D box


@pytest.mark.slow
@pytest.mark.skipif(not (KITTI / "detections" / "pointrcnn").is_dir(), reason=f"real KITTI files not found at {KITTI}")
def test_the_example_writes_the_file_track_writes_for_masks_with_3d_boxes(tmp_path, capsys):
    from motsfusion_jax.scenes import replay_kitti

    write_sequence(replay_kitti(KITTI, "0012", frames=(0, 40)), SensorConfig(detections="pointrcnn"), tmp_path / "data",
                   kitti_root=KITTI, progress=False)
    stream, track = _example_and_track(tmp_path / "data", "0012", tmp_path, "--out")
    assert stream == track and len(track.splitlines()) > 20
    said = capsys.readouterr().err  # every input is there: the note gives auto's reason, not a missing input
    assert 'evidence = "auto" takes a 3D detector\'s boxes' in said and "they lack" not in said


def test_a_stream_of_3d_boxes_alone_reports_tracks_with_their_boxes():
    """The docs' example: a car driving away, missed for three frames, is one track, its boxes in KITTI's frame."""
    from motsfusion_jax.scenes.synth import SYNTH_CALIB

    tracker = OnlineTracker(SYNTH_CALIB, (375, 1242))
    records = []
    for t in range(30):
        n = 0 if 12 <= t <= 14 else 1
        car = np.array([[1.6, 1.7, 4.0, 2.0, 1.65, 12.0 + 0.8 * t, -np.pi / 2]])[:n]
        records += tracker.step(boxes3d=car, class_ids=np.ones(n, int), scores=np.full(n, 0.99), pose=np.eye(4))
    records += tracker.finish()
    assert tracker.evidence == "boxes" and {r.track_id for r in records} == {1}
    detected = [r for r in records if r.score > 0]
    assert [r.frame for r in detected] == [t for t in range(30) if not 12 <= t <= 14]
    for r in detected:  # as given: KITTI's reference frame
        np.testing.assert_allclose(r.box3d[3:6], [2.0, 1.65, 12.0 + 0.8 * r.frame], atol=1e-9)
        assert r.rle is None and 0 <= r.box[0] < r.box[2] <= 1242
    with pytest.raises(ValueError, match="frame 30: the tracker has finished"):
        tracker.step(boxes3d=car, class_ids=[1], scores=[0.99], pose=np.eye(4))
    fresh = OnlineTracker(SYNTH_CALIB, (375, 1242))
    fresh.step(boxes3d=car, class_ids=[1], scores=[0.99], pose=np.eye(4))
    with pytest.raises(ValueError, match="frame 1: every frame gives what the first gave"):
        fresh.step(["not rle"], [1], [0.99], np.eye(4))


@pytest.mark.parametrize("size, message", [
    ((1242, 375), r"image_size must be \(height, width\): .* give image_size=\(375, 1242\)"),
    ((375.5, 1242), r"two positive integers; got \(375.5, 1242\)"),
    ((0, 1242), "two positive integers"),
    ((375,), "two positive integers"),
])
def test_an_image_size_in_the_wrong_order_or_of_bad_numbers_is_refused(size, message):
    from motsfusion_jax.scenes.synth import SYNTH_CALIB

    with pytest.raises(ValueError, match=message):
        OnlineTracker(SYNTH_CALIB, size)


@pytest.mark.parametrize("change, message", [
    (lambda a, k, h, w: ((np.zeros((len(a[1]), h, w + 1), bool),) + a[1:], k), r"frame 0: masks must be a \(\d+, 375, 1242\) boolean array"),
    (lambda a, k, h, w: ((["not rle"] * len(a[1]),) + a[1:], k), r"frame 0: masks\[0\] is not an RLE of a 375x1242 mask"),
    (lambda a, k, h, w: ((a[0], a[1].astype(float) + 0.5) + a[2:], k), "frame 0: class_ids must be a 1-D array of integers"),
    (lambda a, k, h, w: (a[:2] + (a[2][:-1],) + a[3:], k), r"frame 0: scores must be \d+ finite numbers"),
    (lambda a, k, h, w: (a[:3] + (np.full((4, 4), np.nan),), k), "frame 0: pose must be a finite"),
    (lambda a, k, h, w: (a[:3] + (np.eye(4) * 2,), k), "frame 0: pose's 3x3 block is not a rotation"),
    (lambda a, k, h, w: (a, {**k, "depth": np.zeros((h, w // 2))}), r"frame 0: depth must be a \(375, 1242\) float array"),
    (lambda a, k, h, w: (a, {**k, "flow": np.zeros((h, w, 2))}), "frame 0: the first frame has no previous frame for flow"),
    (lambda a, k, h, w: (a, {**k, "disparity": np.ones((h, w))}), "frame 0: give depth or disparity, not both"),
])
def test_bad_arrays_are_one_value_error_naming_the_argument_and_the_frame(street, change, message):
    tracker = OnlineTracker(street.calib, street.image_size)
    args, kwargs = frame_arrays(street, 0)
    args, kwargs = change(tuple(args), kwargs, *street.image_size)
    with pytest.raises(ValueError, match=message):
        tracker.step(*args, **kwargs)


def test_boolean_masks_and_disparity_are_the_same_frame(street):
    h, w = street.image_size
    from motsfusion_jax.host.rle import decode_rle

    a, b = OnlineTracker(street.calib, street.image_size), OnlineTracker(street.calib, street.image_size)
    for t in range(6):
        args, kwargs = frame_arrays(street, t)
        masks = np.stack([decode_rle(m, h, w) for m in args[0]]) if args[0] else np.zeros((0, h, w), bool)
        depth = kwargs.pop("depth")
        disparity = np.where(np.isfinite(depth), street.calib.focal * street.calib.baseline / np.where(np.isfinite(depth), depth, 1), 0.0)
        got_a = a.step(*args, depth=depth, **kwargs)
        got_b = b.step(masks, *args[1:], disparity=disparity, **kwargs)
        assert [(r.frame, r.track_id, r.rle) for r in got_a] == [(r.frame, r.track_id, r.rle) for r in got_b]


@pytest.mark.slow
def test_a_sequence_of_nan_marked_depth_and_flow_tracks_as_its_dense_form(street):
    from motsfusion_jax.host.sequence import Depth, Flow, Sequence

    n = street.num_frames
    flow = lambda f: None if f is None else Flow.marked(np.where(f.valid[..., None], f.uv, np.nan))
    marked = Sequence.from_arrays(street.name, street.calib, street.poses, street.image_size,
                                  detections=[street.detections(t) for t in range(n)],
                                  flow_forward=[flow(street.flow_forward(t)) for t in range(n)],
                                  flow_backward=[flow(street.flow_backward(t)) for t in range(n)],
                                  depth=[Depth.marked(np.where(street.depth(t).valid, street.depth(t).depth, np.nan)) for t in range(n)])
    full = track_sequence(street, "full")
    assert full.recovered  # recovery reads depth and flow windows too
    assert mots_text(track_sequence(marked, "full").tracks.to_mots_records()) == mots_text(full.tracks.to_mots_records())


def test_3d_boxes_alone_stream_without_poses_in_the_camera_frame():
    """pose=None in every frame is the camera frame (identity poses, as `track` does a folder without poses);
    a pose in some frames and not in others is refused."""
    from motsfusion_jax.scenes.synth import SYNTH_CALIB

    def run(pose):
        tracker = OnlineTracker(SYNTH_CALIB, (375, 1242))
        out = []
        for t in range(20):
            car = np.array([[1.6, 1.7, 4.0, 2.0, 1.65, 12.0 + 0.8 * t, -np.pi / 2]])
            out += tracker.step(boxes3d=car, class_ids=[1], scores=[0.99], pose=pose)
        return [(r.frame, r.track_id, tuple(r.box3d)) for r in out + tracker.finish()]

    assert run(None) == run(np.eye(4)) and len(run(None)) == 20
    tracker = OnlineTracker(SYNTH_CALIB, (375, 1242))
    tracker.step(boxes3d=np.array([[1.6, 1.7, 4.0, 2.0, 1.65, 12.0, -np.pi / 2]]), class_ids=[1], scores=[0.99])
    with pytest.raises(ValueError, match="frame 1: pose is needed in every frame or in none"):
        tracker.step(boxes3d=np.array([[1.6, 1.7, 4.0, 2.0, 1.65, 12.8, -np.pi / 2]]), class_ids=[1], scores=[0.99], pose=np.eye(4))
    with pytest.raises(ValueError, match="frame 0: pose is needed"):
        OnlineTracker(SYNTH_CALIB, (375, 1242)).step(np.zeros((0, 375, 1242), bool), [], [])
