"""3D detections as a detector writes them, one KITTI object file per frame (``detections/NAME/SEQ/FRAME.txt``),
and sequences without poses: read, checked by file and line, tracked as the per-sequence PointRCNN files are."""

import math
import re
import shutil

import numpy as np
import pytest
from test_boxes import write_box_folder

from motsfusion_jax.front.cli import main
from motsfusion_jax.host.errors import FormatError
from motsfusion_jax.host.formats.kitti import read_kitti_objects, read_pointrcnn, write_kitti_objects
from motsfusion_jax.host.sequence import Sequence, scores_as_logits
from motsfusion_jax.host.validate import sequence_names, validate

LINE = "Car 0 0 -1.57 10 20 30 40 1.5 1.6 3.9 2.0 1.6 12.0 -1.57 0.9"


def per_frame(root, name="road", detector="mydet", probabilities=False):
    """Move the folder's PointRCNN files into per-frame KITTI object files (logits, or their probabilities)."""
    found = [d for cls in ("Car", "Pedestrian") for d in read_pointrcnn(root / "detections" / "pointrcnn" / cls / f"{name}.txt")]
    shutil.rmtree(root / "detections" / "pointrcnn")
    if probabilities:
        found = [d.__class__(**{**d.__dict__, "score": 1 / (1 + math.exp(-d.score))}) for d in found]
    for t in range(max(d.frame for d in found) + 1):
        write_kitti_objects(root / "detections" / detector / name / f"{t:06d}.txt", [d for d in found if d.frame == t])


def test_a_kitti_object_file_is_read_with_its_frame_from_the_name(tmp_path):
    path = tmp_path / "000007.txt"
    path.write_text(LINE + "\nVan 0 0 0.0 1 2 3 4 2.0 1.8 5.0 1.0 1.6 20.0 0.0 0.5\n"
                    "Pedestrian 0 0 0.0 1 2 3 4 1.7 0.6 0.8 -1.0 1.6 9.0 0.3 0.4\n")
    found = read_kitti_objects(path)
    assert [(d.frame, d.class_id) for d in found] == [(7, 2), (7, 1)]  # the van is checked and left out
    assert found[0].dimensions == (1.5, 1.6, 3.9) and found[0].location == (2.0, 1.6, 12.0) and found[0].score == 0.9


@pytest.mark.parametrize("line, message", [
    ("Car 0 0 -1.57 10 20 30 40 1.5 1.6 3.9 2.0 1.6 12.0 -1.57", "no score: a detection line has 16 columns"),
    ("Car 0 0 -1.57 10 20 30 40 1.5 1.6 3.9 2.0 1.6", "expected 16 columns"),
    ("Car 0 0 -1.57 10 20 30 40 nan 1.6 3.9 2.0 1.6 12.0 -1.57 0.9", "column 9 (h) must be finite"),
    ("Car 0 0 -1.57 10 20 30 40 1.5 -1.6 3.9 2.0 1.6 12.0 -1.57 0.9", "column 10 (w, metres) must be in (0, 30]"),
    ("Car 0 0 -1.57 10 20 30 40 1.5 1.6 3.9 2.0 1.6 -12.0 -1.57 0.9", "column 14 (z, metres) must be positive"),
    ("Auto 0 0 -1.57 10 20 30 40 1.5 1.6 3.9 2.0 1.6 12.0 -1.57 0.9", "column 1 (type) must be one of"),
    ("Car 0 0 -1.57 30 20 10 40 1.5 1.6 3.9 2.0 1.6 12.0 -1.57 0.9", "x1 <= x2"),
])
def test_a_bad_detection_line_is_named_by_file_and_line_and_nothing_is_tracked(tmp_path, capsys, line, message):
    write_box_folder(tmp_path)
    per_frame(tmp_path)
    path = tmp_path / "detections" / "mydet" / "road" / "000005.txt"
    path.write_text(path.read_text() + line + "\n")
    with pytest.raises(FormatError, match=re.escape(message)) as err:
        read_kitti_objects(path)
    assert err.value.line == 4
    assert [str(p) for p in validate([tmp_path]).problems] == [f"{path}:4: {err.value.message}"]
    assert main(["track", "--seq-root", str(tmp_path), "--boxes-out", str(tmp_path / "b")]) == 2
    assert f"{path}:4: " in capsys.readouterr().err and not (tmp_path / "b").exists()


