"""No exception but FormatError escapes a reader, whatever bytes it is given.

Random bytes, and valid files mutated line by line or byte by byte.
"""

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from motsfusion_jax.host import FormatError
from motsfusion_jax.host.formats import (
    read_calibration,
    read_depth,
    read_depth_png,
    read_detections_txt,
    read_flo,
    read_instance_png,
    read_kitti_flow_png,
    read_kitti_objects,
    read_mots_txt,
    read_pointrcnn,
    read_poses,
    read_seqmap,
    read_tracking_labels,
    write_depth_npy,
    write_flo,
    write_instance_png,
    write_kitti_flow_png,
)
from motsfusion_jax.host.rle import encode_mask

ids = np.zeros((6, 8), np.uint16)
ids[1:3, 1:4], ids[4:6, 5:8] = 1001, 2002
RLE = encode_mask(ids == 1001)

VALID_TEXT = {
    "mots": (lambda p: read_mots_txt(p, ground_truth=True, image_size=(6, 8), num_frames=10), f"0 1001 1 6 8 {RLE}\n3 2002 2 6 8 {encode_mask(ids == 2002)}\n"),
    "detections": (lambda p: read_detections_txt(p, image_size=(6, 8)), f"0 1.0 1.0 4.0 3.0 0.9 1 6 8 {RLE}\n"),
    "labels": (lambda p: read_tracking_labels(p), "0 1 Car 0.0 0 -1.5 10.5 20.2 100.0 80.0 1.5 1.6 3.9 1.0 1.7 20.0 0.3\n1 -1 DontCare -1 -1 -10 1 2 3 4 -1000 -1000 -1000 -10 -1 -1 -1 0.5\n"),
    "calib": (lambda p: read_calibration(p), "P2: 720 0 610 45 0 720 173 0.2 0 0 1 0.003\nP3: 720 0 610 -343.8 0 720 173 2.2 0 0 1 0.003\nR_rect: 1 0 0 0 1 0 0 0 1\n"),
    "poses": (lambda p: read_poses(p), "1 0 0 0 0 1 0 0 0 0 1 0\n0.6 0 0.8 1.5 0 1 0 0.1 -0.8 0 0.6 2.5\n"),
    "seqmap": (lambda p: read_seqmap(p), "0001 empty 000000 000446\n0019 empty 000000 001058\n"),
    "pointrcnn": (lambda p: read_pointrcnn(p), "0,2,300.5,160.25,450.0,290.75,7.5,1.5,1.6,3.9,-4.25,1.75,13.5,-2.0,-1.75\n"),
    # a per-frame detection file: its frame is its name
    "kitti_objects": (lambda p: read_kitti_objects(_named_for_frame(p, 3), num_frames=10),
                      "Car 0 0 -1.57 300.5 160.25 450.0 290.75 1.5 1.6 3.9 -4.25 1.75 13.5 -2.0 0.93\n"
                      "Van 0 1 0.2 10 20 30 40 2.0 1.8 5.0 1.0 1.6 20.0 0.0 0.5\n"),
    # a tracker configuration (TOML): every mutation is named as the file's problem
    "config": (lambda p: _load_config(p), "[tracklets]\nscore_threshold = {car = 0.5, pedestrian = 0.8}\n[merging]\n"
               "threshold = {car = 3.0, pedestrian = 0.7}\nmotion_model = \"constant_turn\"\n[fusion.fit]\nrobust = \"huber\"\n"),
}


def _named_for_frame(path: Path, frame: int) -> Path:
    named = path.with_name(f"{frame:06d}.txt")
    path.replace(named)
    return named


def _load_config(path):
    from motsfusion_jax.tracking import load_config

    return load_config(path)


def only_format_errors(reader, path):
    try:
        reader(path)
    except FormatError:
        event("rejected with FormatError")
    else:
        event("accepted")


