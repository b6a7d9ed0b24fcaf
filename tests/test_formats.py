"""Every file format: exact round trips on generated files, real KITTI files, clear errors."""

from pathlib import Path

import numpy as np
import pytest

from motsfusion_jax.host import FormatError
from motsfusion_jax.host.formats import (
    Calibration,
    DetectionRecord,
    PointRcnnDetection,
    SeqmapEntry,
    TrackingLabel,
    instance_map_to_records,
    read_calibration,
    read_depth,
    read_depth_png,
    read_detections_txt,
    read_disparity_png,
    read_flo,
    read_instance_png,
    read_kitti_flow_png,
    read_mots_txt,
    read_pointrcnn,
    read_poses,
    read_seqmap,
    read_tracking_labels,
    records_to_instance_map,
    write_calibration,
    write_depth_npy,
    write_depth_png,
    write_detections_txt,
    write_disparity_png,
    write_flo,
    write_instance_png,
    write_kitti_flow_png,
    write_mots_txt,
    write_pointrcnn,
    write_poses,
    write_seqmap,
    write_tracking_labels,
)
from motsfusion_jax.host.rle import encode_mask

KITTI = Path(__file__).resolve().parents[2] / "shared" / "kitti"
needs_kitti = pytest.mark.skipif(not KITTI.is_dir(), reason=f"real KITTI files not found at {KITTI}")
H, W = 12, 20


def instance_map():
    ids = np.zeros((H, W), np.uint16)
    ids[2:6, 3:9] = 1001  # a car
    ids[7:11, 12:15] = 2003  # a pedestrian
    ids[0:2, 16:20] = 10000  # an ignore region
    return ids


def calibration():
    P2 = np.array([[720.125, 0, 610.5, 45.03], [0, 720.125, 173.25, 0.21], [0, 0, 1, 0.0027]])
    P3 = P2.copy()
    P3[0, 3] = -338.7
    return Calibration(P2, P3, {"R_rect": np.eye(3), "Tr_velo_cam": np.arange(12.0).reshape(3, 4) / 7})


# ------------------------------------------------------------- round trips


def test_mots_text_round_trip(tmp_path):
    records = instance_map_to_records(0, instance_map()) + instance_map_to_records(4, instance_map()[::-1].copy())
    write_mots_txt(tmp_path / "gt.txt", records)
    back = read_mots_txt(tmp_path / "gt.txt", ground_truth=True, image_size=(H, W), num_frames=5)
    assert back == sorted(records, key=lambda r: r.frame)
    np.testing.assert_array_equal(records_to_instance_map([r for r in back if r.frame == 0], H, W), instance_map())


def test_instance_png_round_trip(tmp_path):
    write_instance_png(tmp_path / "000000.png", instance_map())
    np.testing.assert_array_equal(read_instance_png(tmp_path / "000000.png", image_size=(H, W)), instance_map())


def test_detections_round_trip(tmp_path):
    mask = np.zeros((H, W), bool)
    mask[3:7, 4:10] = True
    records = [
        DetectionRecord(0, (4.0, 3.0, 10.0, 7.0), 0.987654321, 1, H, W, encode_mask(mask)),
        DetectionRecord(2, (0.1, 0.2, 5.5, 9.25), 1e-05, 2, H, W, encode_mask(~mask)),
    ]
    write_detections_txt(tmp_path / "d.txt", records)
    assert read_detections_txt(tmp_path / "d.txt", image_size=(H, W)) == records


def test_tracking_labels_round_trip(tmp_path):
    labels = [
        TrackingLabel(0, 3, "Car", 0.0, 1, -1.5, (10.5, 20.25, 100.0, 80.0), (1.5, 1.6, 3.9), (1.0, 1.7, 20.0), 0.3),
        TrackingLabel(1, -1, "DontCare", -1.0, -1, -10.0, (1.0, 2.0, 3.0, 4.0), (-1000.0, -1000.0, -1000.0), (-10.0, -1.0, -1.0), -1.0),
    ]
    write_tracking_labels(tmp_path / "l.txt", labels)
    assert read_tracking_labels(tmp_path / "l.txt", results=False) == labels
    scored = [TrackingLabel(**{**lab.__dict__, "score": 0.75}) for lab in labels]
    write_tracking_labels(tmp_path / "r.txt", scored)
    assert read_tracking_labels(tmp_path / "r.txt", results=True) == scored
    assert labels[1].is_ignore and not labels[0].is_ignore


