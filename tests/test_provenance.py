"""Every result says what made it: version, git checkout, configuration, mode, evidence, motion model, inputs."""

import json

from motsfusion_jax import __version__
from motsfusion_jax.front.cli import main
from motsfusion_jax.tracking import load_config


def test_details_carry_the_provenance_and_eval_prints_it(tmp_path, capsys):
    data, out = tmp_path / "data", tmp_path / "res"
    assert main(["synth", "--frames", "4", "--out", str(data)]) == 0
    config = tmp_path / "mine.toml"
    config.write_text("[merging]\nthreshold = {car = 2.25}\n[boxes.confirmation]\nmin_detections = {car = 7}\n")
    assert main(["track", "--seq-root", str(data), "--out", str(out), "--mode", "nofill", "--config", str(config),
                 "--workers", "1"]) == 0
    made = json.loads((out / "details" / "synth.json").read_text())["provenance"]
    assert made["version"] == __version__ and made["mode"] == "nofill" and made["evidence"] == "depth"
    assert made["motion_model"] == {"name": "constant-turn"} and made["input_root"] == str(data.resolve())
    # the configuration is the whole effective one, as a file load_config reads back
    (tmp_path / "back.toml").write_text(made["config"])
    back, given = load_config(tmp_path / "back.toml"), load_config(config)
    assert back == given and back.merging.threshold.car == 2.25 and dict(back.boxes.confirmation)["min_detections"].car == 7
    capsys.readouterr()
    assert main(["eval", "--gt", str(data), "--results", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"made by motsfusion-jax {__version__}" in said and "mode nofill" in said and "(synth)" in said
    (out / "details" / "synth.json").unlink()
    assert main(["eval", "--gt", str(data), "--results", str(out)]) == 0
    assert "provenance unknown for synth" in capsys.readouterr().out


def test_a_measurement_records_its_commit_versions_and_a_command_without_machine_paths(tmp_path, monkeypatch):
    from motsfusion_jax.tracking.provenance import public_command, run_provenance

    kitti = tmp_path / "kitti"
    kitti.mkdir()
    monkeypatch.delenv("MOTSFUSION_KITTI_ROOT", raising=False)
    assert public_command(f"python b.py --kitti-root {kitti} --repeats 3") == "python b.py --kitti-root $MOTSFUSION_KITTI_ROOT --repeats 3"
    monkeypatch.setenv("MOTSFUSION_KITTI_ROOT", str(kitti))
    assert public_command(f"python b.py --seq-root {kitti}/label_02 --out /tmp/x") == \
        "python b.py --seq-root $MOTSFUSION_KITTI_ROOT/label_02 --out /tmp/x"
    made = run_provenance(f"python b.py --kitti-root {kitti}")
    assert made["command"] == "python b.py --kitti-root $MOTSFUSION_KITTI_ROOT" and made["version"] == __version__
    assert made["packages"]["jax"] and made["packages"]["numpy"] and set(made) == {"git", "version", "python", "packages", "command"}
