"""The product a person meets: the demo, pictures, validation before tracking, every mode on the CLI."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from motsfusion_jax.front.cli import main
from motsfusion_jax.scenes import SensorConfig, synth_street, write_sequence


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--out", str(out), "--frames", "12"]) == 0
    return out


@pytest.mark.slow
def test_demo_writes_results_metrics_table_and_pictures(demo):
    metrics = json.loads((demo / "metrics.json").read_text())
    assert list(metrics) == ["oracle", "2d", "nofill", "full", "online"]
    for mode, entry in metrics.items():
        assert (demo / "results" / mode / "synth.txt").is_file()
        assert (demo / "results" / mode / "details" / "synth.json").is_file()
        for cls in ("car", "pedestrian"):
            assert set(entry["per_class"][cls]) >= {"sMOTSA", "MOTSA", "HOTA", "AssA", "IDS", "FP", "FN"}
        assert entry["seconds_per_frame"] > 0
    assert metrics["oracle"]["per_class"]["car"]["IDS"] == 0
    table = (demo / "table.md").read_text()
    assert "+ recovery (full)" in table and "| pedestrian |" in table
    pictures = sorted(p.name for p in (demo / "pictures").iterdir())
    assert any(p.startswith("birds_eye_") for p in pictures) and any(p.startswith("overlays_") for p in pictures)
    image = cv2.imread(str(demo / "pictures" / "overlays_synth.png"))
    assert image is not None and image.std() > 10  # a picture, not a blank


def test_overlay_colours_masks_by_track(demo):
    from motsfusion_jax.front.plots import LEGEND_HEIGHT, overlay, track_colour
    from motsfusion_jax.host.formats.mots import read_mots_txt
    from motsfusion_jax.host.rle import decode_rle
    from motsfusion_jax.host.sequence import Sequence

    seq = Sequence.load(demo / "data", "synth")
    records = [r for r in read_mots_txt(demo / "results" / "full" / "synth.txt") if r.frame == 5]
    assert records
    image = overlay(seq, 5, records, set())
    assert image.shape[:2] == (seq.image_size[0] + LEGEND_HEIGHT, seq.image_size[1])  # the legend band under the frame
    image = image[: seq.image_size[0]]
    r = max(records, key=lambda r: decode_rle(r.rle, *seq.image_size).sum())
    mask = decode_rle(r.rle, *seq.image_size).astype(bool)
    inside = image[mask].astype(float).mean(axis=0)
    colour = np.array(track_colour(r.obj_id), float)
    grey = np.full(3, inside.mean())
    assert np.linalg.norm(inside - colour) < np.linalg.norm(grey - colour)  # the mask is tinted with its track's colour


@pytest.mark.slow
def test_plot_command_draws_any_result_folder(demo, tmp_path):
    assert main(["plot", "--seq-root", str(demo / "data"), "--results", str(demo / "results" / "online"),
                 "--out", str(tmp_path), "--no-video", "--reconstruct", "1"]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert "birds_eye_synth.png" in names and any(n.startswith("reconstruction_synth_") for n in names)


def test_track_stops_before_any_work_on_bad_input(tmp_path, capsys):
    root = tmp_path / "root"
    write_sequence(synth_street(seed=1, num_frames=3), SensorConfig(seed=1), root, progress=False)
    detections = root / "detections" / "synth.txt"
    lines = detections.read_text().splitlines()
    lines[1] = "1 not-a-number " + lines[1].split(" ", 2)[2]
    detections.write_text("\n".join(lines) + "\n")
    assert main(["track", "--seq-root", str(root), "--out", str(tmp_path / "res")]) == 2
    err = capsys.readouterr().err
    assert f"{detections}:2:" in err and "nothing tracked" in err
    assert not (tmp_path / "res").exists()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["nofill", "online"])
def test_track_cli_runs_the_3d_modes(tmp_path, mode):
    root = tmp_path / "root"
    write_sequence(synth_street(seed=2, num_frames=6), SensorConfig(seed=2), root, progress=False)
    done = subprocess.run([sys.executable, "-m", "motsfusion_jax", "track", "--seq-root", str(root), "--out", str(tmp_path / "res"),
                           "--mode", mode, "--boxes-out", str(tmp_path / "boxes")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "merges" in done.stdout and (tmp_path / "res" / "synth.txt").is_file() and (tmp_path / "boxes" / "synth.txt").is_file()


@pytest.mark.slow
def test_track_motion_model_by_name_by_file_and_refused(tmp_path, capsys):
    root = tmp_path / "root"
    write_sequence(synth_street(seed=3, num_frames=12), SensorConfig(seed=3), root, progress=False)
    assert main(["track", "--seq-root", str(root), "--out", str(tmp_path / "bad"), "--mode", "nofill", "--motion-model", "kalman"]) == 2
    err = capsys.readouterr().err
    assert "--motion-model: unknown motion model 'kalman' (known: constant-turn, stationary" in err
    assert not (tmp_path / "bad").exists()
    # a user's own model from a Python file: here the stationary one, so its results equal the named one's
    own = tmp_path / "my_model.py"
    own.write_text("from motsfusion_jax.core.motion_model import Stationary\n\n"
                   "def motion_model(config):\n    return Stationary(config.process_noise)\n")
    for label, model in (("named", "stationary"), ("file", str(own)), ("default", None)):
        extra = [] if model is None else ["--motion-model", model]
        assert main(["track", "--seq-root", str(root), "--out", str(tmp_path / label), "--mode", "nofill"] + extra) == 0
    read = lambda label: json.loads((tmp_path / label / "details" / "synth.json").read_text())["links"]
    assert read("named") == read("file")
    assert {link["kind"] for link in read("named")} <= {"stationary"}
    assert read("default") != read("named")
    broken = tmp_path / "broken.py"
    broken.write_text("x = 1\n")
    assert main(["track", "--seq-root", str(root), "--out", str(tmp_path / "b2"), "--motion-model", str(broken)]) == 2
    assert "defines no function motion_model(config)" in capsys.readouterr().err
    # learned priors: the shipped one by name, a freshly initialised one from its file (it predicts the
    # paper's paths, so it merges what the default merges), and a file that is not a prior
    import jax

    from motsfusion_jax.core.learned_prior import new_prior
    from motsfusion_jax.tracking.motion_files import save

    fresh = tmp_path / "fresh.eqx"
    save(new_prior(jax.random.key(0)), fresh)
    for label, model in (("learned", "learned"), ("fresh", str(fresh))):
        assert main(["track", "--seq-root", str(root), "--out", str(tmp_path / label), "--mode", "full", "--motion-model", model]) == 0
    pairs = lambda label: [(link["earlier"], link["later"]) for link in read(label)]
    assert pairs("fresh") == pairs("default")
    not_prior = tmp_path / "notes.eqx"
    not_prior.write_text("my notes\n")
    assert main(["track", "--seq-root", str(root), "--out", str(tmp_path / "b3"), "--motion-model", str(not_prior)]) == 2
    assert "notes.eqx: not a motion model file" in capsys.readouterr().err and not (tmp_path / "b3").exists()


def test_track_labels_of_nearby_objects_do_not_overlap(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from motsfusion_jax.front.plots import birds_eye, place_labels

    # twelve far objects whose tracks start within a metre of each other, seen on a 60 m wide plot
    rng = np.random.default_rng(0)
    starts = np.array([40.0, 55.0]) + rng.uniform(-0.5, 0.5, size=(12, 2))
    fig, ax = plt.subplots(figsize=(8, 8))
    ax.set_xlim(0, 60)
    ax.set_ylim(0, 60)
    extents = place_labels(ax, [(str(100 + k), tuple(p), "k") for k, p in enumerate(starts)])
    plt.close(fig)
    for i in range(len(extents)):
        for j in range(i):
            a, b = extents[i], extents[j]
            overlap = min(a.x1, b.x1) - max(a.x0, b.x0) > 0 and min(a.y1, b.y1) - max(a.y0, b.y0) > 0
            assert not overlap, f"labels {i} and {j} overlap: {a} and {b}"
    # and the bird's-eye view draws with them
    tracks = {str(100 + k): {"centres": [[0, p[0], 1.0, p[1]], [1, p[0] + 1, 1.0, p[1] + 1]], "recovered_frames": []}
              for k, p in enumerate(starts)}
    details = {"sequence": "x", "mode": "full", "camera": [[0, 0, 0], [0, 0, 5]], "tracks": tracks, "links": []}
    assert birds_eye(details, tmp_path / "bev.png").stat().st_size > 0


def test_a_reconstruction_names_the_frames_whose_points_are_not_the_object():
    from motsfusion_jax.front.plots import stray_points

    rng = np.random.default_rng(0)
    car = [rng.normal(0, 0.8, (100, 3)) for _ in range(5)]
    assert stray_points(car) == (0.0, [])
    background = car[:3] + [np.vstack([car[3], rng.normal(0, 0.5, (20, 3)) + [30, 0, 40]])] + car[4:]
    share, frames = stray_points(background)
    assert share == pytest.approx(20 / 520) and frames == [3]
    assert stray_points([np.zeros((0, 3))]) == (0.0, [])


def test_demo_small_keeps_only_results_and_says_where_the_street_goes(tmp_path, capsys):
    out = tmp_path / "small"
    assert main(["demo", "--small", "--frames", "6", "--no-pictures", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "into the temporary folder" in said and "removed at the end" in said and "the street's data was removed" in said
    assert not (out / "data").exists() and (out / "metrics.json").is_file() and (out / "results" / "full" / "synth.txt").is_file()
    assert sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) < 50e6


def test_no_depth_has_a_colour_of_its_own_and_the_sheet_a_full_size_legend(tmp_path):
    from motsfusion_jax.front.plots import LEGEND_HEIGHT, NO_DEPTH, depth_image
    from motsfusion_jax.scenes import DepthModel, generate

    seq, _ = generate(synth_street(num_frames=2), SensorConfig(depth=DepthModel(kind="lidar")))
    image = depth_image(seq, 1)
    none = np.all(image == np.array(NO_DEPTH, np.uint8), axis=-1)
    grey = (image[..., 0] == image[..., 1]) & (image[..., 1] == image[..., 2])
    assert 0.3 < none.mean() < 0.95 and np.all(none ^ grey)  # every pixel is a depth's grey or the no-depth colour
    assert not (seq.depth(1).valid & none).any()  # a measured pixel is never drawn as none
    assert NO_DEPTH[0] != NO_DEPTH[1]  # not a grey


def test_the_contact_sheet_has_one_legend_at_full_size(demo):
    from motsfusion_jax.front.plots import LEGEND_HEIGHT
    from motsfusion_jax.host.sequence import Sequence

    h, w = Sequence.load(demo / "data", "synth").image_size
    sheet = cv2.imread(str(demo / "pictures" / "overlays_synth.png"))
    assert sheet.shape[1] == 2 * (w // 2) and (sheet.shape[0] - LEGEND_HEIGHT) % (h // 2) == 0
    assert sheet[-LEGEND_HEIGHT:].mean() > 200  # the white legend band, under the tiles
