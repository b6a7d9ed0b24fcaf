"""docs/results.md and the README's headline table are what the committed results JSON makes."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _report():
    spec = importlib.util.spec_from_file_location("report", ROOT / "benchmarks" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_documents_match_the_results_json(capsys):
    assert _report().main(["--check"]) == 0, capsys.readouterr().out


def test_check_notices_an_edited_figure(tmp_path, monkeypatch):
    report = _report()
    edited = tmp_path / "results.md"
    edited.write_text(report.RESULTS_MD.read_text().replace("| ", "| 1", 1))
    monkeypatch.setattr(report, "RESULTS_MD", edited)
    assert report.main(["--check"]) == 1


def test_the_code_a_result_measures_is_what_its_script_imports():
    report = _report()
    code = {p.relative_to(ROOT).as_posix() for p in report.measured_code(ROOT / "benchmarks" / "lof_speed.py")}
    assert {"src/motsfusion_jax/core", "src/motsfusion_jax/core/lof.py", "src/motsfusion_jax/scenes"} <= code
    assert not code & set(report.WRITERS)  # what writes the result is not what it measures
    # a helper script beside it counts too (experiments/common.py imports the tracker)
    assert "src/motsfusion_jax/tracking" in {p.relative_to(ROOT).as_posix() for p in report.measured_code(ROOT / "experiments" / "tune.py")}


def test_stale_results_are_named_with_their_files():
    lines = _report().stale_results()
    for line in lines[1:]:
        assert (ROOT / line.split(":")[0].strip()).is_file() and "commit(s) since" in line
