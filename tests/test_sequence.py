"""The Sequence model on folders and arrays, results, and the validator and its command."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from motsfusion_jax.host import FormatError
from motsfusion_jax.host.formats import (
    Calibration,
    DetectionRecord,
    TrackingLabel,
    instance_map_to_records,
    write_calibration,
    write_depth_npy,
    write_depth_png,
    write_detections_txt,
    write_disparity_png,
    write_kitti_flow_png,
    write_mots_txt,
    write_poses,
    write_tracking_labels,
)
from motsfusion_jax.host.rle import encode_mask
from motsfusion_jax.host.sequence import Depth, Detections, Sequence, TrackRecord, Tracks
from motsfusion_jax.host.validate import validate

KITTI = Path(__file__).resolve().parents[2] / "shared" / "kitti"
H, W, T = 10, 16, 3
P2 = np.array([[700.0, 0, 8, 0], [0, 700, 5, 0], [0, 0, 1, 0]])
P3 = P2.copy()
P3[0, 3] = -700 * 0.5
CALIB = Calibration(P2, P3)


def masks():
    ids = np.zeros((H, W), np.uint16)
    ids[2:5, 2:6] = 1001
    ids[6:9, 9:12] = 2001
    ids[0:2, 12:16] = 10000
    return ids


def make_folder(root: Path, name: str = "0007") -> Path:
    write_calibration(root / "calib" / f"{name}.txt", CALIB)
    write_poses(root / "poses" / f"{name}.txt", np.tile(np.eye(4), (T, 1, 1)))
    dets = [DetectionRecord(t, (2.0, 2.0, 6.0, 5.0), 0.9, 1, H, W, encode_mask(masks() == 1001)) for t in range(T)]
    dets.append(DetectionRecord(1, (9.0, 6.0, 12.0, 9.0), 0.8, 2, H, W, encode_mask(masks() == 2001)))
    write_detections_txt(root / "detections" / f"{name}.txt", dets)
    write_mots_txt(root / "instances_txt" / f"{name}.txt", [r for t in range(T) for r in instance_map_to_records(t, masks())])
    for t in range(T - 1):
        write_kitti_flow_png(root / "flow" / name / f"{t:06d}.png", np.full((H, W, 2), [1.0, -0.5]))
    write_depth_npy(root / "depth" / name / "000000.npz", np.full((H, W), 12.0))
    write_depth_png(root / "depth" / name / "000001.png", np.full((H, W), 20.0))
    write_disparity_png(root / "disparity" / name / "000002.png", np.full((H, W), 35.0), focal=700.0, baseline=0.5)
    write_tracking_labels(root / "label_02" / f"{name}.txt", [TrackingLabel(t, 0, "Car", 0.0, 0, 0.0, (2, 2, 6, 5), (1.5, 1.6, 3.9), (0, 1.6, 12), 0.0) for t in range(T)])
    return root


def test_load_reads_every_part_of_a_sequence_folder(tmp_path):
    seq = Sequence.load(make_folder(tmp_path), "0007")
    assert (seq.num_frames, seq.image_size) == (T, (H, W))
    assert seq.calib.baseline == pytest.approx(0.5)
    assert len(seq.detections(0)) == 1 and len(seq.detections(1)) == 2
    np.testing.assert_array_equal(seq.detections(1).class_ids, [1, 2])
    flow = seq.flow_forward(0)
    assert flow.valid.all() and np.allclose(flow.uv, [1.0, -0.5])
    assert seq.flow_forward(T - 1) is None and seq.flow_backward(1) is None
    assert np.allclose(seq.depth(0).depth, 12.0) and np.allclose(seq.depth(1).depth, 20.0)
    assert np.allclose(seq.depth(2).depth, 35.0, rtol=1e-3)  # from disparity with P2 / P3
    gt = seq.ground_truth(2)
    np.testing.assert_array_equal(gt.obj_ids, [1001, 2001])
    assert len(gt.ignore) == 1
    with pytest.raises(IndexError, match="frame 3 is outside sequence 0007"):
        seq.detections(3)


def test_loading_is_lazy_and_errors_name_the_file(tmp_path):
    root = make_folder(tmp_path)
    bad = root / "flow" / "0007" / "000001.png"
    bad.write_bytes(bad.read_bytes()[:30])
    seq = Sequence.load(root, "0007")  # calibration and poses only
    assert seq.flow_forward(0) is not None
    with pytest.raises(FormatError, match=r"000001\.png: truncated PNG"):
        seq.flow_forward(1)


def test_missing_required_files_are_named(tmp_path):
    root = make_folder(tmp_path)
    (root / "poses" / "0007.txt").unlink()
    with pytest.raises(FormatError, match=r"poses/0007\.txt: missing"):
        Sequence.load(root, "0007")


def test_sequence_from_arrays_needs_no_files():
    det = Detections.from_records([DetectionRecord(0, (2.0, 2.0, 6.0, 5.0), 0.9, 1, H, W, encode_mask(masks() == 1001))], (H, W))
    depth = Depth(np.full((H, W), 5.0, np.float32), np.ones((H, W), bool))
    seq = Sequence.from_arrays("mem", CALIB, np.tile(np.eye(4), (2, 1, 1)), (H, W), detections=[det, Detections.empty((H, W))], depth=[depth, None])
    assert len(seq.detections(0)) == 1 and len(seq.detections(1)) == 0
    assert seq.depth(1) is None and seq.ground_truth(0) is None
    with pytest.raises(ValueError, match="detections has 1 frames, poses 2"):
        Sequence.from_arrays("mem", CALIB, np.tile(np.eye(4), (2, 1, 1)), (H, W), detections=[det])


def test_tracks_round_trip_through_a_mots_result_file(tmp_path):
    rle = encode_mask(masks() == 1001)
    tracks = Tracks("0007", T, (TrackRecord(0, 5, 1, 1.0, (2.0, 2.0, 6.0, 5.0), rle, (H, W)), TrackRecord(2, 5, 1, 1.0, (2.0, 2.0, 6.0, 5.0), rle, (H, W))))
    tracks.write_mots(tmp_path / "0007.txt")
    back = Tracks.read_mots(tmp_path / "0007.txt", "0007", T, image_size=(H, W))
    assert back.records == tracks.records
    assert back.track_ids() == [5] and len(back.frame(1)) == 0


def test_validator_accepts_a_good_folder_and_pinpoints_problems(tmp_path):
    root = make_folder(tmp_path)
    report = validate([root])
    assert report.ok, [str(p) for p in report.problems]
    assert report.files_checked == 10  # 5 text files, 2 flow, 2 depth, 1 disparity

    labels = root / "label_02" / "0007.txt"
    labels.write_text(labels.read_text() + "5 0 Car 0 0 0 2 2 6 5 1.5 1.6 3.9 0 1.6 12 0\n")
    (root / "flow" / "0007" / "000009.png").write_bytes((root / "flow" / "0007" / "000000.png").read_bytes())
    gt = root / "instances_txt" / "0007.txt"
    gt.write_text(gt.read_text().replace(" 10 16 ", " 10 17 ", 1))
    problems = [str(p) for p in validate([root]).problems]
    assert any("label_02/0007.txt:4: labels reach frame 5, but" in p for p in problems)  # the first label past the poses
    assert any(p.endswith("000009.png: frame 9 is outside the sequence (frames 0..2)") for p in problems)
    assert any("instances_txt/0007.txt:1: mask size 10x17 differs from the sequence's image size 10x16" in p for p in problems)


def test_validate_command_exit_codes(tmp_path):
    root = make_folder(tmp_path)
    ok = subprocess.run([sys.executable, "-m", "motsfusion_jax", "validate", str(root)], capture_output=True, text=True)
    assert ok.returncode == 0 and ok.stdout == "" and "10 file(s) checked: valid" in ok.stderr
    (root / "poses" / "0007.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    bad = subprocess.run([sys.executable, "-m", "motsfusion_jax", "validate", str(root)], capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stdout.strip() == f"{root / 'poses' / '0007.txt'}:1: expected 12 columns for a pose (the row-major 3x4 camera-to-world matrix), got 11"


@pytest.mark.slow
@pytest.mark.skipif(not KITTI.is_dir(), reason=f"real KITTI files not found at {KITTI}")
def test_every_shared_kitti_file_validates_cleanly():
    report = validate([KITTI])
    assert report.ok, [str(p) for p in report.problems[:5]]
    assert report.files_checked == 12 * 6  # calib, poses, labels, three PointRCNN classes


def test_reading_ahead_gives_the_same_frames_in_a_bounded_window_and_raises_each_frames_error():
    from concurrent.futures import ThreadPoolExecutor

    from motsfusion_jax.host.sequence import _Ahead

    asked = []

    def read(t):
        asked.append(t)
        if t == 7:
            raise FormatError(f"{t:06d}.png", "broken")
        return t * 10

    with ThreadPoolExecutor(2) as pool:
        ahead = _Ahead(read, pool, num_frames=30)
        for t in range(7):
            assert ahead(t) == 10 * t
            assert len(ahead.futures) <= ahead.AHEAD + ahead.KEEP + 1
        with pytest.raises(FormatError, match="000007.png: broken"):
            ahead(7)
        assert ahead(8) == 80  # a broken frame does not stop the others
        for t in (25, 3, 20, 1):  # random access: still bounded
            assert ahead(t) == 10 * t
            assert len(ahead.futures) <= ahead.AHEAD + ahead.KEEP + 1
    assert set(asked) >= set(range(9)) and max(asked) < 30


def test_reading_ahead_follows_frames_asked_for_going_down():
    from concurrent.futures import ThreadPoolExecutor

    from motsfusion_jax.host.sequence import _Ahead

    asked = []
    with ThreadPoolExecutor(1) as pool:
        ahead = _Ahead(lambda t: asked.append(t) or t, pool, num_frames=30)
        for t in (20, 19, 18):
            assert ahead(t) == t
        pool.submit(lambda: None).result()  # what was queued before this has run
        assert {17, 16, 15} <= set(asked) and not set(asked) & {21, 22, 23}  # ahead of frame 18, going down
        assert len(ahead.futures) <= ahead.AHEAD + ahead.KEEP


def test_nan_marked_flow_and_depth_read_as_their_dense_forms():
    from motsfusion_jax.host.sequence import Flow

    rng = np.random.default_rng(3)
    uv = rng.normal(size=(5, 7, 2)).astype(np.float32)
    uv[1, 2, 0] = np.nan  # one channel unknown: the pixel is
    uv[3, 4] = np.inf
    z = rng.uniform(-1, 30, size=(5, 7))  # float64: read as float32
    z[0, 0], z[2, 3], z[4, 6] = np.nan, np.inf, 0.0
    flow, depth = Flow.marked(uv), Depth.marked(z)
    ok = np.isfinite(uv).all(-1)
    known = np.isfinite(z) & (z > 0)
    dense_flow = Flow(np.where(ok[..., None], uv, 0).astype(np.float32), ok)
    dense_depth = Depth(np.where(known, z, 0).astype(np.float32), known)
    at = np.array([0, 9, 25, 31, 34, 9])
    for marked, dense in ((flow, dense_flow), (depth, dense_depth)):
        for a, b in zip(marked.at(at), dense.at(at)):
            np.testing.assert_array_equal(a, b)
            assert a.dtype == b.dtype
        for a, b in zip(marked.window(1, 4, 2, 6), dense.window(1, 4, 2, 6)):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(flow.uv, dense_flow.uv)
    np.testing.assert_array_equal(flow.valid, ok)
    np.testing.assert_array_equal(depth.depth, dense_depth.depth)
    np.testing.assert_array_equal(depth.measured(), known)
    np.testing.assert_array_equal(dense_depth.measured(), known)
    assert not flow.at(np.array([9]))[1][0] and flow.at(np.array([9]))[0].tolist() == [[0.0, 0.0]]