def test_calibration_round_trip(tmp_path):
    write_calibration(tmp_path / "c.txt", calibration())
    back = read_calibration(tmp_path / "c.txt")
    assert back == calibration()
    assert back.baseline == pytest.approx((45.03 + 338.7) / 720.125)
    np.testing.assert_array_equal(back.K, calibration().P2[:, :3])


def test_poses_round_trip(tmp_path):
    angles = np.linspace(0, 1, 5)
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 0, 0] = poses[:, 2, 2] = np.cos(angles)
    poses[:, 0, 2], poses[:, 2, 0] = np.sin(angles), -np.sin(angles)
    poses[:, :3, 3] = np.random.default_rng(0).normal(size=(5, 3)) * 30
    write_poses(tmp_path / "p.txt", poses)
    np.testing.assert_array_equal(read_poses(tmp_path / "p.txt"), poses)


def test_flo_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    flow = rng.normal(size=(H, W, 2)).astype(np.float32) * 20
    valid = rng.uniform(size=(H, W)) > 0.2
    write_flo(tmp_path / "f.flo", flow, valid)
    back, back_valid = read_flo(tmp_path / "f.flo")
    np.testing.assert_array_equal(back_valid, valid)
    np.testing.assert_array_equal(back[valid], flow[valid])


def test_kitti_flow_png_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    flow = np.round(rng.normal(size=(H, W, 2)) * 30 * 64) / 64  # KITTI stores 1/64 px steps
    valid = rng.uniform(size=(H, W)) > 0.3
    write_kitti_flow_png(tmp_path / "000000.png", flow, valid)
    back, back_valid = read_kitti_flow_png(tmp_path / "000000.png")
    np.testing.assert_array_equal(back_valid, valid)
    np.testing.assert_array_equal(back[valid], flow[valid].astype(np.float32))


def test_depth_formats_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    depth = np.round(rng.uniform(2, 80, size=(H, W)) * 256) / 256
    valid = rng.uniform(size=(H, W)) > 0.5  # sparse, like LiDAR
    write_depth_png(tmp_path / "d.png", depth, valid)
    back, back_valid = read_depth_png(tmp_path / "d.png")
    np.testing.assert_array_equal(back_valid, valid)
    np.testing.assert_array_equal(back[valid], depth[valid].astype(np.float32))
    for name in ("d.npy", "d.npz"):
        write_depth_npy(tmp_path / name, depth, valid)
        arr, arr_valid = read_depth(tmp_path / name)
        np.testing.assert_array_equal(arr_valid, valid)
        np.testing.assert_array_equal(arr[valid], depth[valid].astype(np.float32))


def test_disparity_png_converts_with_focal_and_baseline(tmp_path):
    f, b = 720.0, 0.54
    disparity = np.round(np.random.default_rng(4).uniform(1, 100, size=(H, W)) * 256) / 256
    depth = f * b / disparity
    write_disparity_png(tmp_path / "d.png", depth, focal=f, baseline=b)
    back, valid = read_disparity_png(tmp_path / "d.png", focal=f, baseline=b)
    assert valid.all()
    np.testing.assert_allclose(back, depth, rtol=1e-6)


def test_seqmap_and_pointrcnn_round_trip(tmp_path):
    entries = [SeqmapEntry("0001", 0, 446), SeqmapEntry("0019", 0, 1058)]
    write_seqmap(tmp_path / "s.seqmap", entries)
    assert read_seqmap(tmp_path / "s.seqmap") == entries
    dets = [PointRcnnDetection(0, 2, (300.5, 160.25, 450.0, 290.75), 7.5, (1.5, 1.6, 3.9), (-4.25, 1.75, 13.5), -2.0, -1.75)]
    write_pointrcnn(tmp_path / "p.txt", dets)
    assert read_pointrcnn(tmp_path / "p.txt") == dets


