"""``python -m marl_viv.bench report``: results pages generated from the committed JSON, and kept in step with it."""

import json
from pathlib import Path

import pytest

from marl_viv.experiments import bench
from marl_viv.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent


def _underactuated(score: float) -> dict:
    row = {"case": "main", "seed": 3, "delta_u": 0.7031, "delta_d": 0.9612, "train_delta_u": 0.70,
           "train_delta_d": 0.95, "score": score, "ratio": 0.972, "robust_worst": 61.25, "robust_mean": 88.04,
           "env_steps": 6541312, "passed": False}
    return {"results": [row], "passed": {"main": 0}, "passed_nominal": {"main": 1}, "seeds": [3], "ratio": 0.95,
            "delta_d_min": 0.85, "command": "python -m marl_viv.bench underactuated --seeds 3", "machine": "a test CPU",
            "baselines": {"main": {"score": 93.56, "law": "a square wave", "robust_worst": 72.2, "robust_mean": 90.2}}}


def test_the_committed_results_pages_match_their_json():
    """Every benchmarks/results/TOPIC.md is what its JSON generates (edit the JSON, rerun the report)."""
    assert bench.main(["report", "--results", str(ROOT / "benchmarks" / "results"), "--check"]) == 0


def test_a_page_shows_each_result_and_goes_stale_when_its_json_changes(tmp_path, capsys):
    (tmp_path / "underactuated").mkdir()
    src = tmp_path / "underactuated" / "bench.json"
    src.write_text(json.dumps(_underactuated(90.92)))
    (tmp_path / "underactuated" / "baseline-x.json").write_text(json.dumps({"task": "x", "best": {}}))  # skipped
    assert bench.main(["report", "--results", str(tmp_path)]) == 0
    page = (tmp_path / "underactuated.md").read_text()
    assert "Command: `python -m marl_viv.bench underactuated --seeds 3`" in page and "Machine: a test CPU." in page
    assert "| main | 3 | 70.3 / 96.1 | 70.0 / 95.0 | 90.9 | 0.97 | 61.2 / 88.0 | 6,541,312 | no |" in page
    assert "passed (nominal and robust criteria): main 0/1" in page and "over R worst 72.2, mean 90.2" in page
    assert "baseline-x" not in page
    assert bench.main(["report", "--results", str(tmp_path), "--check"]) == 0
    src.write_text(json.dumps(_underactuated(85.0)))
    capsys.readouterr()
    assert bench.main(["report", "--results", str(tmp_path), "--check"]) == 1
    assert "out of date" in capsys.readouterr().out


def test_report_refuses_a_missing_folder_and_a_damaged_file(tmp_path):
    with pytest.raises(ConfigError, match="--results .* is not a folder"):
        bench.main(["report", "--results", str(tmp_path / "nope")])
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "bench.json").write_text('{"results": [')
    with pytest.raises(ConfigError, match="not readable JSON"):
        bench.main(["report", "--results", str(tmp_path)])


def test_each_bench_result_records_its_command_and_machine():
    from marl_viv.experiments import bench_report

    assert bench_report.command(["underactuated", "--seeds", "0,1"]) == \
        "python -m marl_viv.bench underactuated --seeds 0,1"
    m = bench_report.machine()
    assert "CPUs" in m and "torch" in m
