"""Curricula: warm starts are exact, space changes are refused, kill + resume matches an uninterrupted run."""

import copy
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from marl_viv import run_dir
from marl_viv.training import curriculum
from marl_viv.errors import ConfigError

TINY = ("{env.num_envs: 4, train.num_steps_per_env: 16, train.hidden: '[32,32]', train.eval_steps: 60, "
        "env.episode_steps: 32, train.save_interval: 1}")


def _yaml(tmp_path: Path, name="tiny2", algo="ppo", s2_extra="", episodes=(2, 3)) -> Path:
    p = tmp_path / f"{name}.yaml"
    p.write_text(f"""description: two tiny stages
base: underactuated_staggered
algo: {algo}
overrides: {TINY}
stages:
  - name: s1
    overrides: {{reward.w_u: 0.0, reward.w_d: 1.0}}
    advance: {{episodes: {episodes[0]}}}
  - name: s2
    overrides: {{reward.w_u: 0.2, reward.w_d: 0.8{s2_extra}}}
    advance: {{episodes: {episodes[1]}}}
    carry: [actor, critic, optimizer]
""")
    return p


def test_shipped_curricula_load_and_validate():
    from marl_viv.classical import laws

    names = curriculum.available()
    for required in ("staggered_2stage", "inline_asym", "fully_actuated", "randomised_then_nominal"):
        assert required in names
    for required in ("staggered_2stage_scratch", "inline_asym_scratch"):
        assert required in names
    cur = curriculum.load("staggered_2stage_scratch")        # the paper's two-stage curriculum from scratch
    assert [s.name for s in cur.stages] == ["downstream_only", "both_weighted"]
    assert [s.advance.episodes for s in cur.stages] == [200, 85]
    cfgs = curriculum.stage_configs(cur, "ppo")
    # the main job stays within 10 million env-steps
    # both stages train on deployment-like starts (stage 2 with 60 s episodes) with the command-rate penalty
    assert (cfgs[1].env.uncontrolled_fraction, cfgs[1].env.episode_steps, cfgs[0].env.uncontrolled_fraction) == \
        (0.25, 600, 0.25)
    assert (cfgs[0].reward.w_rate, cfgs[1].reward.w_rate) == (0.05, 0.05)
    steps = sum(st.advance.episodes * c.env.episode_steps * c.env.num_envs for st, c in zip(cur.stages, cfgs))
    assert steps == 200 * 256 * 64 + 85 * 600 * 64 <= 10_000_000
    assert (cfgs[0].reward.w_u, cfgs[0].reward.w_d, cfgs[1].reward.w_u, cfgs[1].reward.w_d) == (0.1, 0.9, 0.2, 0.8)
    assert all(c.env.arrangement == "staggered" and c.env.actuation == "underactuated" for c in cfgs)
    # the main job and the inline recipe: the task's robust law cloned with a clock at its frequency, fine-tuned
    # across plants with a plant-aware critic, 150 updates of 64 x 64 steps (the budget: <= 20 million),
    # the clone kept unless the fine-tuned policy scores better over R; the scratch recipe's final weights
    scratch_last = cfgs[-1]
    for name, law, stage, arrangement in (("staggered_2stage", "staggered_2stage_robust", "both_weighted",
                                           "staggered"), ("inline_asym", "inline_asym_robust", "asym", "inline")):
        cur = curriculum.load(name)
        (st,) = cur.stages
        (cfg,) = curriculum.stage_configs(cur, "ppo")
        assert (st.name, st.advance.budget, st.keep_better, st.select) == (stage, 150, True, "robust")
        assert (cfg.train.imitate_law, cfg.env.randomise.redraw, cfg.obs.critic_params) == (law, "episode", True)
        assert cfg.obs.clock_hz == pytest.approx(laws.resolve_law(cfg, law)["params"]["freq_hz_0"], rel=2e-3)
        assert 150 * cfg.train.num_steps_per_env * cfg.env.num_envs <= 20_000_000
        assert (cfg.env.arrangement, cfg.env.actuation, cfg.reward.w_u, cfg.reward.w_d, cfg.reward.w_rate) == \
            (arrangement, "underactuated", 0.2, 0.8, 0.05)
    assert (cfg.env.episode_steps, scratch_last.env.episode_steps) == (256, 600)
    (main_cfg,) = curriculum.stage_configs(curriculum.load("staggered_2stage"), "ppo")
    assert main_cfg.env.episode_steps == 600 and main_cfg.env.uncontrolled_fraction == 0.25
    for name in names:
        curriculum.stage_configs(curriculum.load(name), "ppo")


