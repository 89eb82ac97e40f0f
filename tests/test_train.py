"""Training through the real CLI: run directories, TensorBoard, checkpoints, resume, Ctrl-C, MAPPO's actor."""

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from marl_viv import run_dir
from marl_viv.config import ALGO_PRESETS, load_config

TINY = ["env.num_envs=4", "train.num_steps_per_env=16", "train.hidden=[32,32]", "train.eval_steps=60",
        "env.episode_steps=32"]


def _train(tmp_path, name, *extra, algo="ppo", timeout=600):
    run = tmp_path / name
    cmd = [sys.executable, "-m", "marl_viv.train", "--config", "fully_actuated", "--algo", algo, "--run-dir",
           str(run), *TINY, *extra]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    return run, res


def _scalars(run: Path) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = {}
    for ev in run.rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(ev))
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            tags.setdefault(tag, []).extend(e.step for e in acc.Scalars(tag))
        for tag in acc.Tags().get("tensors", []):
            tags.setdefault("text:" + tag, [])
    return tags


@pytest.mark.parametrize("algo, budget", [("ppo", "train.iterations=2"), ("mappo", "train.iterations=2"),
                                          ("ippo", "train.iterations=2"), ("sb3_ppo", "train.episodes=2")])
def test_two_iterations_through_the_cli(tmp_path, algo, budget):
    run, res = _train(tmp_path, algo, budget, algo=algo)
    for f in ("config.yaml", "version.txt", "summary.json", "eval.json", "displacement.png", "rpm.png",
              "rpm_psd.png"):
        assert (run / f).exists(), f
    summary = json.loads((run / "summary.json").read_text())
    ev = json.loads((run / "eval.json").read_text())
    assert set(run_dir.SUMMARY) <= set(summary) and summary["kind"] == "plain"       # the one summary schema
    assert summary["episodes"] >= 2 and summary["iterations"] == (2 if algo != "sb3_ppo" else summary["iterations"])
    end, = summary["stage_ends"]                      # a plain run is a one-stage curriculum, ended by its budget
    assert (end["stage"], end["reason"]) == ("train", "budget 2 reached") and end["iteration"] == summary["iterations"]
    assert summary["eval"]["delta_u"] == ev["delta_u"]
    assert summary["algo"] == algo and -5 < ev["delta_u"] <= 1 and len(ev["dominant_freq_hz"]) == 2
    hist = ev["command_hist"]            # per motor, fractions of the tail's commands in 10 bins over [-1, 1]
    assert len(hist) == 2 and all(len(h) == 10 and abs(sum(h) - 1) < 1e-9 for h in hist)
    assert all(h[0] + h[-1] >= s - 1e-9 for h, s in zip(hist, ev["saturated"]))   # saturated lie in the end bins
    assert list((run / "checkpoints").glob("ckpt-2.*"))
    tags = _scalars(run)
    for tag in ("VIV/delta_upstream", "VIV/delta_downstream", "VIV/freq_hz_upstream", "VIV/phase_deg",
                "VIV/mean_rpm_downstream", "VIV/saturated_upstream", "VIV/rms_downstream", "VIV/reward"):
        assert tag in tags, (tag, sorted(tags))
    assert "text:hyperparameters/text_summary" in tags
    assert any(t.startswith("Loss/") or t.startswith("train/") for t in tags)   # rsl-rl's or SB3's losses
    assert "[2/2]" in res.stdout and "Delta_u" in res.stdout


def test_resume_continues_the_iteration_count(tmp_path):
    run, _ = _train(tmp_path, "r", "train.iterations=2", "--no-eval")
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--resume", str(run), "train.iterations=4",
                          "--no-eval"], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "[3/4]" in res.stdout and "[1/4]" not in res.stdout
    assert json.loads((run / "summary.json").read_text())["iterations"] == 4
    assert sorted(_scalars(run)["Loss/surrogate"]) == [0, 1, 2, 3]     # one continuous TensorBoard timeline