# ---------------------------------------------------------- the real files


@needs_kitti
def test_real_kitti_files_parse_with_consistent_frame_counts():
    names = sorted(p.stem for p in (KITTI / "label_02").glob("*.txt"))
    assert len(names) == 12
    for name in names:
        poses = read_poses(KITTI / "poses" / f"{name}.txt")
        labels = read_tracking_labels(KITTI / "label_02" / f"{name}.txt", results=False, num_frames=len(poses))
        assert max(lab.frame for lab in labels) + 1 == len(poses)
        np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)
        calib = read_calibration(KITTI / "calib" / f"{name}.txt")
        assert 0.5 < calib.baseline < 0.56 and calib.focal > 700
        for cls in ("Car", "Pedestrian", "Cyclist"):
            read_pointrcnn(KITTI / "detections" / "pointrcnn" / cls / f"{name}.txt", num_frames=len(poses))


# ------------------------------------------------------------- bad input


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


GOOD_RLE = encode_mask(instance_map() == 1001)


@pytest.mark.parametrize(
    "text, reader, message",
    [
        (f"0 1001 1 {H} {W}\n", lambda p: read_mots_txt(p), r":1: expected 6 columns"),
        (f"0 1001 x {H} {W} {GOOD_RLE}\n", lambda p: read_mots_txt(p), r":1: column 3 \(class_id\) must be an integer, got 'x'"),
        (f"0 1001 1 {H} {W + 1} {GOOD_RLE}\n", lambda p: read_mots_txt(p), r":1: RLE runs cover 240 pixels, but a 12x21 mask has 252"),
        (f"0 1001 1 {H} {W} {GOOD_RLE}\n", lambda p: read_mots_txt(p, image_size=(375, 1242)), r":1: mask size 12x20 differs from the sequence's image size 375x1242"),
        (f"0 1001 1 {H} {W} 0~~\n", lambda p: read_mots_txt(p), r":1: RLE string has character '~'"),
        (f"\n\n7 1001 1 {H} {W} {GOOD_RLE}\n", lambda p: read_mots_txt(p, num_frames=5), r":3: frame 7 is outside the sequence \(frames 0..4\)"),
        (f"0 1001 1 {H} {W} {GOOD_RLE}\n0 1001 1 {H} {W} {GOOD_RLE}\n", lambda p: read_mots_txt(p), r":2: object id 1001 appears twice in frame 0"),
        (f"0 1001 1 {H} {W} {GOOD_RLE}\n0 1002 1 {H} {W} {GOOD_RLE}\n", lambda p: read_mots_txt(p, ground_truth=True), r":2: mask of object 1002 overlaps another mask in frame 0"),
        (f"0 2001 1 {H} {W} {GOOD_RLE}\n", lambda p: read_mots_txt(p, ground_truth=True), r":1: ground-truth obj_id must be class_id \* 1000 \+ instance"),
        ("0 1 2 3 4 0.5 1 5 {}\n".format(GOOD_RLE), lambda p: read_detections_txt(p), r":1: expected 10 columns"),
        ("0 1 Car 0 0 0 1 2 3 4 1 1 1 1 1 1\n", lambda p: read_tracking_labels(p), r":1: expected 17 or 18 columns"),
        ("0 1 Bus 0 0 0 1 2 3 4 1 1 1 1 1 1 0\n", lambda p: read_tracking_labels(p), r":1: column 3 \(type\) must be one of"),
        ("0 1 Car 0 0 0 1 2 3 4 1 1 1 1 1 1 0\n0 1 Car 0 0 0 1 2 3 4 1 1 1 1 1 1 0\n", lambda p: read_tracking_labels(p), r":2: track id 1 appears twice in frame 0"),
        ("1 0 0 0 0 1 0 0 0 0 1 nan\n", lambda p: read_poses(p), r":1: column 12 \(pose\) must be finite, got 'nan'"),
        ("1 0 0 0 0 1 0 0 0 0 2 0\n", lambda p: read_poses(p), r":1: the 3x3 block is not a rotation"),
        ("1 0 0 0 0 1 0 0 0 0 1\n", lambda p: read_poses(p), r":1: expected 12 columns"),
        ("P2: 1 0 0 0 0 1 0 0 0 0 1 inf\nP3: 1 0 0 -1 0 1 0 0 0 0 1 0\n", lambda p: read_calibration(p), r":1: column 13 \(P2\) must be finite"),
        ("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n", lambda p: read_calibration(p), r": calibration has no P3"),
        ("P7: 1 0 0 0\n", lambda p: read_calibration(p), r":1: unknown calibration key 'P7:'"),
        ("0001 empty 000000\n", lambda p: read_seqmap(p), r":1: expected 4 columns"),
        ("0,9,1,2,3,4,5,6,7,8,9,10,11,12,13\n", lambda p: read_pointrcnn(p), r":1: column 2 \(class\) must be 1"),
    ],
)
def test_malformed_text_names_file_line_and_problem(tmp_path, text, reader, message):
    path = _write(tmp_path, "f.txt", text)
    with pytest.raises(FormatError, match=message) as info:
        reader(path)
    assert str(info.value).startswith(str(path))


