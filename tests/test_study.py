"""python -m marl_viv.study: the pipeline with tiny budgets (--quick), resume-by-skipping, Ray when installed."""

import json
import subprocess
import sys

import pytest

ENV_CMD = [sys.executable, "-m", "marl_viv.study"]


def study(*args, timeout=900):
    import os

    return subprocess.run([*ENV_CMD, *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})


@pytest.mark.timeout(1200)
def test_quick_study_runs_reports_and_skips_finished_trials(tmp_path):
    out = tmp_path / "study"
    docs = tmp_path / "docs" / "results.md"
    res = study("fully_actuated", "--quick", "--seeds", "0", "--out", str(out), "--no-ray", "--docs", str(docs))
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    md = (out / "results.md").read_text()
    # the documentation's copy: the same page, its figures linked from where it lies
    assert docs.read_text() == md.replace("](fully_actuated_", "](../study/fully_actuated_")
    assert "## fully_actuated" in md and "--quick" in md
    for row in ("| sb3_ppo | paper |", "| ppo | fast |", "| mappo | fast |",
                "| best classical law, fully_actuated | search ("):
        assert row in md
    assert (out / "baselines" / "fully_actuated-quick.json").exists()
    assert (out / "fully_actuated_curves.png").stat().st_size > 1000
    assert (out / "fully_actuated_commands.png").stat().st_size > 1000      # deployment command histograms
    assert "vs paper |" in md and md.count("- sb3_ppo (paper) seed 0: ") == 1   # per-trial control laws
    assert "No discussion written for this run" in md
    inv = [json.loads(x) for x in (out / "invocations.jsonl").read_text().splitlines()]
    assert inv[0]["trials"] == 3 and inv[0]["trials_finished"] == 3 and inv[0]["wall_s"] > 0
    runs = sorted((out / "trials" / "fully_actuated").glob("*-s0"))
    assert len(runs) == 3 and all((r / "summary.json").exists() and (r / "eval.json").exists() for r in runs)
    mtimes = [(r / "summary.json").stat().st_mtime for r in runs]
    again = study("fully_actuated", "--quick", "--seeds", "0", "--out", str(out), "--no-ray")
    assert again.returncode == 0 and "3/3 trials finished" in again.stdout
    assert "trials: 3 done, 0 running, 0 left" in again.stdout and "trials: 1 done, 0 running, 2 left" in res.stdout
    assert [(r / "summary.json").stat().st_mtime for r in runs] == mtimes     # finished trials were skipped
    inv = [json.loads(x) for x in (out / "invocations.jsonl").read_text().splitlines()]
    assert len(inv) == 2 and inv[1]["trials_todo"] == 0 and not inv[1]["interrupted"]
    # the time of the run that trained them
    assert "finished 3 (of 3 to run) of 3 trials" in (out / "results.md").read_text()
    # another study run alone keeps this one on the page, from trials.json, its curves figure untouched
    before, fig = json.loads((out / "trials.json").read_text()), (out / "fully_actuated_curves.png").stat().st_mtime
    other = study("sensitivity", "--quick", "--seeds", "0", "--limit", "1", "--out", str(out), "--no-ray")
    assert other.returncode == 0, other.stdout[-2000:] + other.stderr[-2000:]
    md2 = (out / "results.md").read_text()
    assert md2.index("## sensitivity") < md2.index("## fully_actuated")
    assert md2.split("## fully_actuated")[1].split("\n## ")[0] == md.split("## fully_actuated")[1].split("\n## ")[0]
    after = json.loads((out / "trials.json").read_text())
    assert {k: v for k, v in after.items() if k.startswith("fully_actuated/")} == \
        {f"fully_actuated/{k}": v for k, v in before.items()}
    assert (out / "fully_actuated_curves.png").stat().st_mtime == fig


def test_unknown_study_is_a_clear_error():
    res = study("sensitivty", "--quick")
    assert res.returncode == 2 and "Did you mean 'sensitivity'" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize("args, says", [(("--workers", "0"), "--workers 0"), (("--seeds", "a,b"), "--seeds 'a,b'"),
                                        (("--seeds", ","), "names no seed"), (("--limit", "0"), "--limit 0")])
def test_bad_study_options_are_clear_errors(tmp_path, args, says):
    res = study("sensitivity", "--quick", "--out", str(tmp_path / "s"), *args)
    assert res.returncode == 2 and says in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "s").exists()         # nothing written


@pytest.mark.timeout(1200)
def test_two_trial_study_through_ray(tmp_path):
    pytest.importorskip("ray", reason="the optional sweep extra (pip install 'marl_viv[sweep]') is not installed")
    out = tmp_path / "study"
    res = study("sensitivity", "--quick", "--seeds", "0", "--limit", "2", "--workers", "2", "--out", str(out))
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert "2/2 trials finished" in res.stdout and (out / "ray").exists()
    md = (out / "results.md").read_text()
    assert "lr=0.001 N_w=1" in md and "lr=0.0005 N_w=1" in md


def test_verdict_and_circular_phase_summaries():
    from marl_viv.experiments.study import _pm_deg, verdict

    conv = {"train_delta_u": 0.96, "train_delta_d": 0.94, "eval_delta_u": 0.97, "eval_delta_d": 0.70}
    stuck = {"train_delta_u": 0.30, "train_delta_d": 0.10}
    assert verdict("sensitivity", "lr=0.0002 N_w=30", [stuck]) == "agrees (did not converge)"
    assert verdict("sensitivity", "lr=0.001 N_w=1", [conv]).startswith("disagrees: converged (95 %)")
    assert verdict("sensitivity", "lr=0.0002 N_w=5", [conv]) == "agrees (+0 pts)"
    assert verdict("sensitivity", "lr=0.0002 N_w=10", [stuck]) == "worse (-65 pts)"
    # fully actuated: the paper's 96.2 / 94.4 % against the deployment
    assert verdict("fully_actuated", "ppo", [conv]) == "up agrees (+1 pts), down worse (-24 pts)"
    assert verdict("underactuated_inline", "equal ppo", [conv]).startswith("disagrees (upstream 97 %")
    assert verdict("fully_actuated", "ppo", []) == "-"
    assert _pm_deg([float("nan")]) == "-" and _pm_deg([350, 10]) == "0 +- 10"
    assert _pm_deg([0, 180]) == "no common phase" and _pm_deg([]) == "-"


def test_the_inline_study_runs_the_shipped_recipe_beside_the_plain_configs(tmp_path):
    """underactuated_inline has a row for curricula/inline_asym_scratch.yaml (the bench's inline_scratch case);
    --quick gives it a one-episode-per-stage copy of the curriculum."""
    from marl_viv.training import curriculum
    from marl_viv.experiments.study import trials

    full = [t for t in trials("underactuated_inline", [0, 1], False, tmp_path) if t.row == "asym recipe ppo"]
    assert [t.args for t in full] == [["--curriculum", "inline_asym_scratch"]] * 2
    assert full[0].name == "asym_recipe_ppo-fast-s0"
    (quick,) = [t for t in trials("underactuated_inline", [0], True, tmp_path) if t.row == "asym recipe ppo"]
    cur = curriculum.load(quick.args[1])
    assert [st.advance.episodes for st in cur.stages] == [1] and quick.args[2:4] == ["env.num_envs=8",
                                                                                    "train.num_steps_per_env=16"]