@pytest.mark.parametrize("name, message", [("frame7.txt", "must be named by its frame number"),
                                           ("000030.txt", "frame 30 is outside the sequence (frames 0..23)")])
def test_a_frame_file_named_wrong_or_outside_the_sequence_is_refused(tmp_path, capsys, name, message):
    write_box_folder(tmp_path)
    per_frame(tmp_path)
    (tmp_path / "detections" / "mydet" / "road" / name).write_text(LINE + "\n")
    assert main(["track", "--seq-root", str(tmp_path), "--boxes-out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert message in err and name in err and not (tmp_path / "b").exists()


def test_per_frame_files_track_as_the_per_sequence_files_do(tmp_path):
    for kind in ("sequence", "logits", "probabilities"):
        write_box_folder(tmp_path / kind, noise=0.1)
        if kind != "sequence":
            per_frame(tmp_path / kind, probabilities=kind == "probabilities")
        assert sequence_names(tmp_path / kind) == ["road"]
        assert main(["track", "--seq-root", str(tmp_path / kind), "--boxes-out", str(tmp_path / f"out-{kind}")]) == 0
    reference = (tmp_path / "out-sequence" / "road.txt").read_text()
    assert reference and (tmp_path / "out-logits" / "road.txt").read_text() == reference

    def rows(text):  # the scores come back from probabilities through a logit: equal to rounding
        return [[float(v) if i > 2 else v for i, v in enumerate(line.split())] for line in text.splitlines()]

    got, want = rows((tmp_path / "out-probabilities" / "road.txt").read_text()), rows(reference)
    assert [r[:3] for r in got] == [r[:3] for r in want]
    np.testing.assert_allclose([r[3:] for r in got], [r[3:] for r in want], rtol=1e-9, atol=1e-9)


def test_scores_in_zero_one_are_probabilities_and_any_other_says_logits():
    found = read_pointrcnn_like([0.5, 0.9])
    assert np.allclose([d.score for d in scores_as_logits(found)], [0.0, math.log(9)])
    assert [d.score for d in scores_as_logits(read_pointrcnn_like([0.5, 3.0]))] == [0.5, 3.0]


def read_pointrcnn_like(scores):
    from motsfusion_jax.host.formats.kitti import PointRcnnDetection

    return [PointRcnnDetection(0, 2, (0, 0, 1, 1), s, (1.5, 1.6, 3.9), (0, 1.6, 10.0), 0.0, 0.0) for s in scores]


def test_a_sequence_without_poses_is_tracked_in_the_camera_frame_with_a_warning(tmp_path, capsys):
    write_box_folder(tmp_path)
    per_frame(tmp_path)
    (tmp_path / "poses" / "road.txt").unlink()
    seq = Sequence.load(tmp_path, "road")
    assert seq.num_frames == 24 and np.array_equal(seq.poses, np.tile(np.eye(4), (24, 1, 1)))
    assert validate([tmp_path]).ok
    assert main(["track", "--seq-root", str(tmp_path), "--boxes-out", str(tmp_path / "b")]) == 0
    err = capsys.readouterr().err
    assert err.count("warning:") == 1 and "road: no poses/SEQ.txt, so tracked in the camera frame" in err
    assert (tmp_path / "b" / "road.txt").read_text()
    assert main(["eval", "--boxes", "--3d", "--gt", str(tmp_path), "--results", str(tmp_path / "b")]) == 0
    assert "sAMOTA" in capsys.readouterr().out


def test_two_sources_of_3d_detections_are_refused(tmp_path, capsys):
    write_box_folder(tmp_path)
    shutil.copytree(tmp_path, tmp_path / "copy")
    per_frame(tmp_path / "copy")
    shutil.copytree(tmp_path / "copy" / "detections" / "mydet", tmp_path / "detections" / "mydet")
    assert main(["track", "--seq-root", str(tmp_path), "--boxes-out", str(tmp_path / "b")]) == 2
    assert "per-frame detections here and PointRCNN's per-sequence files" in capsys.readouterr().err