def test_truncated_binary_files(tmp_path):
    write_instance_png(tmp_path / "ok.png", instance_map())
    data = (tmp_path / "ok.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) - 20])
    with pytest.raises(FormatError, match="truncated PNG"):
        read_instance_png(tmp_path / "cut.png")
    flipped = bytearray(data)
    flipped[40] ^= 0xFF
    (tmp_path / "flip.png").write_bytes(bytes(flipped))
    with pytest.raises(FormatError, match="CRC mismatch"):
        read_instance_png(tmp_path / "flip.png")
    write_flo(tmp_path / "ok.flo", np.zeros((H, W, 2), np.float32))
    (tmp_path / "cut.flo").write_bytes((tmp_path / "ok.flo").read_bytes()[:-4])
    with pytest.raises(FormatError, match=r"truncated or padded \.flo"):
        read_flo(tmp_path / "cut.flo")
    with pytest.raises(FormatError, match="expected a 3-channel uint16 PNG"):
        read_kitti_flow_png(tmp_path / "ok.png")
    with pytest.raises(FormatError, match="cannot read the file"):
        read_poses(tmp_path / "missing.txt")


def test_png_compression_level_changes_the_size_not_the_values(tmp_path):
    from motsfusion_jax.host.formats.dense import read_kitti_flow_png, write_kitti_flow_png

    rng = np.random.default_rng(0)
    flow = np.round(rng.normal(0, 5, (40, 60, 2)) * 64) / 64
    valid = rng.random((40, 60)) > 0.2
    sizes = {}
    for level in (None, 0, 9):
        path = tmp_path / f"{level}.png"
        write_kitti_flow_png(path, flow, valid, compression=level)
        back, ok = read_kitti_flow_png(path)
        np.testing.assert_array_equal(ok, valid)
        np.testing.assert_allclose(back[valid], flow[valid], atol=1 / 64)
        sizes[level] = path.stat().st_size
    assert sizes[0] > sizes[None] and sizes[0] > sizes[9]  # level 0 stores the rows uncompressed
    with pytest.raises(ValueError, match="0 .. 9"):
        write_kitti_flow_png(tmp_path / "x.png", flow, valid, compression=10)


def test_a_format_error_survives_a_worker_process():
    """Worker pools send errors back pickled: the caller must get the file, line and message."""
    import pickle

    err = pickle.loads(pickle.dumps(FormatError("seqs/0001.txt", "7 fields, expected 10", line=3)))
    assert (err.path, err.line, err.message, str(err)) == ("seqs/0001.txt", 3, "7 fields, expected 10",
                                                         "seqs/0001.txt:3: 7 fields, expected 10")