def test_unknown_curriculum_lists_the_available_ones():
    with pytest.raises(ConfigError, match=r"Unknown curriculum 'staggered_2stag'.*staggered_2stage.*Did you mean"):
        curriculum.load("staggered_2stag")
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--curriculum", "nope"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and "Available:" in res.stderr and "Traceback" not in res.stderr


def test_a_stage_that_changes_the_observation_size_is_refused(tmp_path):
    cur = curriculum.load(str(_yaml(tmp_path, s2_extra=", obs.history: 10")))
    with pytest.raises(ConfigError, match=r"stage 's2' sets obs.history=10 .* changes the observation"):
        curriculum.stage_configs(cur, "ppo")
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: fully_actuated\nstages:\n  - name: a\n    advance: {episodes: 1}\n    carry: [brain]\n")
    with pytest.raises(ConfigError, match="carry \\['brain'\\]"):
        curriculum.load(str(bad))


@pytest.mark.parametrize("advance, why", [("{budget: 0}", "budget = 0; give a whole number"),
                                          ("{budget: 2, episodes: 3}", "must give one of"),
                                          ("{episodes: 1.5}", "episodes = 1.5; give a whole number")])
def test_a_bad_advance_rule_is_refused(tmp_path, advance, why):
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"base: fully_actuated\nstages:\n  - name: a\n    advance: {advance}\n")
    with pytest.raises(ConfigError, match=re.escape(why)):
        curriculum.load(str(bad))


def test_a_budget_rule_counts_the_trainers_units_from_the_stage_start(tmp_path):
    """{budget: N}: N updates from the count the stage starts at (a warm start keeps the count), and the schedules
    see the fraction of those N, as a plain run's do."""
    from marl_viv.training.curriculum_run import run_curriculum

    path = tmp_path / "b.yaml"
    path.write_text("base: fully_actuated\noverrides: {env.num_envs: 4, train.num_steps_per_env: 16, "
                    "train.hidden: '[32,32]', env.episode_steps: 32}\nstages:\n"
                    "  - {name: a, advance: {episodes: 1}}\n  - {name: b, advance: {budget: 3}}\n")
    cur = curriculum.load(str(path))
    seen = []

    def on_start(si, tr):
        if si == 1:
            orig = tr.iterate

            def iterate():
                seen.append((tr.iteration, round(tr.progress, 6)))
                return orig()
            tr.iterate = iterate
    out = run_curriculum(cur, curriculum.stage_configs(cur, "ppo"), tmp_path / "run", False, on_stage_start=on_start)
    assert [e["iteration"] for e in out["stage_ends"]] == [2, 5]
    assert seen == [(2, 0.0), (3, round(1 / 3, 6)), (4, round(2 / 3, 6))]
    assert out["stage_ends"][1]["reason"] == "budget 3 reached"


@pytest.mark.parametrize("start_wins", [True, False])
def test_keep_better_ends_a_surrogate_stage_with_the_better_of_its_start_and_its_end(tmp_path, monkeypatch,
                                                                                      start_wins):
    """keep_better on the surrogate: the stage's start and end are validated by its select; the winner is the
    trainer going on and the stage's last checkpoint, and the verdict is in the stage's end record."""
    from marl_viv.training import curriculum_run

    path = tmp_path / "k.yaml"
    path.write_text(f"base: fully_actuated\noverrides: {TINY}\nstages:\n"
                    "  - {name: a, advance: {budget: 2}, keep_better: true, select: robust}\n")
    cur = curriculum.load(str(path))
    real, seen = curriculum_run.judge, []

    def judge(stage, cfg, act, board, step, what):        # the real validation, with the order of merit set
        val = real(stage, cfg, act, board, step, what)
        seen.append((what.rsplit(", ", 1)[1], val["key"] == val["robust_mean"]))
        val["key"] = val["robust_mean"] = {"fine-tuned": 1.0, "its start": 2.0 if start_wins else 0.0}[seen[-1][0]]
        return val
    monkeypatch.setattr(curriculum_run, "judge", judge)
    run = tmp_path / "run"
    out = curriculum_run.run_curriculum(cur, curriculum.stage_configs(cur, "ppo"), run, False)
    assert seen == [("fine-tuned", True), ("its start", True)]     # select: robust judges by the mean over R
    verdict = out["stage_ends"][0]["keep_better"]
    assert (verdict["start"]["robust_mean"], verdict["fine_tuned"]["robust_mean"]) == (2.0 if start_wins else 0.0, 1.0)
    assert (verdict["by"], verdict["kept"]) == ("robust", "start" if start_wins else "fine-tuned")
    assert {"score", "delta_u", "delta_d", "robust_worst"} <= set(verdict["start"])
    snap = torch.load(run / "checkpoints" / "stage-0-start.pt", weights_only=False)["algs"][0]["actor_state_dict"]
    last = torch.load(run / "checkpoints" / "ckpt-2.pt", weights_only=False)
    got = last["algs"][0]["actor_state_dict"]
    assert all(torch.equal(snap[k], got[k]) for k in snap) == start_wins and last["iter"] == 2
    assert last["infos"]["keep_better"] == verdict


