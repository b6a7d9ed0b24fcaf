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