def test_a_plain_run_is_a_one_stage_curriculum_that_resumes_and_warm_starts(tmp_path):
    """A plain run's checkpoints record its one stage; a checkpoint written before plain runs were curricula (no
    stage record) still resumes; --init warm-starts a plain run (it was ignored before), a bad one is refused."""
    run, _ = _train(tmp_path, "p", "train.iterations=2", "--no-eval")
    ck = torch.load(run / "checkpoints" / "ckpt-2.pt", weights_only=False)
    rec = ck["infos"]["curriculum"]
    assert (rec["stage_index"], rec["stage_name"], rec["rule_state"]["reason"]) == (0, "train", "budget 2 reached")
    del ck["infos"]["curriculum"]                           # the older format
    torch.save(ck, run / "checkpoints" / "ckpt-2.pt")
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--resume", str(run), "train.iterations=3",
                          "--no-eval"], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert json.loads((run / "summary.json").read_text())["iterations"] == 3 and "[3/3]" in res.stdout
    warm, _ = _train(tmp_path, "w", "train.iterations=1", "--no-eval", "--init", str(run / "checkpoints" / "ckpt-3.pt"))
    assert [p.name for p in (warm / "checkpoints").glob("ckpt-*.pt")] == ["ckpt-4.pt"]   # the count goes on
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--config", "fully_actuated", "--run-dir",
                          str(tmp_path / "bad"), "--init", str(run / "config.yaml")], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert res.returncode == 2 and "is not a marl_viv rsl-rl checkpoint" in res.stderr
    assert "Traceback" not in res.stderr and not (tmp_path / "bad").exists()


def test_sigint_leaves_a_usable_checkpoint(tmp_path):
    run = tmp_path / "int"
    cmd = [sys.executable, "-m", "marl_viv.train", "--config", "fully_actuated", "--algo", "ppo", "--run-dir",
           str(run), *TINY, "train.iterations=500", "train.save_interval=1000"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    for line in proc.stdout:
        if line.startswith("[2/500]"):
            proc.send_signal(signal.SIGINT)
            break
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-2000:]
    ckpts = list((run / "checkpoints").glob("ckpt-*.pt"))
    assert len(ckpts) == 1 and json.loads((run / "summary.json").read_text())["interrupted"] is True
    it = int(ckpts[0].stem.split("-")[1])
    assert 2 <= it < 500
    loaded = torch.load(ckpts[0], weights_only=False)
    assert loaded["iter"] == it and "optimizer_state_dict" in loaded["algs"][0]


def _cfg(algo, *extra):
    return load_config(files=["fully_actuated"], overrides=[f"train.algo={algo}", *TINY, *extra],
                       base=ALGO_PRESETS[algo])


def test_checkpoint_round_trip_is_exact(tmp_path):
    from marl_viv.algo.rsl_trainer import RslTrainer

    a = RslTrainer(_cfg("ppo", "train.obs_normalization=true"))
    a.iterate()
    a.iterate()
    a.save(tmp_path / "c.pt")
    b = RslTrainer(_cfg("ppo", "train.obs_normalization=true", "seed=99"))
    b.restore_counters(b.load(tmp_path / "c.pt"))
    for ma, mb in ((a.algs[0].actor, b.algs[0].actor), (a.algs[0].critic, b.algs[0].critic)):
        sa, sb = ma.state_dict(), mb.state_dict()
        assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    oa, ob = a.algs[0].optimizer.state_dict(), b.algs[0].optimizer.state_dict()
    assert all(torch.equal(oa["state"][k]["exp_avg"], ob["state"][k]["exp_avg"]) for k in oa["state"])
    assert b.iteration == 2 and b.env_steps == a.env_steps


def _params(tr):
    return [t.clone() for alg in tr.algs for t in (*alg.actor.parameters(), *alg.critic.parameters())]


@pytest.mark.parametrize("extra", [(), ("train.noise_tau_s=1.0",)])
def test_same_seed_same_run_and_resume_continues_exactly(tmp_path, extra):
    """rsl-rl samples from torch's global generator: the trainer seeds it and checkpoints it (and the AR(1) state
    of correlated exploration)."""
    from marl_viv.algo.rsl_trainer import RslTrainer

    runs = []
    for seed in (3, 3, 4):
        tr = RslTrainer(_cfg("ppo", f"seed={seed}", *extra))
        tr.iterate()
        tr.iterate()
        runs.append(_params(tr))
    assert all(torch.equal(x, y) for x, y in zip(runs[0], runs[1]))          # same seed: bit-identical
    assert not all(torch.equal(x, y) for x, y in zip(runs[0], runs[2]))      # another seed: another run
    a = RslTrainer(_cfg("ppo", "seed=3", *extra))
    a.iterate()
    a.save(tmp_path / "c.pt")
    torch.manual_seed(12345)            # whatever happened to the generator in between
    a.iterate()
    b = RslTrainer(_cfg("ppo", "seed=3", *extra))
    b.restore_counters(b.load(tmp_path / "c.pt"))
    b.iterate()
    assert b.iteration == 2 and all(torch.equal(x, y) for x, y in zip(_params(b), runs[0]))
    assert not all(torch.equal(x, y) for x, y in zip(_params(a), runs[0]))  # a's generator was disturbed