def mutate_text(text: str, data) -> str:
    lines = text.splitlines()
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(lines) - 1))
        fields = lines[i].split(" ") if " " in lines[i] else lines[i].split(",")
        op = data.draw(st.sampled_from(["drop_field", "dup_field", "replace_field", "insert_char", "drop_char", "dup_line", "drop_line"]))
        j = data.draw(st.integers(0, max(len(fields) - 1, 0)))
        if op == "drop_field" and len(fields) > 1:
            fields.pop(j)
        elif op == "dup_field":
            fields.insert(j, fields[j])
        elif op == "replace_field":
            fields[j] = data.draw(st.sampled_from(["nan", "inf", "-1", "1e999", "x", "", "9" * 30, "0.5", "-0", "~~", "1000000"]))
        elif op == "insert_char" and lines[i]:
            k = data.draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:k] + data.draw(st.characters()) + lines[i][k:]
            continue
        elif op == "drop_char" and lines[i]:
            k = data.draw(st.integers(0, len(lines[i]) - 1))
            lines[i] = lines[i][:k] + lines[i][k + 1:]
            continue
        elif op == "dup_line":
            lines.insert(i, lines[i])
            continue
        elif op == "drop_line" and len(lines) > 1:
            lines.pop(i)
            continue
        lines[i] = (" " if " " in lines[i] else ",").join(fields)
    return "\n".join(lines) + "\n"


@settings(max_examples=150)
@given(st.sampled_from(sorted(VALID_TEXT)), st.data())
def test_mutated_text_files_raise_only_format_errors(kind, data):
    reader, text = VALID_TEXT[kind]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.txt"
        path.write_bytes(mutate_text(text, data).encode("utf-8", errors="replace"))
        only_format_errors(reader, path)


@given(st.sampled_from(sorted(VALID_TEXT)), st.binary(max_size=300))
def test_random_bytes_raise_only_format_errors(kind, payload):
    reader, _ = VALID_TEXT[kind]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.txt"
        path.write_bytes(payload)
        only_format_errors(reader, path)


def _binary_samples(tmp: Path) -> dict:
    write_instance_png(tmp / "inst.png", ids)
    write_kitti_flow_png(tmp / "flow.png", np.ones((6, 8, 2)))
    write_flo(tmp / "f.flo", np.ones((6, 8, 2), np.float32))
    write_depth_npy(tmp / "d.npy", np.ones((6, 8)))
    write_depth_npy(tmp / "d.npz", np.ones((6, 8)))
    return {
        "inst.png": read_instance_png,
        "flow.png": read_kitti_flow_png,
        "f.flo": read_flo,
        "d.npy": read_depth,
        "d.npz": read_depth,
        "depth.png": read_depth_png,
    }


@settings(max_examples=150)
@given(st.sampled_from(["inst.png", "flow.png", "f.flo", "d.npy", "d.npz", "depth.png"]), st.data())
def test_mutated_binary_files_raise_only_format_errors(name, data):
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        readers = _binary_samples(tmp)
        source = tmp / ("inst.png" if name == "depth.png" else name)
        payload = bytearray(source.read_bytes())
        op = data.draw(st.sampled_from(["truncate", "flip", "random"]))
        if op == "truncate":
            payload = payload[: data.draw(st.integers(0, len(payload)))]
        elif op == "flip":
            for _ in range(data.draw(st.integers(1, 5))):
                payload[data.draw(st.integers(0, len(payload) - 1))] ^= data.draw(st.integers(1, 255))
        else:
            payload = bytearray(data.draw(st.binary(max_size=400)))
        target = tmp / ("mutated" + Path(name).suffix)
        target.write_bytes(bytes(payload))
        only_format_errors(readers[name], target)


def test_an_npz_whose_directory_points_before_the_archive_is_a_format_error():
    """One flipped byte (found by the fuzz test above) makes zipfile raise ValueError: negative seek value."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        readers = _binary_samples(tmp)
        payload = bytearray((tmp / "d.npz").read_bytes())
        payload[393] ^= 16
        target = tmp / "mutated.npz"
        target.write_bytes(bytes(payload))
        with pytest.raises(FormatError, match="mutated.npz"):
            readers["d.npz"](target)