def test_keep_better_and_select_are_refused_where_they_mean_nothing(tmp_path):
    for stage, why in (("{name: a, advance: {episodes: 1}, population: 2, keep_better: true}", "not for a population"),
                       ("{name: a, advance: {episodes: 1}, select: robust}", "has neither"),
                       ("{name: a, advance: {episodes: 1}, rig: emulator, select: robust}", "deploying both on the")):
        bad = tmp_path / "bad.yaml"
        bad.write_text(f"base: fully_actuated\nstages:\n  - {stage}\n")
        with pytest.raises(ConfigError, match=why):
            curriculum.load(str(bad))


@pytest.mark.parametrize("algo", ["ppo", "mappo"])
def test_first_stage2_policy_equals_last_stage1_policy(tmp_path, algo):
    from marl_viv.training.curriculum_run import run_curriculum

    cur = curriculum.load(str(_yaml(tmp_path)))
    cfgs = curriculum.stage_configs(cur, algo)
    seen = {}

    def on_start(si, tr):
        seen[si] = {k: v.clone() for k, v in tr.algs[0].actor.state_dict().items()}, \
            {k: v.clone() for k, v in tr.algs[0].critic.state_dict().items()}, \
            copy.deepcopy(tr.algs[0].optimizer.state_dict()["state"])

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    out = run_curriculum(cur, cfgs, run, False, on_stage_start=on_start)
    end_of_s1 = torch.load(run / "checkpoints" / f"ckpt-{out['stage_ends'][0]['iteration']}.pt", weights_only=False)
    actor, critic, opt = seen[1]
    saved = end_of_s1["algs"][0]
    assert all(torch.equal(actor[k], saved["actor_state_dict"][k]) for k in actor)
    assert all(torch.equal(critic[k], saved["critic_state_dict"][k]) for k in critic)
    assert opt and all(torch.equal(opt[k]["exp_avg"], saved["optimizer_state_dict"]["state"][k]["exp_avg"])
                       for k in opt)
    assert not all(torch.equal(actor[k], seen[0][0][k]) for k in actor)   # stage 1 did train
    assert [e["stage"] for e in out["stage_ends"]] == ["s1", "s2"]


def _train(args, cwd, **kw):
    return subprocess.run([sys.executable, "-m", "marl_viv.train", *args], capture_output=True, text=True,
                          timeout=600, cwd=cwd, env=dict(os.environ, OMP_NUM_THREADS="1"), **kw)


