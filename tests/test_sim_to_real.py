"""Curricula with a rig stage (``rig: NAME``): surrogate stages, then the rig, warm-started, crash-safe, resumable.

- the shipped curricula/sim_to_real.yaml: its rig stage is one env, never reset, and its emulator runs the rig's
  plant, not the surrogate stages' model;
- bad rig stages are refused before anything runs (unknown rig, a changed observation space, a population on the
  rig, an override that undoes the rig's one env, rig options without a rig stage);
- a two-stage curriculum on the emulator at a time scale, SIGKILLed at the stage switch and resumed: every step of
  the rig's log kept and numbered without a gap, the killed episode orphaned, the rig stage finished.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from marl_viv.training import curriculum
from marl_viv.errors import ConfigError
from marl_viv.training.jobs import stage_rigs
from marl_viv.run_dir import read_manifest
from marl_viv.rig.steplog import read_jsonl

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}

SMALL = """\
base: fully_actuated
algo: ppo
overrides: {{env.num_envs: 8, env.episode_steps: 64, train.num_steps_per_env: 64}}
stages:
  - name: surrogate
    advance: {{episodes: 2}}
  - name: on_rig
    rig: {rig}
    keep_better: false
    overrides: {{train.learning_rate: 0.0003{extra}}}
    advance: {{episodes: 3}}
{more}"""


def small(tmp_path: Path, rig: str = "emulator", extra: str = "", more: str = "") -> Path:
    p = tmp_path / "s2r.yaml"
    p.write_text(SMALL.format(rig=rig, extra=extra, more=more))
    return p


def train(*args, timeout=400):
    return subprocess.run([sys.executable, "-m", "marl_viv.train", *args], capture_output=True, text=True, env=ENV,
                          timeout=timeout)


def args(overrides=(), rig="surrogate"):
    return SimpleNamespace(overrides=list(overrides), rig=rig)


def test_the_shipped_curriculum_trains_its_last_stage_on_the_emulators_own_plant():
    cur = curriculum.load("sim_to_real")
    assert [s.rig for s in cur.stages] == [None, "emulator"]
    cfgs = curriculum.stage_configs(cur, cur.algo, ["plant.fn_up_hz=1.30"])
    assert cfgs[0].env.num_envs == 64 and cfgs[0].env.reset_plant == "randomised"
    assert (cfgs[1].env.num_envs, cfgs[1].env.reset_plant, cfgs[1].env.uncontrolled_fraction) == (1, "never", 0.0)
    assert cfgs[1].train.num_steps_per_env == cfgs[1].env.episode_steps == 256     # one update per rig episode
    rigs = stage_rigs(cur, cfgs, args(["rig.time_scale=5"]), None)
    assert rigs[0] is None and rigs[1][0].port == "emulator" and rigs[1][0].time_scale == 5.0
    # the surrogate stages' plant keys are the model: the emulated rig keeps its own f_n
    assert cfgs[1].plant.fn_up_hz == 1.30 and rigs[1][1].fn_up_hz != 1.30
    twin = stage_rigs(cur, cfgs, args(rig="twin_stiff"), None)[1]
    from marl_viv.config import load_rig_config

    assert twin[1].fn_up_hz == pytest.approx(load_rig_config("twin_stiff").plant["fn_up_hz"])


@pytest.mark.parametrize("rig,extra,more,cli,message", [
    ("emulatr", "", "", [], "Did you mean 'emulator'"),
    ("emulator", ", obs.history: 10", "", [], "changes the observation or action space"),
    ("emulator", "", "    population: 2\n", [], "candidates are selected on the surrogate only"),
    ("emulator", "", "", ["env.num_envs=4"], "a rig stage needs env.num_envs=1"),
    ("emulator", ", env.uncontrolled_fraction: 0.25", "", [], "env.uncontrolled_fraction=0.0"),
], ids=["unknown-rig", "changed-obs-space", "population", "cli-num-envs", "uncontrolled-starts"])
def test_a_bad_rig_stage_is_refused_before_anything_runs(tmp_path, rig, extra, more, cli, message):
    text = SMALL.format(rig=rig, extra=extra, more="")
    if more:      # a key of the rig stage itself
        text = text.replace("    advance: {episodes: 3}\n", "    advance: {episodes: 3}\n" + more)
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    run = tmp_path / "run"
    res = train("--curriculum", str(path), "--run-dir", str(run), *cli, timeout=120)
    assert res.returncode == 2, res.stdout[-2000:] + res.stderr[-2000:]
    assert message in res.stderr and "Traceback" not in res.stderr and not run.exists()


def test_rig_options_without_a_rig_stage_are_refused():
    cur = curriculum.load("fully_actuated")
    cfgs = curriculum.stage_configs(cur, cur.algo)
    for a, what in ((args(rig="emulator"), "--rig 'emulator'"), (args(["rig.time_scale=5"]), "rig.time_scale")):
        with pytest.raises(ConfigError) as err:
            stage_rigs(cur, cfgs, a, None)
        assert what in str(err.value) and "no stage of that curriculum trains on a rig" in str(err.value)


def step_lines(run: Path) -> list[dict]:
    return [r for p in sorted((run / "episodes").glob("*.jsonl")) for r in read_jsonl(p) if "step" in r]


@pytest.mark.pty
@pytest.mark.timeout(600)
def test_killed_at_the_stage_switch_and_resumed_no_step_is_lost(tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "marl_viv.train", "--curriculum", str(small(tmp_path)), "--run-dir", str(run),
           "--seed", "3", "rig.time_scale=5"]
    log = open(tmp_path / "first.log", "w")
    proc = subprocess.Popen(cmd, env=ENV, stdout=log, stderr=subprocess.STDOUT)
    end = time.monotonic() + 300
    while time.monotonic() < end and proc.poll() is None:
        if (run / "episodes").exists() and len(step_lines(run)) >= 5:
            break
        time.sleep(0.05)
    proc.kill()                                    # SIGKILL a few ticks into the rig stage
    proc.wait(timeout=30)
    log.close()
    killed_at = len(step_lines(run))
    assert killed_at >= 5, (tmp_path / "first.log").read_text()[-3000:]
    assert not read_manifest(run), "the kill came after the rig's first checkpoint, not at the switch"
    surrogate = sorted((run / "checkpoints").glob("ckpt-*.pt"))
    info = torch.load(surrogate[-1], weights_only=False)["infos"]["curriculum"]
    assert info["stage_name"] == "surrogate" and info["rule_state"]["reason"]

    other = train("--resume", str(run), "--rig", "twin_stiff", timeout=120)    # a resumed run keeps its rig
    assert other.returncode == 2 and "keeps the rig it was started with" in other.stderr
    assert "Traceback" not in other.stderr
    res = train("--resume", str(run), timeout=400)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    steps = [r["step"] for r in step_lines(run)]
    assert steps == list(range(len(steps))) and len(steps) > killed_at          # continuous, nothing lost
    resume = [e for e in read_jsonl(run / "events.jsonl") if e["event"] == "resume"]
    assert len(resume) == 1 and resume[0]["checkpoint"] is None and resume[0]["orphaned_episodes"]
    for idx in resume[0]["orphaned_episodes"]:
        assert read_jsonl(run / "episodes" / f"{idx:05d}.jsonl")[-1]["orphaned"]
    rig = json.loads((run / "run_summary.json").read_text())
    assert rig["steps_lost"] == 0 and rig["resumes"] == 1 and rig["steps_orphaned"] >= killed_at
    man = read_manifest(run)
    last = torch.load(run / "checkpoints" / man[-1]["file"], weights_only=False)["infos"]["curriculum"]
    # one update per 64-step rig episode; a timing abort (counted, recovered) may end an episode early, so the
    # count of updates and episodes is the rule's own, not a fixed 3
    rule = last["rule_state"]
    assert last["stage_name"] == "on_rig" and rule["reason"] == "3 episodes per env" and 3 <= rule["episodes"] <= 4
    assert man[-1]["episodes"] == 8 * 2 + rule["episodes"] and 2 <= len(man) <= 3
    summary = json.loads((run / "summary.json").read_text())
    assert [e["stage"] for e in summary["stage_ends"]] == ["surrogate", "on_rig"] and summary["exit_code"] == 0
    assert summary["eval"].startswith("skipped: a rig run is evaluated on the rig")
    kinds = {read_jsonl(p)[0]["kind"] for p in (run / "episodes").glob("*.jsonl")}
    assert kinds == {"train", "hold"}                  # the rig held the safe action while the learner updated


def test_a_rig_checkpoint_keeps_the_sidecar_of_an_sb3_model(tmp_path):
    # SB3Trainer.save writes PATH and PATH.with_suffix(".json") (the counters and the curriculum's record); the one
    # checkpoint writer enters a rig checkpoint into the manifest, and its retention removes a pruned model together
    # with its sidecar, leaving no temporaries
    from marl_viv.run_dir import read_manifest, sha256, store_checkpoint
    from marl_viv.training.curriculum_run import checkpoint_info

    class Fake:
        count, suffix = 0, ".zip"

        def save(self, path, extra=None):
            Path(path).with_suffix(".json").write_text(json.dumps({"episodes": 7, **(extra or {})}))
            Path(path).write_bytes(b"zip %d" % self.count)
    tr = Fake()
    for update in range(1, 6):
        tr.count = update
        final = store_checkpoint(tr, tmp_path, {"curriculum": {"stage_index": 1}},
                                 record={"update": update, "episodes": 7, "log_episode": 0})
    assert checkpoint_info(final) == {"episodes": 7, "curriculum": {"stage_index": 1}}
    kept = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert kept == ["ckpt-3.json", "ckpt-3.zip", "ckpt-4.json", "ckpt-4.zip", "ckpt-5.json", "ckpt-5.zip",
                    "manifest.json"]                      # the pruned ones go with their sidecars, no temporaries
    man = read_manifest(tmp_path)
    assert [e["update"] for e in man] == [3, 4, 5]
    assert all(e["sha256"] == sha256(tmp_path / "checkpoints" / e["file"]) for e in man)


def test_the_no_harm_rule_keeps_the_starting_policy_when_the_fine_tuned_one_deploys_worse(tmp_path, monkeypatch):
    """#27: a warm-started rig stage ends with the better of its start and its fine-tuned policy, each deployed on
    the rig from the developed flow. The rule alone, with the two deployments' scores given: the start wins and is
    loaded back; then the fine-tuned one wins and stays."""
    from marl_viv.training import rig_stage as train_rig

    loaded = []

    class Trainer:
        def core_policy(self):
            return "fine-tuned"

        def load(self, path):
            loaded.append(path)

    class First:
        def load(self, path):
            self.path = path

        def core_policy(self):
            return "start"

    scores, order = {}, []

    def rig_score(cfg, act, plant, steps):
        order.append(act)
        return {"score": scores[act].pop(0)}
    monkeypatch.setattr(train_rig, "make_trainer", lambda cfg: First())
    monkeypatch.setattr(train_rig, "rig_score", rig_score)
    cfg = curriculum.stage_configs(curriculum.load("sim_to_real"), "ppo")[1]
    assert cfg.train.judge_deployments == 3
    scores.update({"start": [90.0, 88.0, 92.0], "fine-tuned": [80.0, 95.0, 81.0]})
    got = train_rig.keep_better(Trainer(), cfg, tmp_path, None, tmp_path / "snap.pt")
    assert got["kept"] == "start" and loaded == [tmp_path / "snap.pt"]
    assert got["start"] == {"score": 90.0, "scores": [90.0, 88.0, 92.0]} and got["fine_tuned"]["score"] == 85.33
    # ABBA: a drift of the rig weighs on both policies alike
    assert order == ["fine-tuned", "start", "start", "fine-tuned", "fine-tuned", "start"]
    # the means decide, not one deployment: the start's best deployment (97) is above every fine-tuned one
    scores.update({"start": [97.0, 70.0, 72.0], "fine-tuned": [100.0, 101.0, 99.0]})
    got = train_rig.keep_better(Trainer(), cfg, tmp_path, None, tmp_path / "snap.pt")
    assert got["kept"] == "fine-tuned" and len(loaded) == 1
    assert got["standard_error"] == pytest.approx((226.333 / 3 + 1.0 / 3) ** 0.5, abs=0.01)     # 8.70
    # a gain of less than JUDGE_SE (2) standard errors keeps the start: 90 (1.2 SE) and 80 against 79.7 +- 8.7
    for fine in ([90.0, 91.0, 89.0], [80.0, 81.0, 79.0]):
        scores.update({"start": [97.0, 70.0, 72.0], "fine-tuned": fine})
        assert train_rig.keep_better(Trainer(), cfg, tmp_path, None, tmp_path / "snap.pt")["kept"] == "start"
    assert len(loaded) == 3
    cfg.train.judge_deployments = 1          # one deployment each: as before
    scores.update({"start": [97.0], "fine-tuned": [80.0]})
    assert train_rig.keep_better(Trainer(), cfg, tmp_path, None, tmp_path / "snap.pt")["kept"] == "start"
    with pytest.raises(ConfigError, match="keep_better = 'yes'"):
        p = tmp_path / "bad.yaml"
        p.write_text(SMALL.format(rig="emulator", extra="", more="").replace("keep_better: false",
                                                                            "keep_better: 'yes'"))
        curriculum.load(str(p))
    p.write_text("stages:\n  - name: a\n    overrides: {x: 1\n    advance: b: c\n")   # malformed YAML: no traceback
    with pytest.raises(ConfigError, match="is not readable YAML"):
        curriculum.load(str(p))


@pytest.mark.pty
@pytest.mark.timeout(400)
def test_a_warm_started_rig_stage_judges_both_policies_on_the_rig(tmp_path):
    """End to end on the emulator: the stage's start is kept on disk, both policies are deployed on the rig after
    the stage, the verdict is in the summary's stage end and the last checkpoint, and it keeps the fine-tuned policy
    only where it gained more than two standard errors."""
    run = tmp_path / "run"
    cur = small(tmp_path).read_text().replace("    keep_better: false\n", "").replace(
        "advance: {episodes: 3}", "advance: {episodes: 1}").replace(
        "train.learning_rate: 0.0003",
        "train.learning_rate: 0.0003, train.eval_steps: 200, train.judge_deployments: 2")
    (tmp_path / "judged.yaml").write_text(cur)
    res = train("--curriculum", str(tmp_path / "judged.yaml"), "--run-dir", str(run), "--seed", "3",
                "rig.time_scale=10")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert (run / "checkpoints" / "stage-1-start.pt").exists()
    summary = json.loads((run / "summary.json").read_text())
    verdict = summary["stage_ends"][-1]["keep_better"]
    gain = verdict["fine_tuned"]["score"] - verdict["start"]["score"]
    better = "fine-tuned" if gain > verdict["judge_se"] * verdict["standard_error"] else "start"
    for p in ("start", "fine_tuned"):       # two deployments each, their mean the policy's score
        assert len(verdict[p]["scores"]) == 2
        assert verdict[p]["score"] == pytest.approx(sum(verdict[p]["scores"]) / 2, abs=0.01)
    assert verdict["kept"] == better and "no-harm rule" in res.stdout
    man = read_manifest(run)
    infos = torch.load(run / "checkpoints" / man[-1]["file"], weights_only=False)["infos"]
    assert infos["keep_better"] == verdict and infos["curriculum"]["stage_name"] == "on_rig"
