"""What a new user meets with broken, partial or ambiguous input: a clean message naming the file, never a traceback.

A corruption set over every file kind of a sequence folder (docs/data.md): each
corrupted copy is rejected by `validate` with a problem that names the file (or
accepted with the same content, for a byte-order mark), and `track` refuses
the same folders before any work.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from motsfusion_jax.front.cli import main
from motsfusion_jax.host.validate import validate

FRAMES = 4
KINDS = {
    "calib": "calib/synth.txt",
    "poses": "poses/synth.txt",
    "labels": "label_02/synth.txt",
    "ground truth": "instances_txt/synth.txt",
    "detections": "detections/synth.txt",
    "flow": "flow/synth/000001.png",
    "backward flow": "flow_backward/synth/000002.png",
    "disparity": "disparity/synth/000001.png",
    "seqmap": "evaluate_mots.seqmap.train",
}
TEXT_KINDS = ("calib", "poses", "labels", "ground truth", "detections", "seqmap")


@pytest.fixture(scope="module")
def street(tmp_path_factory) -> Path:
    from motsfusion_jax.scenes import SensorConfig, synth_street, write_sequence

    root = tmp_path_factory.mktemp("street")
    write_sequence(synth_street(num_frames=FRAMES), SensorConfig(), root, progress=False)
    return root


def _copy(street: Path, tmp_path: Path) -> Path:
    root = tmp_path / "root"
    shutil.copytree(street, root, symlinks=True)
    return root


def _garbage(p: Path):
    p.write_bytes(bytes(range(256)) * 2)


def _truncate(p: Path):
    """Cut in the middle; a text file just before a space, so that its last line loses columns."""
    data = p.read_bytes()
    cut = len(data) // 2
    if p.suffix != ".png":
        cut = data.rindex(b" ", 0, cut)
    p.write_bytes(data[:cut])


def _as_folder(p: Path):
    p.unlink()
    p.mkdir()


def _dangling(p: Path):
    p.unlink()
    p.symlink_to(p.parent / "nowhere")


def _loop(p: Path):
    p.unlink()
    p.symlink_to(p)


def _empty(p: Path):
    p.write_bytes(b"")


CORRUPTIONS = {"garbage": _garbage, "truncated": _truncate, "a folder": _as_folder, "dangling link": _dangling,
               "link loop": _loop, "empty": _empty}
# an empty labels, ground-truth or detections file is a sequence without objects: valid
ACCEPTED = {("labels", "empty"), ("ground truth", "empty"), ("detections", "empty")}


@pytest.mark.parametrize("corruption", CORRUPTIONS)
@pytest.mark.parametrize("kind", KINDS)
def test_every_corrupted_file_is_a_problem_naming_it(street, tmp_path, kind, corruption):
    root = _copy(street, tmp_path)
    target = root / KINDS[kind]
    CORRUPTIONS[corruption](target)
    report = validate([root])  # never raises
    if (kind, corruption) in ACCEPTED:
        assert report.ok, [str(p) for p in report.problems]
        return
    assert not report.ok
    assert any(str(target) in str(p) or str(target.parent) in str(p) for p in report.problems), [str(p) for p in report.problems]


@pytest.mark.parametrize("kind", [*KINDS, "flow folder", "detections folder"])
def test_an_unreadable_file_or_folder_is_a_problem_naming_it(street, tmp_path, kind, monkeypatch):
    root = _copy(street, tmp_path)
    target = root / {"flow folder": "flow/synth", "detections folder": "detections"}.get(kind, KINDS.get(kind))
    if os.geteuid() != 0:
        target.chmod(0)
    else:  # root reads everything: deny it where the permission check asks
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if Path(p) == target else real(p, mode, **kw))
    try:
        report = validate([root])  # never raises
    finally:
        target.chmod(0o755)
    problems = [str(p) for p in report.problems]
    assert any(str(target) in p and "not readable" in p for p in problems), problems


@pytest.mark.parametrize("kind", TEXT_KINDS)
def test_a_byte_order_mark_is_accepted(street, tmp_path, kind):
    root = _copy(street, tmp_path)
    target = root / KINDS[kind]
    target.write_bytes(b"\xef\xbb\xbf" + target.read_bytes())
    report = validate([root])
    assert report.ok, [str(p) for p in report.problems]


def test_a_missing_calibration_or_poses_file_is_named(street, tmp_path):
    root = _copy(street, tmp_path)
    (root / "calib" / "synth.txt").unlink()
    (root / "poses" / "synth.txt").unlink()
    problems = [str(p) for p in validate([root]).problems]
    assert any("calib/synth.txt: missing: sequence synth needs its calibration" in p for p in problems), problems
    assert any("poses/synth.txt: missing: sequence synth needs its camera poses" in p for p in problems), problems


def test_a_file_where_a_per_frame_folder_should_be(street, tmp_path):
    root = _copy(street, tmp_path)
    shutil.rmtree(root / "flow" / "synth")
    (root / "flow" / "synth").write_text("not a folder\n")
    problems = [str(p) for p in validate([root]).problems]
    assert any(p.endswith("flow/synth: a file, where a folder should be") for p in problems), problems


@pytest.mark.parametrize("line, message", [
    ("synth empty 000000", "expected 4 columns"),
    ("synth empty 000000 nan", "must be an integer, got 'nan'"),
    ("synth empty 000003 000001", "end frame 1 is before start frame 3"),
    ("synth empty -00001 000003", "must be >= 0"),
    ("synth empty 000000 999999999", "must be <= 99999"),
    ("synth empty 000000 000003\nsynth empty 000000 000003", "listed twice"),
    ("other empty 000000 000003", "sequence other is not in"),
    ("synth empty 000000 000009", "ends at frame 9, but"),
])
def test_seqmaps_are_checked_against_the_sequences(street, tmp_path, line, message):
    root = _copy(street, tmp_path)
    (root / "evaluate_mots.seqmap.train").write_text(line + "\n")
    problems = [str(p) for p in validate([root]).problems]
    assert any("evaluate_mots.seqmap.train:" in p and message in p for p in problems), problems


def test_an_empty_or_missing_folder_is_not_valid(tmp_path):
    (tmp_path / "empty").mkdir()
    assert [str(p) for p in validate([tmp_path / "empty"]).problems] == [
        f"{tmp_path / 'empty'}: no sequences and no data files here (see docs/data.md for the layout)"]
    assert not validate([tmp_path / "absent"]).ok


def test_two_files_for_one_frame_are_named_both(street, tmp_path):
    from motsfusion_jax.host.formats import read_flow, write_flo

    root = _copy(street, tmp_path)
    png = root / "flow" / "synth" / "000001.png"
    uv, valid = read_flow(png)
    write_flo(png.with_suffix(".flo"), uv, valid)
    problems = [str(p) for p in validate([root]).problems]
    assert any("frame 1 has two files, 000001.flo and 000001.png: keep one" in p for p in problems), problems


def test_npy_content_under_an_npz_name_and_oversized_arrays_are_refused_from_the_header(tmp_path, monkeypatch):
    from motsfusion_jax.host import FormatError
    from motsfusion_jax.host.formats import read_depth, write_depth_npy

    write_depth_npy(tmp_path / "a.npy", np.ones((3, 4), np.float32))
    os.replace(tmp_path / "a.npy", tmp_path / "a.npz")
    with pytest.raises(FormatError, match=r"a\.npz: a \.npy array under a \.npz name"):
        read_depth(tmp_path / "a.npz")
    big = tmp_path / "big.npz"
    np.savez_compressed(big, depth=np.zeros((6000, 6000), np.float32))  # 140 KB on disk, 144 MB decompressed
    monkeypatch.setattr(np, "load", lambda *a, **k: pytest.fail("decompressed before its size was checked"))
    with pytest.raises(FormatError, match=r"big\.npz: implausible depth array size 6000x6000"):
        read_depth(big)


def test_a_huge_integer_is_a_problem_not_an_overflow(street, tmp_path, capsys):
    root = _copy(street, tmp_path)
    dets = root / "detections" / "synth.txt"
    lines = dets.read_text().splitlines()
    fields = lines[0].split()
    fields[6] = "99999999999999999999"  # the class column
    dets.write_text("\n".join([" ".join(fields)] + lines[1:]) + "\n")
    assert main(["track", "--seq-root", str(root), "--out", str(tmp_path / "res"), "--mode", "2d"]) == 2
    assert "detections/synth.txt:1: column 7 (class_id) is out of range" in capsys.readouterr().err
    assert not (tmp_path / "res").exists()


def test_eval_refuses_result_masks_of_another_size_and_names_every_missing_result(street, tmp_path, capsys):
    root = _copy(street, tmp_path)
    gt = (root / "instances_txt" / "synth.txt").read_text().splitlines()
    first = gt[0].split()
    first[2], first[3] = "1", str(int(first[3]) + 1)  # class 1, one row taller
    first[1] = "7"
    res = tmp_path / "res"
    res.mkdir()
    (res / "synth.txt").write_text(" ".join(first[:5]) + " " + "".join(first[5:]) + "\n")
    assert main(["eval", "--gt", str(root), "--results", str(res)]) == 2
    assert "res/synth.txt:1: mask size" in capsys.readouterr().err
    (root / "instances_txt" / "other.txt").write_text((root / "instances_txt" / "synth.txt").read_text())
    assert main(["eval", "--gt", str(root), "--results", str(tmp_path / "none")]) == 2
    assert "no result file for 2 of 2 sequence(s): other.txt, synth.txt" in capsys.readouterr().err


def _results_of(root: Path, tmp_path: Path, kind: str) -> Path:
    """A result folder that eval accepts: the ground truth itself as MOTS results, or as KITTI tracking results."""
    res = tmp_path / f"res-{kind}"
    res.mkdir()
    if kind == "mots":
        (res / "synth.txt").write_text((root / "instances_txt" / "synth.txt").read_text())
    else:
        rows = [line.split() for line in (root / "label_02" / "synth.txt").read_text().splitlines()]
        (res / "synth.txt").write_text("".join(" ".join(r[:17] + ["1.0"]) + "\n" for r in rows if r[1] != "-1"))
    return res


@pytest.mark.parametrize("kind", ["mots", "boxes"])
@pytest.mark.parametrize("where", ["ground truth", "results"])
@pytest.mark.parametrize("damage, message", [
    (lambda text: "\ufeff" + text, ":1: starts with a UTF-8 byte-order mark, which TrackEval cannot read"),
    (lambda text: text + "\n\n", "blank line, which TrackEval cannot read"),
    (lambda text: "\n" + text, ":1: blank line, which TrackEval cannot read"),
])
def test_eval_names_what_trackeval_cannot_read_and_prints_none_of_its_own(street, tmp_path, capfd, kind, where, damage, message):
    root = _copy(street, tmp_path)
    res = _results_of(root, tmp_path, kind)
    boxes = ["--boxes"] if kind == "boxes" else []
    assert main(["eval", "--gt", str(root), "--results", str(res), *boxes]) == 0
    capfd.readouterr()
    target = (root / ("instances_txt" if kind == "mots" else "label_02") / "synth.txt") if where == "ground truth" else res / "synth.txt"
    target.write_text(damage(target.read_text()), encoding="utf-8")
    assert main(["eval", "--gt", str(root), "--results", str(res), *boxes]) == 2
    out, err = capfd.readouterr()
    assert f"{target}{message if message.startswith(':') else ''}" in err and message in err
    assert "Traceback" not in out + err and "TrackEval" not in out.replace("TrackEval cannot", "")


@pytest.mark.parametrize("kind", ["mots", "boxes"])
@pytest.mark.parametrize("make, message", [
    (lambda p: p.mkdir(), "a folder, where a file should be"),
    (lambda p: p.symlink_to(p.name), "a symbolic link loop"),
])
def test_eval_names_a_result_path_that_is_not_a_file(street, tmp_path, capsys, kind, make, message):
    root = _copy(street, tmp_path)
    res = _results_of(root, tmp_path, kind)
    (res / "synth.txt").unlink()
    make(res / "synth.txt")
    assert main(["eval", "--gt", str(root), "--results", str(res), *(["--boxes"] if kind == "boxes" else [])]) == 2
    assert f"{res / 'synth.txt'}: {message} (the result file of sequence synth)" in capsys.readouterr().err


def test_eval_boxes_names_a_label_line_with_a_result_score_column(street, tmp_path, capfd):
    # ground truth has 17 columns; an 18th (a result's score) is the reader's error, not TrackEval's traceback
    root = _copy(street, tmp_path)
    res = _results_of(root, tmp_path, "boxes")
    labels = root / "label_02" / "synth.txt"
    lines = labels.read_text().splitlines()
    labels.write_text("".join(line + (" 0.5" if k == 2 else "") + "\n" for k, line in enumerate(lines)))
    assert main(["eval", "--gt", str(root), "--results", str(res), "--boxes"]) == 2
    out, err = capfd.readouterr()
    assert f"{labels}:3: expected 17 columns for a KITTI tracking line, got 18" in err
    assert "Traceback" not in out + err


def test_eval_boxes_counts_frames_from_the_labels_without_poses_or_seqmap(street, tmp_path, capsys):
    root = _copy(street, tmp_path)
    res = _results_of(root, tmp_path, "boxes")
    (root / "poses" / "synth.txt").unlink()
    shutil.rmtree(root / "instances_txt")  # a KITTI tracking folder: labels only
    frames = 1 + max(int(line.split()[0]) for line in (root / "label_02" / "synth.txt").read_text().splitlines())
    assert main(["eval", "--gt", str(root), "--results", str(res), "--boxes"]) == 0
    assert f"1 sequence(s), {frames} frames" in capsys.readouterr().out


def _as_npy_depth(street: Path, tmp_path: Path, name: str, write) -> Path:
    """A copy of the street with its depth as per-frame arrays written by ``write(path_stem, depth, valid)``."""
    from motsfusion_jax.host.sequence import Sequence

    seq = Sequence.load(str(street), "synth")
    root = tmp_path / name
    shutil.copytree(street, root, symlinks=True)
    shutil.rmtree(root / "disparity")
    (root / "depth" / "synth").mkdir(parents=True)
    for t in range(seq.num_frames):
        d = seq.depth(t)
        write(root / "depth" / "synth" / f"{t:06d}", np.where(d.valid, d.depth, 0).astype(np.float32), d.valid)
    return root


def test_other_spellings_of_the_same_inputs_read_as_the_same_inputs(street, tmp_path):
    # the tracker sees only what the reader gives: same arrays, same tracking
    from motsfusion_jax.host.sequence import Sequence

    plain = _as_npy_depth(street, tmp_path, "plain", lambda p, z, v: np.save(f"{p}.npy", z))
    variants = [_as_npy_depth(street, tmp_path, "fortran", lambda p, z, v: np.save(f"{p}.npy", np.asfortranarray(z))),
                _as_npy_depth(street, tmp_path, "npz", lambda p, z, v: np.savez(f"{p}.npz", depth=z)),
                _as_npy_depth(street, tmp_path, "npz-valid", lambda p, z, v: np.savez(f"{p}.npz", depth=z, valid=v))]
    for ending in ("\r", "\r\n"):
        root = tmp_path / f"ending-{len(ending)}"
        shutil.copytree(plain, root, symlinks=True)
        for f in ("calib/synth.txt", "poses/synth.txt"):
            (root / f).write_bytes((root / f).read_text().replace("\n", ending).encode())
        variants.append(root)
    want = Sequence.load(str(plain), "synth")
    for root in variants:
        got = Sequence.load(str(root), "synth")
        assert got.num_frames == want.num_frames, root
        np.testing.assert_array_equal(got.poses, want.poses)
        np.testing.assert_array_equal(got.calib.left_projection, want.calib.left_projection)
        np.testing.assert_array_equal(got.calib.right_projection, want.calib.right_projection)
        for t in range(want.num_frames):
            a, b = got.depth(t), want.depth(t)
            assert a.depth.flags.c_contiguous and a.valid.flags.c_contiguous, root
            np.testing.assert_array_equal(a.depth, b.depth)
            np.testing.assert_array_equal(a.valid, b.valid)


def test_validate_checks_a_seqmap_as_track_does(street, tmp_path, capsys):
    root, seqmap = _copy(street, tmp_path), tmp_path / "bad.seqmap"
    seqmap.write_text("synth empty 000000 000004\nsynht empty 000000 000004\n")
    assert _track(root, tmp_path / "out", "--seqmap", str(seqmap)) == 2
    capsys.readouterr()
    assert main(["validate", str(root), "--seqmap", str(seqmap)]) == 2  # not "valid": it says what track refused
    out = capsys.readouterr().out
    assert f"{seqmap}:2: sequence synht is not under {root} (the sequences there: synth; did you mean synth?)" in out
    seqmap.write_text("synth empty 000000 000004\n")
    assert main(["validate", str(root), "--seqmap", str(seqmap)]) == 0


def test_an_empty_seqmap_is_named_by_track_and_eval(street, tmp_path, capsys):
    root, seqmap = _copy(street, tmp_path), tmp_path / "empty.seqmap"
    seqmap.write_text("")
    assert _track(root, tmp_path / "out", "--seqmap", str(seqmap)) == 2
    assert f"{seqmap}: the seqmap lists no sequence" in capsys.readouterr().err
    assert main(["eval", "--gt", str(root), "--results", str(root), "--seqmap", str(seqmap)]) == 2
    assert f"{seqmap}: the seqmap lists no sequence" in capsys.readouterr().err


def _with_extra_pose(root: Path, copies: int):
    poses = (root / "poses" / "synth.txt").read_text().splitlines(keepends=True)
    (root / "poses" / "synth.txt").write_text("".join(poses + poses[-1:] * copies))


def _calib_value(line: int, column: int, value: str):
    def damage(root: Path):
        path = root / "calib" / "synth.txt"
        rows = [r.split() for r in path.read_text().splitlines()]
        key = next(k for k, r in enumerate(rows) if r[0] == ("P2:" if line == 2 else "P3:"))
        rows[key][column] = value
        path.write_text("".join(" ".join(r) + "\n" for r in rows))
        return key + 1
    return damage


@pytest.mark.parametrize("damage, where, message", [
    (lambda root: _with_extra_pose(root, 1), "poses/synth.txt:5", "5 poses, but the per-frame inputs"),
    (lambda root: _with_extra_pose(root, FRAMES), "poses/synth.txt:5", f"{2 * FRAMES} poses, but the per-frame inputs"),
    (_calib_value(2, 1, "0"), "calib/synth.txt:", "P2 must have positive focal lengths"),
    (_calib_value(3, 4, "400"), "calib/synth.txt:", "P3 must be to the right of P2"),
])
def test_track_and_validate_name_the_line_of_an_implausible_calibration_or_pose_count(street, tmp_path, capsys, damage, where, message):
    root = _copy(street, tmp_path)
    damage(root)
    problems = [str(p) for p in validate([root]).problems]
    assert any(where in p and message in p for p in problems), problems
    assert _track(root, tmp_path / "res") == 2
    err = capsys.readouterr().err
    assert where in err and message in err


def test_track_refuses_a_3d_detection_file_that_cannot_be_read(street, tmp_path, capsys):
    root = _copy(street, tmp_path)
    folder = root / "detections" / "pointrcnn" / "Pedestrian"
    folder.mkdir(parents=True)
    (folder / "synth.txt").symlink_to("synth.txt")
    assert not validate([root]).ok
    assert _track(root, tmp_path / "res") == 2
    assert f"{folder / 'synth.txt'}: a symbolic link loop (the Pedestrian 3D detections of sequence synth)" in capsys.readouterr().err


# ------------------------------------------------------------- track agrees with validate, before any work


def _track(root: Path, out: Path, *extra: str) -> int:
    return main(["track", "--seq-root", str(root), "--out", str(out), "--mode", "2d", *extra])


def test_track_checks_its_output_paths_and_every_listed_sequence_first(street, tmp_path, capsys):
    root = _copy(street, tmp_path)
    taken = tmp_path / "a-file"
    taken.write_text("")
    assert _track(root, taken) == 2
    assert f"--out {taken} is a file, where a folder should be" in capsys.readouterr().err
    seqmap = tmp_path / "two.seqmap"
    seqmap.write_text("synth empty 000000 000003\nmissing empty 000000 000003\n")
    assert _track(root, tmp_path / "res", "--seqmap", str(seqmap)) == 2
    err = capsys.readouterr().err
    assert "names 1 sequence(s)" in err and "(missing: no calib/ or poses/ file); the sequences there: synth" in err
    shutil.copy(root / "calib" / "synth.txt", root / "calib" / "half.txt")  # a sequence begun: its every file is checked
    seqmap.write_text("synth empty 000000 000003\nhalf empty 000000 000003\n")
    assert _track(root, tmp_path / "res", "--seqmap", str(seqmap)) == 2
    err = capsys.readouterr().err
    assert "poses/half.txt: missing: sequence half needs its camera poses" in err and "nothing tracked" in err
    assert not (tmp_path / "res").exists()


@pytest.mark.parametrize("damage, message", [
    (lambda root: (root / "flow" / "synth" / "000001.png").unlink(), "flow/synth/000001.png: missing: flow needs a file for each of frames 0..2"),
    (lambda root: shutil.rmtree(root / "poses"), "poses/synth.txt: missing: sequence synth needs its camera poses"),
    (lambda root: (root / "detections" / "synth.txt").unlink(), "detections/synth.txt: missing: mode 2d needs the sequence's detections"),
])
def test_track_and_validate_both_refuse_a_sequence_lacking_inputs(street, tmp_path, capsys, damage, message):
    root = _copy(street, tmp_path)
    damage(root)
    assert _track(root, tmp_path / "res") == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "res").exists()
    if "mode 2d" not in message:  # validate does not know the mode
        assert any(message in str(p) for p in validate([root]).problems)


def test_an_interrupted_render_is_refused(street, tmp_path, capsys):
    root = _copy(street, tmp_path)
    for part in ("detections", "instances_txt", "label_02"):
        shutil.rmtree(root / part)
    for t in (2, 3):
        (root / "disparity" / "synth" / f"{t:06d}.png").unlink()
    assert not validate([root]).ok
    assert _track(root, tmp_path / "res") == 2
    assert "disparity/synth/000002.png: missing: depth needs a file" in capsys.readouterr().err


def test_an_interrupt_between_a_sequences_files_leaves_it_unfinished_for_resume(street, tmp_path, capsys, monkeypatch):
    import motsfusion_jax.host.textfile as textfile

    root = _copy(street, tmp_path)
    out, boxes = tmp_path / "res", tmp_path / "boxes"
    real = textfile.write_bytes_atomic

    def interrupted(path, data):  # the boxes and the result are written, then Ctrl-C before the details
        if Path(path).parent.name == "details":
            raise KeyboardInterrupt
        real(path, data)

    monkeypatch.setattr(textfile, "write_bytes_atomic", interrupted)
    assert _track(root, out, "--boxes-out", str(boxes)) == 130
    err = capsys.readouterr().err
    assert ("interrupted; 0 of 1 sequence(s) finished, not finished: synth (synth: stopped before the details file, "
            "the mark of a finished sequence, was written)") in err
    assert "--resume" in err and "Traceback" not in err
    assert (out / "synth.txt").is_file() and (boxes / "synth.txt").is_file() and not (out / "details" / "synth.json").exists()
    monkeypatch.setattr(textfile, "write_bytes_atomic", real)
    assert _track(root, out, "--boxes-out", str(boxes), "--resume") == 0
    assert "skipped" not in capsys.readouterr().out
    assert (out / "synth.txt").is_file() and (boxes / "synth.txt").is_file() and (out / "details" / "synth.json").is_file()
    assert _track(root, out, "--boxes-out", str(boxes), "--resume") == 0
    assert "skipped (--resume)" in capsys.readouterr().out


# ------------------------------------------------------------- arguments and start-up


@pytest.mark.parametrize("argv", [["synth", "--frames", "0", "--out", "x"], ["demo", "--frames", "1"]])
def test_argument_errors_are_argparse_errors(argv, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    assert "argument --frames: must be at least 2" in capsys.readouterr().err


def test_configuration_and_validation_do_not_import_jax(street):
    code = ("import sys; from motsfusion_jax.front.cli import main; "
            f"assert main(['config']) == 0; assert main(['validate', {str(street)!r}]) == 0; "
            "assert 'jax' not in sys.modules, 'jax was imported'")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "[tracklets]" in done.stdout


# ------------------------------------------------------------- pictures


def test_plot_says_what_it_could_not_draw(street, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["plot", "--seq-root", str(street), "--results", str(tmp_path / "empty"), "--out", str(tmp_path / "p")]) == 2
    assert "no result files (SEQ.txt) here: nothing to draw" in capsys.readouterr().err
    results = tmp_path / "res"
    results.mkdir()
    shutil.copy(street / "instances_txt" / "synth.txt", results / "synth.txt")  # a result without details/
    assert main(["plot", "--seq-root", str(street), "--results", str(results), "--out", str(tmp_path / "p"), "--no-video"]) == 0
    assert "synth: no bird's-eye view:" in capsys.readouterr().err
    assert main(["plot", "--seq-root", str(street), "--results", str(results), "--out", str(tmp_path / "p"), "--seq", "other"]) == 2
    assert "no result file for other" in capsys.readouterr().err


def test_the_video_is_one_browsers_play_and_it_decodes(tmp_path, capfd):
    import cv2

    from motsfusion_jax.front.plots import write_video

    frames = [np.full((48, 64, 3), 40 * k, np.uint8) for k in range(5)]
    path = write_video(tmp_path / "clip", iter(frames), (48, 64))
    assert capfd.readouterr().err == ""  # FFmpeg's and OpenCV's probing of absent encoders is not shown
    assert path is not None and path.suffix in (".mp4", ".webm") and path.is_file()
    assert not list(tmp_path.glob(".*part*"))  # renamed when complete
    capture = cv2.VideoCapture(str(path))
    decoded = 0
    while capture.read()[0]:
        decoded += 1
    assert decoded == len(frames)
    fourcc = int(capture.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("ascii", "replace").lower()
    assert fourcc not in ("mp4v", "fmp4")  # MPEG-4 part 2 does not play in browsers