def test_checkpoint_retention_keeps_the_newest_and_every_stage_end_and_resumes_exactly(tmp_path):
    """train.keep_checkpoints=2: the newest two, every plan's (stage's) last one, the rig manifest's; resuming from
    the newest continues bit-exactly; 0 keeps all."""
    from marl_viv.algo.rsl_trainer import RslTrainer
    from marl_viv.training.runner import Plan, Runner

    run = tmp_path / "keep"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "manifest.json").write_text(json.dumps([{"file": "ckpt-0.pt"}]))
    (run / "checkpoints" / "ckpt-0.pt").write_bytes(b"rig")          # a rig stage's: its own rule keeps it
    tr = RslTrainer(_cfg("ppo", "train.keep_checkpoints=2"))
    runner = Runner(tr, run, save_interval=1, progress="none")
    assert runner.train(Plan(3))                                     # stage 1: 3 updates
    runner.finish(Plan(3))
    assert runner.train(Plan(7))                                     # stage 2: to 7
    runner.finish(Plan(7))
    names = sorted(p.name for p in (run / "checkpoints").glob("ckpt-*.pt"))
    assert names == ["ckpt-0.pt", "ckpt-3.pt", "ckpt-6.pt", "ckpt-7.pt"]
    assert json.loads((run / "checkpoints" / "retained.json").read_text()) == ["ckpt-3.pt", "ckpt-7.pt"]
    b = RslTrainer(_cfg("ppo", "train.keep_checkpoints=2"))
    b.restore_counters(b.load(run / "checkpoints" / "ckpt-6.pt"))
    b.iterate()
    assert b.iteration == 7 and all(torch.equal(x, y) for x, y in zip(_params(b), _params(tr)))
    every = tmp_path / "all"
    Runner(RslTrainer(_cfg("ppo", "train.keep_checkpoints=0")), every, save_interval=1, progress="none").train(Plan(4))
    assert len(list((every / "checkpoints").glob("ckpt-*.pt"))) == 4


def test_mappo_actor_of_cylinder_0_ignores_cylinder_1():
    from marl_viv.algo.rsl_trainer import RslTrainer

    from marl_viv.envs.rsl_rl_env import observation_groups

    tr = RslTrainer(_cfg("mappo"))
    tr.iterate()
    assert sorted(tr.env.get_observations().keys()) == ["critic", "cylinder_0", "cylinder_1"]   # what it reads
    obs = observation_groups(tr.env.core)                   # every group, the joint observation included
    act = tr.policy()
    base = act(obs)
    other = obs.clone()
    other["policy"] = other["policy"] + 1.0  # nor the joint observation
    other["cylinder_1"] = other["cylinder_1"] + torch.randn_like(other["cylinder_1"])
    moved = act(other)
    assert torch.equal(base[:, 0], moved[:, 0])
    assert not torch.equal(base[:, 1], moved[:, 1])


def test_unknown_algo_and_rig_are_clear_errors(tmp_path):
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--rig", "channel_a", "--run-dir",
                          str(tmp_path / "x")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--rig 'channel_a'" in res.stderr and "Traceback" not in res.stderr
    assert "emulator" in res.stderr              # the rigs there are listed
    assert not (tmp_path / "x").exists()      # nothing half-written
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--config", "fully_actuatd"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Did you mean 'fully_actuated'" in res.stderr
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--rig", "emulator", "--run-dir",
                          str(tmp_path / "y"), "env.uncontrolled_fraction=0.5"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "env.uncontrolled_fraction = 0.5" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "y").exists()


def test_compare_quick_writes_table_and_plot(tmp_path):
    res = subprocess.run([sys.executable, "-m", "marl_viv.compare", "--quick", "--seeds", "0,1", "--algos",
                          "ppo,mappo", "--out", str(tmp_path / "cmp")], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert "| ppo |" in md and "| mappo |" in md and "Delta_u" in md
    assert "| best classical law (open_loop: a_0 = " in md or "| best classical law (feedback: a_0 = " in md
    assert (tmp_path / "cmp" / "learning_curves.png").stat().st_size > 1000
    rows = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert {(r["algo"], r["seed"]) for r in rows} == {("ppo", 0), ("ppo", 1), ("mappo", 0), ("mappo", 1)}


def test_device_flag_is_checked_before_anything_is_written(tmp_path):
    from marl_viv.cli import check_device
    from marl_viv.errors import ConfigError

    with pytest.raises(ConfigError, match=r"train.device='tpu' is not a device.*cpu, cuda or cuda:N"):
        check_device("tpu")
    if torch.cuda.is_available():
        check_device("cuda")                                   # a GPU here: accepted
        return
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--device", "cuda", "--run-dir",
                          str(tmp_path / "x"), "train.iterations=1"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "train.device='cuda'" in res.stderr and "Traceback" not in res.stderr
    assert "Allowed here: cpu" in res.stderr
    assert not (tmp_path / "x").exists()
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--run-dir", str(tmp_path / "y"), "env.device=tpu",
                          "train.iterations=1"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "env.device='tpu' is not a device" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "y").exists()