def test_kill_in_stage2_and_resume_matches_an_uninterrupted_run(tmp_path):
    cur = _yaml(tmp_path, episodes=(2, 4))
    full = _train(["--curriculum", str(cur), "--run-dir", str(tmp_path / "full"), "--no-eval"], tmp_path)
    assert full.returncode == 0, full.stderr[-3000:]
    ref = json.loads((tmp_path / "full" / "summary.json").read_text())

    run = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "marl_viv.train", "--curriculum", str(cur), "--run-dir", str(run),
                             "--no-eval"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    for line in proc.stdout:
        if line.startswith("[s2 2/2]") and "episodes/env    1.0" in line:
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=120)
    assert proc.returncode == -signal.SIGKILL
    assert not (run / "summary.json").exists()
    res = _train(["--resume", str(run), "--no-eval"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "[s1" not in res.stdout                                   # resumed inside stage 2
    got = json.loads((run / "summary.json").read_text())
    assert [e["stage"] for e in got["stage_ends"]] == [e["stage"] for e in ref["stage_ends"]] == ["s1", "s2"]
    assert got["episodes"] == ref["episodes"] and got["iterations"] == ref["iterations"]

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    steps = set()
    stages = []
    for ev in run.glob("events.out.tfevents.*"):
        acc = EventAccumulator(str(ev))
        acc.Reload()
        steps |= {e.step for e in acc.Scalars("Curriculum/stage")}
        stages += [e.value for e in acc.Scalars("Curriculum/stage")]
    assert min(steps) == 0 and max(steps) == got["iterations"] - 1 and set(stages) == {0.0, 1.0}


def test_sb3_curriculum_and_start_at_a_stage(tmp_path):
    cur = _yaml(tmp_path, name="sb3", algo="sb3_ppo", episodes=(2, 2))
    res = _train(["--curriculum", str(cur), "--run-dir", str(tmp_path / "sb3"), "train.batch_size=32"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((tmp_path / "sb3" / "summary.json").read_text())
    assert [e["stage"] for e in summary["stage_ends"]] == ["s1", "s2"] and "eval" in summary
    assert set(run_dir.SUMMARY) <= set(summary) and summary["kind"] == "curriculum"   # the one summary schema
    ckpt = sorted((tmp_path / "sb3" / "checkpoints").glob("ckpt-*.zip"))[0]
    res = _train(["--curriculum", str(cur), "--stage", "s2", "--init", str(ckpt), "--run-dir",
                  str(tmp_path / "s2only"), "train.batch_size=32", "--no-eval"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "[s1" not in res.stdout and "[s2 2/2]" in res.stdout
    res = _train(["--curriculum", str(cur), "--stage", "s3"], tmp_path)
    assert res.returncode == 2 and "not a stage" in res.stderr


def test_a_bad_init_checkpoint_is_refused_before_any_file_is_written(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_text("not a checkpoint")
    res = _train(["--curriculum", "staggered_2stage", "--stage", "both_weighted", "--init", str(bad),
                  "--run-dir", str(tmp_path / "run")], tmp_path)
    assert res.returncode == 2 and "is not a marl_viv rsl-rl checkpoint" in res.stderr
    assert "Traceback" not in res.stderr and not (tmp_path / "run").exists()


def test_a_stage_learning_rate_reaches_the_carried_optimizer(tmp_path):
    """A stage that sets train.learning_rate trains at that rate, even though the optimizer state it carries was
    saved at the previous stage's rate (Adam's state dict holds the rate; loading it used to win)."""
    from marl_viv.training.curriculum_run import run_curriculum

    cur = curriculum.load(str(_yaml(tmp_path, s2_extra=", train.learning_rate: 0.0003", episodes=(1, 1))))
    cfgs = curriculum.stage_configs(cur, "ppo")
    rates = {}

    def on_start(si, tr):
        rates[si] = (tr.algs[0].learning_rate, [g["lr"] for g in tr.algs[0].optimizer.param_groups])

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    run_curriculum(cur, cfgs, run, False, on_stage_start=on_start)
    assert rates[0] == (1e-3, [1e-3]) and rates[1] == (3e-4, [3e-4])


def _population_yaml(tmp_path: Path, s1_pop=2, s2_pop=1) -> Path:
    p = tmp_path / "pop.yaml"
    p.write_text(f"""description: two tiny stages, the first a population
base: underactuated_staggered
algo: ppo
overrides: {TINY}
stages:
  - name: s1
    overrides: {{reward.w_u: 0.1, reward.w_d: 0.9}}
    advance: {{episodes: 2}}
    population: {s1_pop}
  - name: s2
    overrides: {{reward.w_u: 0.2, reward.w_d: 0.8, env.num_envs: 2}}
    advance: {{episodes: 2}}
    population: {s2_pop}
""")
    return p


def test_a_bad_population_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"stage 1: population = 0; give the number of candidates"):
        curriculum.load(str(_population_yaml(tmp_path, s1_pop=0)))
    res = _train(["--curriculum", str(_population_yaml(tmp_path, s1_pop="two")), "--run-dir",
                  str(tmp_path / "r")], tmp_path)
    assert res.returncode == 2 and "population = 'two'" in res.stderr and not (tmp_path / "r").exists()


def test_a_population_stage_keeps_the_best_candidate_by_validation(tmp_path):
    from marl_viv.envs.rollout import validate
    from marl_viv.training.runner import load_run

    run = tmp_path / "run"
    res = _train(["--curriculum", str(_population_yaml(tmp_path, 2, 3)), "--run-dir", str(run), "--seed", "4",
                  "--no-eval"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.count("validation score") == 5
    s = json.loads((run / "summary.json").read_text())
    e1, e2 = s["stage_ends"]
    assert [c["seed"] for c in e1["candidates"]] == [4, 1004] and [c["seed"] for c in e2["candidates"]] == \
        [4, 1004, 2004]
    for end in (e1, e2):
        best = max(end["candidates"], key=lambda c: c["score"])
        assert end["selected_seed"] == best["seed"]
    # every candidate's env-steps count: stage 1 2 x 4 envs x 2 episodes x 32 steps, stage 2 3 x 2 x 2 x 32
    assert s["env_steps"] == 2 * 4 * 2 * 32 + 3 * 2 * 2 * 32
    assert e1["unselected_env_steps"] == 4 * 2 * 32 and e2["unselected_env_steps"] == 2 * 2 * 2 * 32
    # the run's final policy is the selected stage-2 candidate's, and its validation reproduces the selection
    k = [c["seed"] for c in e2["candidates"]].index(e2["selected_seed"])
    final = torch.load(sorted((run / "checkpoints").glob("ckpt-*.pt"), key=lambda p: int(p.stem[5:]))[-1],
                       weights_only=False)
    cand = torch.load(sorted((run / "candidates" / f"stage-2-{k}" / "checkpoints").glob("ckpt-*.pt"),
                             key=lambda p: int(p.stem[5:]))[-1], weights_only=False)
    for a, b in zip(final["algs"][0]["actor_state_dict"].values(), cand["algs"][0]["actor_state_dict"].values()):
        assert torch.equal(a, b)
    cfg, tr = load_run(run)
    cfg.reward.w_u, cfg.reward.w_d = 0.2, 0.8
    assert validate(cfg, tr.core_policy(), cfg.train.eval_steps)["score"] == pytest.approx(
        e2["candidates"][k]["score"], abs=1e-6)


def test_resume_after_a_population_stage_goes_on_with_the_selected_candidate(tmp_path):
    from marl_viv.training.curriculum_run import run_curriculum

    cur = curriculum.load(str(_population_yaml(tmp_path, 2, 1)))
    cfgs = curriculum.stage_configs(cur, "ppo", seed=3)
    full_run = tmp_path / "full"
    (full_run / "checkpoints").mkdir(parents=True)
    full = run_curriculum(cur, cfgs, full_run, False)

    class StopAtStage2:
        signum = None

    stop = StopAtStage2()

    def on_start(si, tr):
        if si == 1:
            stop.signum = 2          # as if Ctrl-C arrived when stage 2 began

    run = tmp_path / "killed"
    (run / "checkpoints").mkdir(parents=True)
    first = run_curriculum(cur, cfgs, run, False, stop, on_stage_start=on_start)
    assert [e["stage"] for e in first["stage_ends"]] == ["s1"]
    got = run_curriculum(cur, cfgs, run, True)
    assert got["env_steps"] == full["env_steps"] and got["stage_ends"] == full["stage_ends"]


def test_the_delta_min_rule_waits_for_both_cylinders():
    from marl_viv.training.curriculum import AdvanceRule, RuleState

    rule = RuleState(AdvanceRule(metric="delta_min", threshold=0.9, patience=2, max_episodes=50), num_envs=1)
    logs = [{"VIV/delta_upstream": 0.95, "VIV/delta_downstream": 0.80},     # downstream not there yet
            {"VIV/delta_upstream": 0.93, "VIV/delta_downstream": 0.91},
            {"VIV/delta_upstream": 0.89, "VIV/delta_downstream": 0.97},     # upstream fell below: the streak restarts
            {"VIV/delta_upstream": 0.92, "VIV/delta_downstream": 0.92},
            {"VIV/delta_upstream": 0.91, "VIV/delta_downstream": 0.95}]
    done = [rule.update(1, log) for log in logs]
    assert done == [False, False, False, False, True] and rule.reason == "delta_min >= 0.9 for 2 iterations"


def test_the_score_metric_is_the_reward_weighted_delta_of_the_finished_episodes():
    """VIV/score of the rsl-rl view's log is w_u Delta_u + w_d Delta_d per finished episode, averaged; a score rule
    advances on it."""
    from marl_viv.training.curriculum import AdvanceRule, RuleState
    from marl_viv.envs.rsl_rl_env import episode_log

    ep = {"reward": torch.tensor([-1.0, -2.0]), "phase_deg": torch.zeros(2), "rms": torch.zeros(2, 2),
          "delta": torch.tensor([[0.5, 0.9], [0.7, 0.8]]), "mean_rpm": torch.zeros(2, 2),
          "dominant_freq_hz": torch.zeros(2, 2), "saturated": torch.zeros(2, 2),
          "restarted": torch.tensor([False, False])}
    log = episode_log(ep, (0.2, 0.8))
    assert log["VIV/score"] == pytest.approx(((0.2 * 0.5 + 0.8 * 0.9) + (0.2 * 0.7 + 0.8 * 0.8)) / 2)
    assert "VIV/score" not in episode_log(ep)
    rule = RuleState(AdvanceRule(metric="score", threshold=0.8, patience=1, max_episodes=50), num_envs=1)
    assert [rule.update(1, {"VIV/score": v}) for v in (0.79, 0.81)] == [False, True]
