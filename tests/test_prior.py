"""The learned motion prior: its file, its training data, its training, and gradients through merging."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_merging import passing  # noqa: F401  (the fixture: a car passing behind a wall)

from motsfusion_jax.core.learned_prior import new_prior
from motsfusion_jax.core.motion import constant_turn_path
from motsfusion_jax.core.motion_model import ConstantTurn
from motsfusion_jax.prior.data import HISTORY, PriorSamples, samples_file, samples_folder
from motsfusion_jax.prior.training import TrainConfig, evaluate, prediction_errors, predictions, train_prior
from motsfusion_jax.tracking import motion_files

KITTI = Path(__file__).resolve().parents[2] / "shared" / "kitti"


def _constant_turn_samples(n=160, horizon=12, gain=0.7, seed=0):
    """Ends whose measured steps overstate the true speed by 1 / gain: the true path is the
    constant-turn path of the median step with its translation scaled by ``gain``."""
    rng = np.random.default_rng(seed)
    length = 8
    speed = rng.uniform(0.3, 1.5, n)
    heading = rng.uniform(-np.pi, np.pi, n)
    turn = rng.uniform(-0.03, 0.03, n)
    step = np.stack([speed * np.cos(heading), speed * np.sin(heading), turn], -1)
    steps = step[:, None, :] + rng.normal(0, 0.01, (n, length, 3)) * [1, 1, 0.1]
    centre = rng.uniform(-20, 20, (n, 2))
    backward = np.arange(n) % 2 == 1
    true = step.copy()
    true[:, :2] *= gain
    targets = np.zeros((n, horizon, 2))
    for b in (False, True):
        rows = backward == b
        path, _ = constant_turn_path(jnp.asarray(true[rows]), jnp.asarray(centre[rows]), jnp.arange(1, horizon + 1), b)
        targets[rows] = np.asarray(path)
    return PriorSamples(
        steps=steps.astype(np.float32), valid=np.ones((n, length), bool), centre=centre,
        covariance=np.tile(0.05 * np.eye(2), (n, 1, 1)), class_id=np.ones(n, np.int32), backward=backward,
        targets=targets.astype(np.float32), target_valid=np.ones((n, horizon), bool),
        history=np.full((n, HISTORY, 2), np.nan, np.float32), sequence=np.array(["syn"] * n), tracklet=np.arange(n),
        truth=np.arange(n), frame=np.zeros(n, int), pairs=np.zeros((0, 2), int), gap=np.zeros(0, int), same=np.zeros(0, bool))


@pytest.fixture(scope="module")
def synthetic():
    return _constant_turn_samples()


@pytest.fixture(scope="module")
def trained(synthetic):
    return train_prior(synthetic, _constant_turn_samples(seed=1), TrainConfig(width=16, epochs=120, learning_rate=1e-2),
                       progress=False)


@pytest.mark.slow
def test_an_untrained_prior_predicts_the_constant_turn_model(synthetic):
    prior = new_prior(jax.random.key(0))
    ours, paper = predictions(prior, synthetic), predictions(ConstantTurn(0.3, 1.0), synthetic)
    np.testing.assert_allclose(ours[0], paper[0], atol=1e-5)
    np.testing.assert_allclose(ours[1], paper[1], atol=0.01)  # the initial rho: about 3e-4 m^2 per frame


@pytest.mark.slow
def test_training_on_constant_turn_paths_recovers_them(synthetic, trained):
    held_out = _constant_turn_samples(seed=1)
    assert trained.train_loss[-1] < trained.train_loss[0] - 1.0
    assert trained.val_loss[trained.best_epoch] == min(trained.val_loss)
    before = prediction_errors(*predictions(ConstantTurn(), held_out), held_out, horizons=(12,))["cars"][12]
    after = prediction_errors(*predictions(trained.prior, held_out), held_out, horizons=(12,))["cars"][12]
    # the measured steps overstate the speed by 1 / 0.7: the constant-turn model misses by metres
    assert before["fde"] > 2.0
    assert after["fde"] < 0.25 * before["fde"]
    assert after["nll"] < before["nll"]
    assert evaluate(trained.prior, held_out) < evaluate(ConstantTurn(), held_out)


@pytest.mark.slow
def test_the_prior_round_trips_through_its_file(tmp_path, synthetic, trained):
    path = tmp_path / "prior.eqx"
    motion_files.save(trained.prior, path)
    back = motion_files.load(path)
    for a, b in zip(predictions(trained.prior, synthetic), predictions(back, synthetic)):
        np.testing.assert_array_equal(a, b)
    assert back.details["width"] == 16 and back.process_noise == trained.prior.process_noise
    header = json.loads(path.read_bytes().split(b"\n", 1)[0])
    assert header["format"] == "motsfusion-jax motion model" and header["builder"] == "learned-prior"
    (tmp_path / "text.eqx").write_text("hello\n")
    with pytest.raises(ValueError, match=r"text.eqx: not a motion model file"):
        motion_files.load(tmp_path / "text.eqx")
    (tmp_path / "short.eqx").write_bytes(path.read_bytes()[:-40])
    with pytest.raises(ValueError, match=r"short.eqx: the model's weights cannot be read"):
        motion_files.load(tmp_path / "short.eqx")


def test_samples_select_and_concatenate_keep_the_pairs(synthetic):
    s = synthetic.select(np.arange(10))
    s.pairs, s.gap, s.same = np.array([[0, 1], [2, 9]]), np.array([3, 4]), np.array([True, False])
    both = PriorSamples.concatenate([s, s])
    assert len(both) == 20 and both.pairs.tolist() == [[0, 1], [2, 9], [10, 11], [12, 19]]
    part = both.select(np.arange(10, 13))
    assert part.pairs.tolist() == [[0, 1]] and part.same.tolist() == [True]


@pytest.mark.slow
def test_samples_of_a_car_behind_a_wall_have_its_true_future():
    from test_merging import MISSED, PERFECT, SPEED, TRACKLETS, _car, _scene

    from motsfusion_jax.prior.data import sequence_samples
    from motsfusion_jax.scenes import FlowModel, SensorConfig, generate
    from motsfusion_jax.tracking import build_tracklets, fuse

    scene = _scene("pass", lambda t: [_car(1, -10.0 + SPEED * t)], {t: {1} for t in MISSED})
    seq, source = generate(scene, SensorConfig(detector=PERFECT, flow=FlowModel(exact=True)))
    tracklets = build_tracklets(seq, TRACKLETS)
    samples = sequence_samples(scene, source, seq, tracklets, fuse(seq, tracklets), horizon=6)
    assert len(samples) >= 2 and set(samples.truth) == {1}
    for row in range(len(samples)):
        ok = samples.target_valid[row]
        sign = -1 if samples.backward[row] else 1
        k = np.arange(1, 7)[ok]
        # the ground truth moves 0.8 m per frame along x, from the measured centre
        np.testing.assert_allclose(samples.targets[row, ok] - samples.centre[row], np.stack([sign * SPEED * k, 0 * k], 1), atol=1e-4)
    # the end before the wall and the start after it are one object: a true merge candidate
    assert samples.same.any()


@pytest.mark.slow
def test_candidate_scores_are_differentiable_in_the_prior_weights(passing):
    import equinox as eqx

    from motsfusion_jax.core.motion_model import candidate_distances
    from motsfusion_jax.tracking import MergeConfig
    from motsfusion_jax.tracking.merging import end_states, extrapolation_steps, tracklet_ends

    seq, tracklets, motions = passing
    prior = new_prior(jax.random.key(1), width=8)
    last = prior.mlp.layers[-1]
    prior = eqx.tree_at(lambda p: p.mlp.layers[-1].weight, prior, 0.1 * jax.random.normal(jax.random.key(2), last.weight.shape))
    config = MergeConfig()
    ends = tracklet_ends(tracklets, motions, config, prior)
    order = sorted(ends.values(), key=lambda e: e.end.frame)
    pairs = [(a, b) for a in order for b in order if 1 <= b.start.frame - a.end.frame <= config.max_gap]
    assert pairs and any(a.end.features is not None for a, _ in pairs)
    earlier = end_states([a.end for a, _ in pairs], len(pairs))
    later = end_states([b.start for _, b in pairs], len(pairs))
    gaps = np.array([b.start.frame - a.end.frame for a, b in pairs])
    steps = extrapolation_steps(config)
    params, static = eqx.partition(prior, eqx.is_inexact_array)

    def total(p):
        return jnp.sum(candidate_distances(eqx.combine(p, static), earlier, later, gaps, steps)[0])

    grad = jax.grad(total)(params)
    leaves = jax.tree_util.tree_leaves(grad)
    assert all(np.all(np.isfinite(g)) for g in leaves) and any(np.any(g != 0) for g in leaves)
    # the directional derivative along a random direction equals central finite differences (float64)
    keys = jax.random.split(jax.random.key(3), len(leaves))
    direction = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(params),
                                             [jax.random.normal(k, g.shape, jnp.float64) for k, g in zip(keys, leaves)])
    p64 = jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), params)
    along = sum(float(jnp.sum(g * d)) for g, d in zip(leaves, jax.tree_util.tree_leaves(direction)))
    eps = 1e-5
    shifted = lambda s: jax.tree_util.tree_map(lambda x, d: x + s * d, p64, direction)
    fd = (float(total(shifted(eps))) - float(total(shifted(-eps)))) / (2 * eps)
    assert along == pytest.approx(fd, rel=1e-4, abs=1e-6)


@pytest.mark.slow
@pytest.mark.skipif(not (KITTI / "poses" / "0000.txt").is_file(), reason="needs ../shared/kitti")
def test_train_prior_command_trains_on_kept_samples_and_refuses_bad_arguments(tmp_path, capsys):
    from motsfusion_jax.front.cli import main

    folder = samples_folder(tmp_path / "samples")
    folder.mkdir(parents=True)
    _constant_turn_samples(n=40).save(samples_file(folder, KITTI, "0000"))
    _constant_turn_samples(n=40, seed=1).save(samples_file(folder, KITTI, "0001"))
    common = ["train-prior", "--kitti-root", str(KITTI), "--samples", str(tmp_path / "samples"), "--epochs", "3", "--width", "8"]
    out = tmp_path / "p.eqx"
    assert main(common + ["--seqs", "0000", "--val-seqs", "0001", "--out", str(out)]) == 0
    said = capsys.readouterr()
    assert "40 tracklet ends from 1 sequence(s) for training, 40 from 1 for validation" in said.err
    assert "warning: only 40 tracklet ends to train on" in said.err
    assert "NLL per (end, frame), validation" in said.out and out.is_file() and out.with_suffix(".png").is_file()
    assert motion_files.load(out).details["trained_on"] == ["0000"]
    assert main(common + ["--seqs", "0000", "--val-seqs", "0000", "--out", str(out)]) == 2
    assert "--val-seqs repeats training sequence(s) 0000" in capsys.readouterr().err
    assert main(common + ["--seqs", "0000", "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(common + ["--seqs", "9999", "--out", str(out)]) == 2
    assert "no KITTI sequence 9999" in capsys.readouterr().err


def test_kept_samples_are_those_of_the_same_input_files(tmp_path):
    import shutil

    for part in ("calib", "poses", "label_02"):
        (tmp_path / part).mkdir()
        (tmp_path / part / "0007.txt").write_text(f"{part} as it was\n")
    folder = samples_folder(tmp_path / "samples")
    before = samples_file(folder, tmp_path, "0007")
    assert samples_file(folder, tmp_path, "0007") == before and before.name.startswith("0007-")
    other = tmp_path / "copy"
    shutil.copytree(tmp_path, other, ignore=shutil.ignore_patterns("copy", "samples"))
    assert samples_file(folder, other, "0007") == before  # the same data under another root: the same samples
    (tmp_path / "label_02" / "0007.txt").write_text("labels changed\n")
    assert samples_file(folder, tmp_path, "0007") != before  # changed labels are replayed again, never reused


EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _fake_root(tmp_path: Path, names=("0007", "0008")) -> Path:
    """A KITTI folder whose files only key the kept samples (the commands below replay nothing)."""
    root = tmp_path / "kitti"
    for part in ("calib", "poses", "label_02"):
        (root / part).mkdir(parents=True)
        for name in names:
            (root / part / f"{name}.txt").write_text(f"{part} {name}\n")
    folder = samples_folder(tmp_path / "samples")
    folder.mkdir(parents=True)
    for k, name in enumerate(names):
        _constant_turn_samples(n=60, seed=k).save(samples_file(folder, root, name))
    return root


@pytest.mark.slow
def test_a_model_file_of_your_own_trains_saves_and_tracks_as_a_file(tmp_path, synthetic):
    from motsfusion_jax.front.commands.train_prior import model_file as _model_file
    from motsfusion_jax.prior.training import train_model
    from motsfusion_jax.tracking.config import MergeConfig

    module, model = _model_file(EXAMPLES / "gain_prior.py")
    result = train_model(model, synthetic, None, TrainConfig(epochs=60, learning_rate=3e-2), progress=False)
    # the samples' measured steps overstate the true speed by 1 / 0.7: the learned car gain finds it
    assert float(jnp.exp(result.prior.log_gain[1])) == pytest.approx(0.7, abs=0.03)
    assert evaluate(result.prior, synthetic) < evaluate(model, synthetic) - 1.0
    path = tmp_path / "gain.eqx"
    motion_files.save(result.prior, path, source=EXAMPLES / "gain_prior.py", config=MergeConfig(), info={"epochs": 60})
    settings = motion_files.read_header(path)["merging"]  # the settings it was built with, per-class ones as both classes' values
    assert settings["threshold"] == {"car": 3.0, "pedestrian": 0.7} and settings["process_noise"] == MergeConfig().process_noise
    back = motion_files.load(str(path))  # as track --motion-model gain.eqx
    for a, b in zip(predictions(result.prior, synthetic), predictions(back, synthetic)):
        np.testing.assert_array_equal(a, b)
    (tmp_path / "short.eqx").write_bytes(path.read_bytes()[:-20])
    with pytest.raises(ValueError, match="short.eqx: the model's weights cannot be read"):
        motion_files.load(str(tmp_path / "short.eqx"))


@pytest.mark.slow
def test_the_built_in_prior_as_a_model_file_trains_what_train_prior_trains(synthetic):
    from motsfusion_jax.front.commands.train_prior import model_file as _model_file
    from motsfusion_jax.prior.training import train_model

    config = TrainConfig(epochs=2)
    _, model = _model_file(EXAMPLES / "mlp_prior.py")
    ours, builtin = train_model(model, synthetic, None, config, progress=False), train_prior(synthetic, None, config, progress=False)
    for a, b in zip(predictions(ours.prior, synthetic), predictions(builtin.prior, synthetic)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)


@pytest.mark.slow
def test_train_prior_with_a_model_file_and_eval_prior_and_export_commands(tmp_path, capsys):
    from motsfusion_jax.front.cli import main

    root = _fake_root(tmp_path)
    common = ["--kitti-root", str(root), "--samples", str(tmp_path / "samples")]
    out = tmp_path / "gain.eqx"
    assert main(["train-prior", *common, "--seqs", "0007", "--val-seqs", "0008", "--epochs", "5",
                 "--model", str(EXAMPLES / "gain_prior.py"), "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["eval-prior", *common, "--seqs", "0008", "--model", str(out), "--horizons", "5,10",
                 "--json", str(tmp_path / "e.json")]) == 0
    said = capsys.readouterr().out
    assert "60 tracklet ends of 0008" in said and "constant turn (" in said and "Kalman CV" in said and "straight line" in said
    errors = json.loads((tmp_path / "e.json").read_text())["errors"]
    assert set(errors[str(out)]["cars"]) == {"5", "10"} and errors[str(out)]["cars"]["10"]["ends"] == 60
    assert main(["eval-prior", *common, "--seqs", "0008", "--horizons", "50"]) == 2
    assert "reaches past it" in capsys.readouterr().err
    npz = tmp_path / "ends.npz"
    assert main(["export-prior-data", *common, "--seqs", "0007,0008", "--out", str(npz)]) == 0
    with np.load(npz) as data:
        assert data["features"].shape[0] == 120 and list(data["feature_names"])[0] == "speed"
        assert set(data["sequence"]) == {"syn"} and data["targets"].shape == (120, 12, 2)
    assert main(["train-prior", *common, "--seqs", "0007", "--model", str(tmp_path / "none.py"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--model {tmp_path / 'none.py'}: no such file" in err


def test_a_model_file_with_plain_annotations_loads_and_a_broken_one_names_its_line(tmp_path):
    plain = tmp_path / "plain.py"
    plain.write_text("import equinox as eqx\nfrom motsfusion_jax.core.motion_model import ConstantTurn\n\n\n"
                     "class Scaled(eqx.Module):\n    inner: ConstantTurn\n    scale: float = 2.0\n\n"
                     "    def summarise(self, *args, **kwargs):\n        return self.inner.summarise(*args, **kwargs)\n\n"
                     "    def predict(self, state, k, backward):\n        return self.inner.predict(state, k, backward)\n\n\n"
                     "def motion_model(config):\n    return Scaled(ConstantTurn(config.process_noise))\n")
    model = motion_files.load(plain)
    assert type(model).__name__ == "Scaled" and model.scale == 2.0
    cases = {"syntax.py": ("x = 1\ndef motion_model(config)\n    pass\n", r"syntax.py:2: not valid Python"),
             "top.py": ("x = 1\nimport no_such_module_here\n", r"top.py:2: running the file: ModuleNotFoundError"),
             "fails.py": ("def motion_model(config):\n    return 1 / 0\n", r"fails.py:2: motion_model\(config\) failed: ZeroDivisionError"),
             "none.py": ("x = 1\n", r"none.py: defines no function motion_model"),
             "other.py": ("def motion_model(config):\n    return 3\n", r"other.py: motion_model\(config\) returned int")}
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(motion_files.MotionModelError, match=message):
            motion_files.load(tmp_path / name)


def test_the_shipped_prior_and_the_earlier_prior_format_load_to_the_same_weights(tmp_path):
    import equinox as eqx

    shipped = motion_files.load("learned")
    header = motion_files.read_header(motion_files.SHIPPED_PRIOR)
    assert header["format"] == motion_files.FORMAT and header["builder"] == "learned-prior"
    # the earlier prior format: its own header line, then the same leaves
    old = {"format": motion_files.PRIOR_FORMAT, "version": 1, "features": header["features"],
           "process_noise": header["process_noise"], "width": header["width"], "depth": header["depth"], **header["info"]}
    leaves = motion_files.SHIPPED_PRIOR.read_bytes().split(b"\n", 1)[1]
    (tmp_path / "old.eqx").write_bytes((json.dumps(old) + "\n").encode() + leaves)
    back = motion_files.load(tmp_path / "old.eqx")
    assert eqx.tree_equal(back, shipped) and back.details == shipped.details