def test_device_flag_sets_learner_and_plant():
    from marl_viv.training.command import parse

    args = parse(["--device", "cuda:1", "seed=3"])
    assert args.overrides == ["seed=3", "train.device=cuda:1", "env.device=cuda:1"]


def test_adaptive_lr_schedule_reaches_rsl_rl():
    """train.lr_schedule=adaptive is rsl-rl's KL-adaptive learning rate: it moves by factors of 1.5 and stays in
    rsl-rl's bounds; the fixed schedule keeps the configured rate."""
    from marl_viv.algo.rsl_trainer import RslTrainer

    fixed = RslTrainer(_cfg("ppo", "train.learning_rate=3e-3"))
    fixed.iterate()
    assert fixed.algs[0].optimizer.param_groups[0]["lr"] == 3e-3
    tr = RslTrainer(_cfg("ppo", "train.learning_rate=3e-3", "train.lr_schedule=adaptive", "train.desired_kl=1e-6"))
    tr.iterate()
    lr = tr.algs[0].optimizer.param_groups[0]["lr"]
    assert 1e-5 <= lr < 3e-3                         # a tiny target KL: every mini-batch divides it by 1.5
    steps = math.log(3e-3 / lr, 1.5)
    assert abs(steps - round(steps)) < 1e-6 or lr == 1e-5


