"""The scene generator: geometry, flow, sensors, determinism, and the KITTI replay's proofs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from motsfusion_jax.host.formats import read_tracking_labels
from motsfusion_jax.host.validate import validate
from motsfusion_jax.scenes import (
    Box3D,
    DepthModel,
    FlowModel,
    PinholeCamera,
    SensorConfig,
    generate,
    render_frame,
    replay_kitti,
    scene_flow,
    synth_street,
)
from motsfusion_jax.scenes.render import box_depth_in_crop, image_crop, ray_box_depth
from motsfusion_jax.scenes.synth import SCENARIOS, synth_crowd

KITTI = Path(__file__).resolve().parents[2] / "shared" / "kitti"
needs_kitti = pytest.mark.skipif(not KITTI.is_dir(), reason=f"real KITTI files not found at {KITTI}")
SMALL = (120, 400)
CAMERA = PinholeCamera(np.array([[300.0, 0, 200, 0], [0, 300, 60, 0], [0, 0, 1, 0]]), SMALL)


@pytest.fixture(scope="module")
def street():
    return synth_street(seed=0, num_frames=40)


finite = dict(allow_nan=False, allow_infinity=False)


@given(
    st.floats(-6, 6, **finite), st.floats(-1, 2.5, **finite), st.floats(3, 40, **finite),
    st.floats(-3.2, 3.2, **finite), st.floats(0.5, 3, **finite), st.floats(0.5, 3, **finite), st.floats(0.5, 6, **finite),
)
def test_separable_box_depth_equals_the_general_ray_test(x, y, z, ry, h, w, l):
    box = Box3D(1, "Car", (h, w, l), (x, y, z), ry)
    crop = image_crop(box, CAMERA)
    if crop is None:
        return
    u0, v0, u1, v1 = crop[:4]
    fast = box_depth_in_crop(box, CAMERA, crop)
    general = ray_box_depth(CAMERA.rays[v0:v1, u0:u1], box)
    np.testing.assert_array_equal(np.isfinite(fast), np.isfinite(general))
    np.testing.assert_allclose(fast[np.isfinite(fast)], general[np.isfinite(general)], rtol=1e-9)


def test_depth_at_object_pixels_lies_on_the_box_surface(street):
    source = generate(street)[1]
    for t in (5, 25):
        render = source.render(t)
        points = render.points(source.camera)
        for k, box in enumerate(street.boxes[t]):
            pix = render.instance == k
            if not pix.any():
                continue
            local = box.to_local(points[pix].astype(np.float64))
            h, w, l = box.dimensions
            lo, hi = np.array([-l / 2, -h, -w / 2]), np.array([l / 2, 0, w / 2])
            inside = np.all((local >= lo - 1e-3) & (local <= hi + 1e-3), axis=1)
            on_face = np.min(np.minimum(np.abs(local - lo), np.abs(local - hi)), axis=1) < 1e-3
            assert inside.all() and on_face.all(), (t, box.kind)
            # and it is the ray-box distance, by the general (non-separable) ray test
            np.testing.assert_allclose(render.depth[pix], ray_box_depth(source.camera.rays[pix], box), rtol=1e-5)
        # masks never overlap: one instance map; ground truth ids unique per frame
        ids = [r.obj_id for r in source.mots_records(t)]
        assert len(ids) == len(set(ids))


def flow_consistency(source, scene, t):
    """Share of visible object pixels that exact flow carries onto the same instance at t+1."""
    r0, r1 = source.render(t), source.render(t + 1)
    flow, valid = scene_flow(r0, scene.boxes[t], scene.boxes[t + 1], source.camera, scene.poses[t], scene.poses[t + 1])
    h, w = r0.depth.shape
    tracks0 = np.array([b.track_id for b in scene.boxes[t]])
    tracks1 = np.array([b.track_id for b in scene.boxes[t + 1]])
    rows, cols = np.nonzero((r0.instance >= 0) & valid)
    tu = np.rint(cols + flow[rows, cols, 0]).astype(int)
    tv = np.rint(rows + flow[rows, cols, 1]).astype(int)
    inside = (tu >= 0) & (tu < w) & (tv >= 0) & (tv < h)
    rows, cols, tu, tv = rows[inside], cols[inside], tu[inside], tv[inside]
    # the pixel stays visible: its moved 3D point is (about) the nearest surface at t+1
    k0 = r0.instance[rows, cols]
    k1 = r1.instance[tv, tu]
    same_object = (k1 >= 0) & (tracks1[np.maximum(k1, 0)] == tracks0[k0])
    moved_depth = _moved_depth(source, scene, t, rows, cols, r0)
    stays_visible = np.abs(r1.depth[tv, tu] - moved_depth) < 0.05 * moved_depth + 0.1
    return float(same_object[stays_visible].mean()), int(stays_visible.sum())


def _moved_depth(source, scene, t, rows, cols, r0):
    points = r0.points(source.camera)[rows, cols].astype(np.float64)
    k0 = r0.instance[rows, cols]
    by_track = {b.track_id: b for b in scene.boxes[t + 1]}
    out = np.empty(len(rows))
    for k in np.unique(k0):
        sel = k0 == k
        box = scene.boxes[t][k]
        out[sel] = by_track[box.track_id].from_local(box.to_local(points[sel]))[:, 2]
    return out


def test_exact_flow_carries_object_pixels_onto_the_same_instance(street):
    source = generate(street)[1]
    for t in (3, 20, 33):
        share, n = flow_consistency(source, street, t)
        assert n > 1000 and share >= 0.95, (t, share)


def test_same_seed_writes_byte_identical_folders(tmp_path):
    from motsfusion_jax.scenes import write_sequence

    scene = synth_street(seed=3, num_frames=3)
    for name in ("a", "b"):
        stats = write_sequence(scene, SensorConfig(seed=3), tmp_path / name, progress=False)
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) == 14
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    assert validate([tmp_path / "a"]).ok
    # what the run cost is returned and said, not written into the folder
    from motsfusion_jax.scenes.write import SEQMAP_NAME, summary_lines

    on_disk = sum((tmp_path / "b" / rel).stat().st_size for rel in files_b if rel.name != SEQMAP_NAME)
    assert stats["bytes"] == on_disk and stats["seconds"] > 0 and stats["cpu_seconds"] > 0
    assert "seconds" not in json.loads((tmp_path / "b" / "generator" / "synth.json").read_text())
    assert "MB/frame" in summary_lines(stats)[-1] and "s/frame" in summary_lines(stats)[-1]
    other = synth_street(seed=4, num_frames=3)
    write_sequence(other, SensorConfig(seed=4), tmp_path / "c", progress=False)
    assert (tmp_path / "c" / "detections" / "synth.txt").read_bytes() != (tmp_path / "a" / "detections" / "synth.txt").read_bytes()


def test_frames_do_not_depend_on_the_order_they_are_asked_for(street):
    a = generate(street, SensorConfig(seed=1))[0]
    b = generate(street, SensorConfig(seed=1))[0]
    late_first = b.detections(30).masks
    for t in range(5):
        a.detections(t)
    assert a.detections(30).masks == late_first
    np.testing.assert_array_equal(a.depth(30).depth, b.depth(30).depth)


@pytest.mark.slow
def test_simulated_detector_defaults_give_about_the_promised_recall_and_precision(street):
    seq, source = generate(street)
    tp = fp = visible = 0
    for t in range(street.num_frames):
        render = source.render(t)
        cars = [k for k, b in enumerate(street.boxes[t]) if b.kind == "Car" and render.visible_area[k] >= 20]
        visible += len(cars)
        dets = seq.detections(t)
        truth = source.detection_truth[t]
        for j in range(len(dets)):
            if dets.class_ids[j] == 1:
                if truth[j] in cars:
                    tp += 1
                else:
                    fp += 1
    recall, precision = tp / visible, tp / (tp + fp)
    print(f"synthetic street, 40 frames: car recall {recall:.3f}, precision {precision:.3f}")
    assert 0.8 <= recall <= 0.97 and 0.9 <= precision <= 0.995


def test_depth_sensor_models(street):
    source = generate(street)[1]
    render = source.render(10)
    f, b = street.calib.focal, street.calib.baseline
    rng = np.random.default_rng(0)
    from motsfusion_jax.scenes.sensors import depth_error

    stereo = DepthModel("stereo").measure(render, f, b, rng)
    lidar = DepthModel("lidar").measure(render, f, b, rng)
    mono = DepthModel("mono").measure(render, f, b, rng)
    e_stereo, d_stereo = depth_error(render.depth, *stereo)
    e_lidar, d_lidar = depth_error(render.depth, *lidar)
    e_mono, d_mono = depth_error(render.depth, *mono)
    assert d_stereo == 1.0 and d_mono == 1.0 and 0.035 < d_lidar < 0.047
    assert e_lidar == 0.0 and 0.3 < e_stereo < e_mono
    assert DepthModel("none").measure(render, f, b, rng) is None
    with pytest.raises(ValueError, match="depth model must be one of"):
        DepthModel("radar")


def test_noisy_flow_stays_close_to_exact(street):
    seq_exact = generate(street, SensorConfig(flow=FlowModel(exact=True)))[0]
    seq_noisy = generate(street)[0]
    exact, noisy = seq_exact.flow_forward(8), seq_noisy.flow_forward(8)
    err = np.linalg.norm(exact.uv - noisy.uv, axis=-1)[exact.valid]
    assert 0.2 < np.median(err) < 0.6 and np.mean(err > 3) < 0.05


def test_in_memory_sequence_has_everything_the_tracker_reads(street):
    seq = generate(street)[0]
    assert seq.num_frames == 40 and seq.image_size == (375, 1242)
    assert seq.flow_forward(39) is None and seq.flow_backward(0) is None
    assert seq.flow_forward(0).uv.shape == (375, 1242, 2) and seq.flow_backward(5) is not None
    gt = seq.ground_truth(12)
    assert len(gt) > 3 and set(np.unique(gt.class_ids)) <= {1, 2}
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-12)


@pytest.mark.slow
def test_synth_and_replay_commands_write_valid_folders(tmp_path):
    from motsfusion_jax.front.commands.synth import SCENARIO_NAMES

    run = lambda *a: subprocess.run([sys.executable, "-m", "motsfusion_jax", *a], capture_output=True, text=True)
    done = run("synth", "--out", str(tmp_path / "s"), "--frames", "3", "--depth", "lidar")
    assert done.returncode == 0, done.stderr
    assert "car        recall" in done.stdout and (tmp_path / "s" / "instances_txt" / "synth.txt").is_file()
    assert (tmp_path / "s" / "depth" / "synth" / "000002.png").is_file()
    crowd = run("synth", "--scenario", "crowd", "--out", str(tmp_path / "s"), "--frames", "3")
    assert crowd.returncode == 0, crowd.stderr
    assert "pedestrian recall" in crowd.stdout and (tmp_path / "s" / "instances_txt" / "crowd.txt").is_file()
    assert validate([tmp_path / "s"]).ok
    assert set(SCENARIO_NAMES) == set(SCENARIOS)  # the parser's names, kept free of NumPy, are the scenarios'
    bad = run("replay", "--kitti-root", str(tmp_path / "nowhere"), "--seq", "0001", "--out", str(tmp_path / "r"))
    assert bad.returncode == 2 and "no sequence 0001" in bad.stderr
    # no default folder: without --kitti-root the environment's MOTSFUSION_KITTI_ROOT, else a clear line
    env = {k: v for k, v in os.environ.items() if k != "MOTSFUSION_KITTI_ROOT"}
    unset = subprocess.run([sys.executable, "-m", "motsfusion_jax", "replay", "--seq", "0001", "--out", str(tmp_path / "r")],
                           capture_output=True, text=True, env=env)
    assert unset.returncode == 2 and "--kitti-root DIR or MOTSFUSION_KITTI_ROOT=DIR" in unset.stderr
    env["MOTSFUSION_KITTI_ROOT"] = str(tmp_path / "nowhere")
    from_env = subprocess.run([sys.executable, "-m", "motsfusion_jax", "replay", "--seq", "0001", "--out", str(tmp_path / "r")],
                              capture_output=True, text=True, env=env)
    assert from_env.returncode == 2 and f"under {tmp_path / 'nowhere'}" in from_env.stderr


@pytest.mark.slow
@needs_kitti
def test_replay_command_with_pointrcnn_detections(tmp_path):
    done = subprocess.run([sys.executable, "-m", "motsfusion_jax", "replay", "--kitti-root", str(KITTI), "--seq", "0003",
                           "--frames", "20:23", "--detections", "pointrcnn", "--out", str(tmp_path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert validate([tmp_path]).ok
    assert len(read_tracking_labels(tmp_path / "label_02" / "0003.txt")) > 0


@needs_kitti
def test_rendered_boxes_match_kitti_2d_labels():
    ious = []
    for seq in ("0001", "0009", "0020"):
        scene = replay_kitti(KITTI, seq, frames=(0, 60))
        labels = [l for l in read_tracking_labels(KITTI / "label_02" / f"{seq}.txt") if l.frame < 60]
        camera = PinholeCamera(scene.calib.P2, scene.image_size)
        for t in range(0, 60, 6):
            render = render_frame(scene.boxes[t], camera, float(scene.ground_y[t]))
            by_track = {b.track_id: k for k, b in enumerate(scene.boxes[t])}
            for lab in labels:
                if lab.frame == t and lab.type == "Car" and lab.occluded == 0 and lab.truncated == 0:
                    ious.append(_iou(render.box2d[by_track[lab.track_id]], lab.box))
    assert len(ious) > 50
    assert np.median(ious) >= 0.75, np.median(ious)


def _iou(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


@needs_kitti
def test_replay_flow_is_consistent_on_real_trajectories():
    scene = replay_kitti(KITTI, "0001", frames=(100, 106))
    source = generate(scene)[1]
    share, n = flow_consistency(source, scene, 2)
    assert n > 1000 and share >= 0.95


@needs_kitti
def test_poses_are_camera_to_world():
    scene = replay_kitti(KITTI, "0001")
    world, camera = {}, {}
    for t, boxes in enumerate(scene.boxes):
        for b in boxes:
            if b.kind == "Car":
                p = np.append(np.asarray(b.location), 1.0)
                world.setdefault(b.track_id, []).append((scene.poses[t] @ p)[[0, 2]])
                camera.setdefault(b.track_id, []).append(p[[0, 2]])
    static = [
        k for k, w in world.items()
        if len(w) >= 10 and np.ptp(np.array(w), axis=0).max() <= 0.6 and np.ptp(np.array(camera[k]), axis=0).max() >= 3.0
    ]
    assert len(static) >= 5, static


@pytest.mark.slow
def test_an_interrupted_render_leaves_the_previous_sequence_whole(tmp_path, monkeypatch):
    import motsfusion_jax.scenes.write as write

    root = tmp_path / "root"
    write.write_sequence(synth_street(seed=1, num_frames=3), SensorConfig(seed=1), root, progress=False)
    before = {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(write, "write_tracking_labels", interrupted)  # the render's last text file
    with pytest.raises(KeyboardInterrupt):
        write.write_sequence(synth_street(seed=2, num_frames=4), SensorConfig(seed=2, depth=DepthModel(kind="lidar")), root,
                             progress=False)
    after = {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file() and ".rendering-" not in str(p)}
    assert after == before  # nothing of the new render is in place
    assert validate([root]).ok
    monkeypatch.undo()
    write.write_sequence(synth_street(seed=2, num_frames=4), SensorConfig(seed=2, depth=DepthModel(kind="lidar")), root,
                         progress=False)
    assert not (root / "disparity" / "synth").exists() and len(list((root / "depth" / "synth").iterdir())) == 4
    assert not list(root.glob(".rendering-*")) and validate([root]).ok


def test_a_render_removes_only_the_staging_folders_of_gone_processes(tmp_path):
    import os

    import motsfusion_jax.scenes.write as write

    root = tmp_path / "root"
    dead, live, other = (root / ".rendering-synth.999999999", root / f".rendering-synth.{os.getppid()}",
                         root / ".rendering-synth2.999999999")
    for folder in (dead, live, other, root / ".rendering-synth"):
        (folder / "flow").mkdir(parents=True)
    write.write_sequence(synth_street(seed=1, num_frames=3), SensorConfig(seed=1), root, progress=False)
    assert not dead.exists() and not (root / ".rendering-synth").exists()
    assert live.exists() and other.exists()  # a render still running, another sequence's
    assert not (root / f".rendering-synth.{os.getpid()}").exists() and validate([root]).ok


@pytest.mark.parametrize("kind, level", [("stereo", None), ("lidar", None), ("stereo", 0)])
def test_what_a_render_announces_is_about_what_it_writes(tmp_path, kind, level):
    from motsfusion_jax.scenes import DepthModel, SensorConfig, expected_bytes, synth_street, write_sequence

    scene, config = synth_street(num_frames=4), SensorConfig(depth=DepthModel(kind=kind))
    written = write_sequence(scene, config, tmp_path, progress=False, png_compression=level)["bytes"]
    assert 0.8 < expected_bytes(scene, config, level) / written < 1.25


def test_the_crowd_is_walkers_in_groups_hiding_each_other_for_a_frame_to_a_few_dozen():
    """`synth_crowd`: a dozen or more pedestrians in view at a time, mostly 5 to 45 m away, hidden from
    view by each other, mostly for 1 to 30 frames; seeded."""
    from motsfusion_jax.scenes.write import occlusion_gaps

    scene = synth_crowd(seed=0)
    camera = PinholeCamera(scene.calib.P2, scene.image_size)
    visible, in_view, distances, per_frame, hidden_by = {}, {}, [], [], []
    for boxes in scene.boxes:
        r = render_frame(boxes, camera)
        walkers = [k for k, b in enumerate(boxes) if b.kind == "Pedestrian"]
        for k in walkers:
            visible.setdefault(boxes[k].track_id, {})[len(per_frame)] = int(r.visible_area[k])
            in_view.setdefault(boxes[k].track_id, {})[len(per_frame)] = int(r.full_area[k])
            if r.visible_area[k] >= 20:
                distances.append(np.hypot(boxes[k].location[0], boxes[k].location[2]))
            elif r.full_area[k] >= 200:  # in view and hidden: by whom (the instances over its own silhouette's box)
                x0, y0, x1, y1 = image_crop(boxes[k], camera)[:4]
                ids, counts = np.unique(r.instance[y0:y1, x0:x1], return_counts=True)
                hider = ids[np.argmax(np.where(ids >= 0, counts, 0))]
                hidden_by.append(boxes[hider].kind)
        per_frame.append(sum(r.visible_area[k] >= 20 for k in walkers))
    gaps = [g["length"] for g in occlusion_gaps(visible, in_view)]
    assert np.mean(per_frame) >= 12
    assert 3.0 <= np.percentile(distances, 5) and np.percentile(distances, 95) <= 46.0
    assert len(gaps) >= 40 and np.mean(np.asarray(gaps) <= 30) >= 0.9 and min(gaps) == 1
    assert np.mean(np.asarray(hidden_by) == "Pedestrian") >= 0.8  # the crowd hides itself, not the parked cars
    again, other = synth_crowd(seed=0), synth_crowd(seed=1)
    assert [b.location for b in again.boxes[50]] == [b.location for b in scene.boxes[50]]
    assert [b.location for b in other.boxes[50]] != [b.location for b in scene.boxes[50]]