def test_correlated_noise_and_entropy_schedule_through_the_cli(tmp_path):
    """The new exploration options travel through the CLI, config.yaml, TensorBoard and --resume."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    opts = ["train.noise_tau_s=1.0", "train.entropy_coef=0.01", "train.entropy_coef_end=0.0", "train.init_std=1.0",
            "train.std_cap_end=0.2", "train.squash_mean=true", "env.uncontrolled_fraction=0.5", "reward.w_rate=0.05"]
    run, res = _train(tmp_path, "n", "train.iterations=3", *opts, "--no-eval")
    saved = load_config(files=[run / "config.yaml"])
    assert saved.reward.w_rate == 0.05
    assert (saved.train.noise_tau_s, saved.train.entropy_coef, saved.train.entropy_coef_end) == (1.0, 0.01, 0.0)
    assert saved.train.std_cap_end == 0.2 and saved.train.squash_mean and saved.env.uncontrolled_fraction == 0.5
    ck = torch.load(run / "checkpoints" / "ckpt-3.pt", weights_only=False)
    assert ck["noise"][0] is not None and ck["noise"][0].shape == (4, 2)     # (num_envs, actions): AR(1) state
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--resume", str(run), "train.iterations=4",
                          "--no-eval"], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    values, cap, std, scored = {}, {}, {}, set()
    for ev in run.rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(ev))
        acc.Reload()
        if "Policy/entropy_coef" in acc.Tags()["scalars"]:
            values.update({e.step: e.value for e in acc.Scalars("Policy/entropy_coef")})
            cap.update({e.step: e.value for e in acc.Scalars("Policy/std_cap")})
            std.update({e.step: e.value for e in acc.Scalars("Policy/mean_std")})
        if "VIV/score" in acc.Tags()["scalars"]:      # w_u Delta_u + w_d Delta_d, here 0.5 / 0.5
            du, dd = ({e.step: e.value for e in acc.Scalars(f"VIV/delta_{c}")} for c in ("upstream", "downstream"))
            for e in acc.Scalars("VIV/score"):
                assert e.value == pytest.approx(0.5 * du[e.step] + 0.5 * dd[e.step], abs=1e-5)
                scored.add(e.step)
    # linear from 0.01 to 0 over 4 iterations after the resume (3 before it over a budget of 3)
    assert sorted(values) == [0, 1, 2, 3]
    assert [round(values[k], 5) for k in (0, 1, 2)] == [0.01, 0.00667, 0.00333]
    assert values[3] == pytest.approx(0.01 * (1 - 3 / 4), abs=1e-6)
    # the std bound falls linearly from init_std 1.0 to 0.2, and the policy's std obeys it
    assert [round(cap[k], 4) for k in (0, 1, 2)] == [1.0, 0.7333, 0.4667] and cap[3] == pytest.approx(0.4)
    assert all(std[k] <= cap[k] + 1e-6 for k in cap) and std[2] < 0.5
    assert scored            # 32-step episodes end every other 16-step iteration


def test_squashed_mean_keeps_a_saturating_policy_inside_the_bounds():
    """train.squash_mean: a last-layer bias far past -1 still gives commands inside (-1, 1), with a gradient."""
    from marl_viv.algo.rsl_trainer import RslTrainer
    from marl_viv.envs.rsl_rl_env import observation_groups

    for squash in (False, True):
        tr = RslTrainer(_cfg("ppo", f"train.squash_mean={str(squash).lower()}"))
        actor = tr.algs[0].actor
        last = [m for m in actor.mlp if isinstance(m, torch.nn.Linear)][-1]
        with torch.no_grad():
            last.bias.fill_(-3.0)
        obs = observation_groups(tr.env.core)
        mean = actor(obs)                                   # the deterministic output, before the view's clip
        if squash:
            assert bool((mean > -1).all()) and float(mean.detach().max()) < -0.99
            mean.sum().backward()
            assert float(last.bias.grad.abs().sum()) > 0     # tanh'(-3) ~ 0.01: small, never zero
        else:
            assert float(mean.detach().max()) < -2.9        # clipped to -1 for every sample: no signal left


def test_progress_plain_lines_quiet_and_terminal_bar(tmp_path):
    """Without a terminal: a line for the first iterations, about every 5 % and the last, then one summary line;
    --quiet keeps only the summary; on a terminal, a tqdm bar with the paper's figures in its postfix."""
    import pty

    run, res = _train(tmp_path, "plain", "train.iterations=40", "--no-eval")
    lines = [x for x in res.stdout.splitlines() if x.startswith("[") and "/40]" in x]
    assert [x.split("]")[0] for x in lines[:3]] == ["[1/40", "[2/40", "[4/40"] and lines[-1].startswith("[40/40]")
    assert len(lines) == 21                                  # 1, 2, then every 2nd up to 40
    assert "training: 40 its in" in res.stdout and "Delta_d" in res.stdout.splitlines()[-1]
    run, res = _train(tmp_path, "quiet", "train.iterations=40", "--no-eval", "--quiet")
    assert "/40]" not in res.stdout and "training: 40 its in" in res.stdout
    master, slave = pty.openpty()
    cmd = [sys.executable, "-m", "marl_viv.train", "--config", "fully_actuated", "--algo", "ppo", "--run-dir",
           str(tmp_path / "tty"), *TINY, "train.iterations=3", "--no-eval"]
    proc = subprocess.Popen(cmd, stdout=slave, stderr=subprocess.DEVNULL, cwd=tmp_path,
                            env=dict(os.environ, OMP_NUM_THREADS="1", COLUMNS="200"))
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:                                      # the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    proc.wait(timeout=300)
    os.close(master)
    text = out.decode(errors="replace")
    assert proc.returncode == 0 and "3/3" in text and "%|" in text and "Delta_u" in text   # tqdm's bar
    assert "[1/3]" not in text                               # no plain lines on a terminal


def test_sb3_ppo_says_which_rsl_rl_options_it_ignores(tmp_path):
    run, res = _train(tmp_path, "sb3", "train.episodes=1", "train.batch_size=32", "train.noise_tau_s=1.0",
                      "train.squash_mean=true", "--no-eval", algo="sb3_ppo")
    assert "sb3_ppo ignores train.noise_tau_s=1.0, train.squash_mean=true" in res.stderr
    run, res = _train(tmp_path, "sb3b", "train.episodes=1", "train.batch_size=32", "--no-eval", algo="sb3_ppo")
    assert "ignores" not in res.stderr


def test_the_summary_schema_refuses_a_key_or_kind_it_does_not_know(tmp_path):
    run_dir.write_summary(tmp_path, {"kind": "rig", "algo": "ppo", "error": "the rig was lost"})
    got = json.loads((tmp_path / "summary.json").read_text())
    assert set(got) == set(run_dir.SUMMARY) | {"error"} and got["stage_ends"] == [] and got["eval"] is None
    with pytest.raises(ValueError, match="updates"):
        run_dir.write_summary(tmp_path, {"kind": "rig", "algo": "ppo", "updates": 2})
    with pytest.raises(ValueError, match="'sweep'"):
        run_dir.write_summary(tmp_path, {"kind": "sweep", "algo": "ppo"})
