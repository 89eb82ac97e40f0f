"""Training across plants and the robust score: ranges through config, CLI and checkpoints; reproducible per-env
draws; the robustness set R against a direct open-loop computation; population selection by the robust score."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from marl_viv.config import RANDOMISED_FIELDS, load_config, to_yaml
from marl_viv.envs.core import TandemCore, parameter_pool
from marl_viv.errors import ConfigError

DR = ["env.randomise.redraw=episode", "env.randomised_pool=16"]


def _core(seed=3, n=6, extra=()):
    cfg = load_config(files=["underactuated_staggered"],
                      overrides=[f"env.num_envs={n}", "env.episode_steps=10", *DR, *extra])
    core = TandemCore(cfg)
    core.reset(seed=seed)
    return core


def _episodes(core, k):
    """Run k episodes of zero commands; the per-env fn_up_hz drawn at each episode start. Shape (k + 1, N)."""
    seen = [core.plant.params("fn_up_hz").clone()]
    for _ in range(k):
        for _ in range(core.episode_steps):
            res = core.step(torch.zeros(core.num_envs, 1))
        core.reset_envs(res.truncated | res.terminated)
        seen.append(core.plant.params("fn_up_hz").clone())
    return torch.stack(seen)


# ------------------------------------------------------------------------------------------------ config
def test_default_ranges_hold_the_robustness_set():
    from marl_viv.envs.rollout import ROBUST_SET

    cfg = load_config()
    assert len(ROBUST_SET) == 24 and ROBUST_SET[0] == ("nominal", {})
    for name, factors in ROBUST_SET:
        for field, f in factors.items():
            lo, hi = getattr(cfg.env.randomise, field)
            assert lo < f < hi, (name, field, f, lo, hi)        # strictly inside: a margin on every side
    assert set(RANDOMISED_FIELDS) >= {k for _, f in ROBUST_SET for k in f}


def test_ranges_round_trip_through_yaml_and_overrides(tmp_path):
    cfg = load_config(overrides=["env.randomise.fn_up_hz=[0.8,1.2]", "env.randomise.redraw=episode"])
    assert cfg.env.randomise.fn_up_hz == [0.8, 1.2] and cfg.env.randomise.redraw == "episode"
    path = tmp_path / "c.yaml"
    path.write_text(to_yaml(cfg))
    again = load_config(files=[path])
    assert dataclasses.asdict(again) == dataclasses.asdict(cfg)


@pytest.mark.parametrize("item, words", [
    ("env.randomise.fn_up_hz=[1.2,0.8]", ["'env.randomise.fn_up_hz'", "low <= high", "[0.9, 1.1]"]),
    ("env.randomise.zeta_up=[0.5]", ["'env.randomise.zeta_up'", "range [low, high]"]),
    ("env.randomise.motor_tau_s=[1,16]", ["'env.randomise.motor_tau_s'", "1.12", "outside what the plant allows",
                                          "[0.005, 1.0]", "Narrow the range"]),
    ("env.randomise.fn_up_hz=[-1,1]", ["'env.randomise.fn_up_hz'", "-1", "outside the allowed range"]),
    ("env.randomise.redraw=always", ["'env.randomise.redraw'", "'never', 'episode'"]),
    ("env.randomise.fn_up=[0.9,1.1]", ["Did you mean 'env.randomise.fn_up_hz'"]),
])
def test_bad_ranges_are_refused_with_the_key_and_the_fix(item, words):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[item])
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_the_cli_refuses_a_bad_range_before_writing_anything(tmp_path):
    run = tmp_path / "r"
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--run-dir", str(run),
                          "env.randomise.magnus_k=[1.5,0.5]"], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 2 and "env.randomise.magnus_k" in res.stderr and "Traceback" not in res.stderr
    assert not run.exists()


def test_a_rig_refuses_randomisation():
    class NoPhysics:                        # a plant whose physics cannot be set, as the rig's
        num_envs, dtype = 1, torch.float32

    cfg = load_config(overrides=DR)
    with pytest.raises(ConfigError, match="env.randomise.redraw=never"):
        TandemCore(cfg, plant=NoPhysics())


# ------------------------------------------------------------------------------------------------ draws
def test_draws_are_reproducible_from_the_seed_and_differ_across_envs():
    a, b = _episodes(_core(3), 3), _episodes(_core(3), 3)
    assert torch.equal(a, b)
    assert len(set(a[0].tolist())) > 3                          # envs draw different sets
    assert not torch.equal(a[1], a[2])                          # and draw again at every episode start
    assert not torch.equal(a, _episodes(_core(4), 3))           # another seed, other draws
    lo, hi = load_config().env.randomise.fn_up_hz
    assert float(a.min()) >= 1.35 * lo - 1e-6 and float(a.max()) <= 1.35 * hi + 1e-6


def test_every_draw_is_a_pool_set_with_its_own_baseline():
    core = _core(5)
    _episodes(core, 2)
    pool = parameter_pool(core.cfg)
    table = torch.stack([pool[k] for k in RANDOMISED_FIELDS], 1)                            # (P, F)
    have = torch.stack([core.plant.params(k).double() for k in RANDOMISED_FIELDS], 1)      # (N, F)
    rel = (have[:, None] - table[None]).abs() / table.abs().amax(0).clamp(min=1e-12)           # (N, P, F)
    match = rel.amax(2)
    assert bool((match.amin(1) < 1e-5).all())                  # each env holds one of the pool's sets
    assert torch.equal(core.baseline, core.plant.baseline_rms().to(core.dtype))


def test_draws_continue_exactly_after_a_state_dict_round_trip():
    core = _core(7)
    _episodes(core, 2)
    other = _core(0)
    other.load_state_dict(core.state_dict())
    assert torch.equal(core.draws, other.draws)
    assert torch.equal(_episodes(core, 2), _episodes(other, 2))


def test_running_on_keeps_the_state_and_restarts_take_the_new_sets_developed_state():
    core = _core(2, n=4, extra=["env.uncontrolled_fraction=0.5"])
    for _ in range(core.episode_steps):
        res = core.step(torch.ones(4, 1))                       # spin up: no reset gives this state
    core.reset_envs(res.truncated)
    rpm = core.plant.rpm[:, 0].abs()
    assert float(rpm[:2].max()) == 0.0 and float(rpm[2:].min()) > 200    # envs 0, 1 restart; 2, 3 run on


# ------------------------------------------------------------------------------------------------ R
def test_the_robust_score_of_an_open_loop_law_matches_a_direct_openloop_computation():
    from marl_viv.classical import laws
    from marl_viv.training.curriculum import resolve_task
    from marl_viv.envs.rollout import ROBUST_SET, validate_robust
    from marl_viv.plant.openloop import Forcing, run_open_loop

    cfg, _ = resolve_task("staggered_2stage")
    law = {"family": "open_loop", "wave": "square", "params": dict(zip(
        laws.OpenLoopFamily(1).labels(), [-0.5, 0.5, 0.53, 0.0, 0.0, 1.0, 0.0]))}
    fam, theta = laws.law_of(law)
    got = validate_robust(cfg, laws.law_policy(fam, theta), 1000)
    direct = []
    for (name, factors), row in zip(ROBUST_SET, got["rows"]):
        plant = dataclasses.replace(cfg.plant, **{k: getattr(cfg.plant, k) * f for k, f in factors.items()})
        d = run_open_loop(plant, [Forcing(offset_over_d=1.0, amp_u=0.5, f_u=0.53, bias_u=-0.5, bang_bang=True)] * 4
                          )["delta"].mean(0)
        direct.append(100 * (0.2 * float(d[0]) + 0.8 * float(d[1])))
        # other starts and the measured (noisy) signal: within 2 points per condition
        assert row["score"] == pytest.approx(direct[-1], abs=2.0), name
    assert got["mean"] == pytest.approx(np.mean(direct), abs=0.5)
    assert got["worst"] == pytest.approx(min(direct), abs=1.0)
    assert got["worst_condition"] == "top_speed_up x0.8"       # the law's amplitude is the motor's top speed


def test_a_malformed_law_is_refused_with_the_fix():
    from marl_viv.classical import laws

    with pytest.raises(ConfigError, match="needs 'family'"):
        laws.law_of({"family": "open_loop", "params": {"bias_0": 0.1}})


# ------------------------------------------------------------------------------------------------ training
def _train(args, cwd):
    return subprocess.run([sys.executable, "-m", "marl_viv.train", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def test_a_short_training_across_plants_through_the_cli_resumes_exactly(tmp_path):
    common = ["--config", "underactuated_staggered", "--algo", "ppo", "--no-eval", "env.num_envs=4",
              "train.num_steps_per_env=16", "train.hidden=[16,16]", "env.episode_steps=20", "train.save_interval=1",
              *DR, "env.randomise.zeta_up=[0.5,3.0]"]
    full, part = tmp_path / "full", tmp_path / "part"
    assert _train([*common, "--run-dir", str(full), "train.iterations=4"], tmp_path).returncode == 0
    res = _train([*common, "--run-dir", str(part), "train.iterations=2"], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    res = _train(["--resume", str(part), "train.iterations=4"], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert load_config(files=[part / "config.yaml"]).env.randomise.zeta_up == [0.5, 3.0]
    a, b = (torch.load(r / "checkpoints" / "ckpt-4.pt", weights_only=False) for r in (full, part))
    assert torch.equal(a["env"]["draws"], b["env"]["draws"]) and int(a["env"]["draws"].min()) >= 2
    for x, y in zip(a["algs"][0]["actor_state_dict"].values(), b["algs"][0]["actor_state_dict"].values()):
        assert torch.equal(x, y)


def test_a_population_selected_by_the_robust_score(tmp_path):
    cur = tmp_path / "robust_pop.yaml"
    cur.write_text("""description: a population judged over R
base: underactuated_staggered
algo: ppo
overrides: {env.num_envs: 4, train.num_steps_per_env: 16, train.hidden: '[16,16]', train.eval_steps: 60,
            env.episode_steps: 32, env.randomise.redraw: episode, env.randomised_pool: 8}
stages:
  - name: s1
    overrides: {reward.w_u: 0.2, reward.w_d: 0.8}
    advance: {episodes: 1}
    population: 2
    select: robust
""")
    run = tmp_path / "run"
    res = _train(["--curriculum", str(cur), "--run-dir", str(run), "--no-eval"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.count("over R worst") == 2
    end = json.loads((run / "summary.json").read_text())["stage_ends"][0]
    assert end["selected_by"] == "robust"
    best = max(end["candidates"], key=lambda c: c["robust_mean"])
    assert end["selected_seed"] == best["seed"] and all(c["robust_worst"] <= c["robust_mean"]
                                                         for c in end["candidates"])
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "candidates" / "stage-1-0"))
    acc.Reload()
    assert {"Validation/robust_worst", "Validation/robust_mean", "Validation/score"} <= set(acc.Tags()["scalars"])


def test_select_robust_needs_a_population_or_keep_better(tmp_path):
    from marl_viv.training import curriculum

    cur = tmp_path / "c.yaml"
    cur.write_text("base: underactuated_staggered\nstages:\n  - name: a\n    overrides: {}\n"
                   "    advance: {episodes: 1}\n    select: robust\n")
    with pytest.raises(ConfigError, match="judges the candidates of a population or the start and end of a "
                                          "keep_better stage, but the stage has neither"):
        curriculum.load(str(cur))
    ok = tmp_path / "ok.yaml"
    ok.write_text(cur.read_text() + "    keep_better: true\n")
    assert curriculum.load(str(ok)).stages[0].select == "robust"
    cur.write_text(cur.read_text().replace("select: robust", "select: best\n    population: 2"))
    with pytest.raises(ConfigError, match="select = 'best'; choose from nominal, robust"):
        curriculum.load(str(cur))


# ------------------------------------------------------------------------------------------------ imitation
def test_behaviour_cloning_of_the_shipped_law_deploys_like_the_law():
    from marl_viv.classical import laws
    from marl_viv.training.runner import make_trainer

    cfg = load_config(files=["underactuated_staggered"], overrides=[
        "env.num_envs=4", "train.hidden=[64,64]", "train.squash_mean=true", "reward.w_u=0.2", "reward.w_d=0.8",
        "train.imitate_law=staggered_2stage", "train.imitate_steps=1500"])
    tr = make_trainer(cfg)
    before = torch.get_rng_state()
    out = laws.imitate_into(tr, cfg, log=lambda *a: None)
    assert torch.equal(torch.get_rng_state(), before)            # the run's own random stream is untouched
    assert out["samples"] == 2 * 256 * 600 and out["loss"] < 0.05
    assert out["actor_score"] == pytest.approx(out["law_score"], abs=4.0) and out["law_score"] > 90


def test_imitation_is_refused_where_it_cannot_apply(tmp_path):
    with pytest.raises(ConfigError, match="train.algo = 'mappo'.*--algo ppo"):
        load_config(overrides=["train.algo=mappo", "train.imitate_law=staggered_2stage"])
    with pytest.raises(ConfigError, match="available: inline_asym, inline_asym_robust, staggered_2stage, "
                                          "staggered_2stage_robust"):
        load_config(overrides=["train.imitate_law=staggerd"])
    bad = tmp_path / "law.json"
    bad.write_text('{"best": {"family": "open_loop"')
    from marl_viv.classical import laws

    with pytest.raises(ConfigError, match="is not a law of marl_viv.baseline"):     # refused before any run
        load_config(files=["underactuated_staggered"], overrides=[f"train.imitate_law={bad}"])
    cfg = load_config(files=["underactuated_staggered"])
    with pytest.raises(ConfigError, match="cannot be read as JSON"):
        laws.resolve_law(cfg, str(bad))
    with pytest.raises(ConfigError, match="law for 1 motor.*this task actuates 2"):
        laws.resolve_law(load_config(), "staggered_2stage")


def test_a_short_training_from_the_law_through_the_cli(tmp_path):
    run = tmp_path / "r"
    common = ["--config", "underactuated_staggered", "--no-eval", "env.num_envs=4", "train.num_steps_per_env=16",
              "train.hidden=[32,32]", "train.save_interval=1", "train.imitate_law=staggered_2stage",
              "train.imitate_steps=50", *DR]
    res = _train([*common, "--run-dir", str(run), "train.iterations=1"], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "imitation of a_0 = -0.92 +0.92 square(2pi 0.528 Hz t)" in res.stdout
    res = _train(["--resume", str(run), "train.iterations=2"], tmp_path)
    assert res.returncode == 0 and "imitation of" not in res.stdout      # a resumed run keeps its actor
    assert (run / "checkpoints" / "ckpt-2.pt").exists()


# ------------------------------------------------------------------------------------------------ asymmetric critic
def test_the_critic_sees_the_plant_parameters_and_the_actor_does_not():
    from marl_viv.envs.rsl_rl_env import observation_groups

    core = _core(3, extra=["obs.critic_params=true"])
    _episodes(core, 1)
    groups = observation_groups(core)
    assert groups["policy"].shape == (6, 60) and groups["critic"].shape == (6, 60 + len(RANDOMISED_FIELDS))
    assert core.state_dim == 71 and torch.equal(groups["critic"][:, :60], groups["policy"])
    j = RANDOMISED_FIELDS.index("fn_up_hz")
    expected = torch.log(core.plant.params("fn_up_hz") / 1.35)
    assert torch.allclose(groups["critic"][:, 60 + j], expected.float(), atol=1e-6)
    assert float(groups["critic"][:, 60:].abs().max()) > 0.01

    class NoParams:                             # a plant whose values cannot be read, as a rig's
        num_envs, dtype = 6, torch.float32

    rigish = TandemCore(load_config(overrides=["env.num_envs=6", "obs.critic_params=true"]), plant=NoParams())
    assert torch.equal(rigish.plant_factors(), torch.zeros(6, len(RANDOMISED_FIELDS)))


def test_a_short_asymmetric_training_through_the_cli_exports_an_actor_only_policy(tmp_path):
    pytest.importorskip("onnxruntime")
    run = tmp_path / "r"
    res = _train(["--config", "underactuated_staggered", "--run-dir", str(run), "env.num_envs=4",
                  "train.num_steps_per_env=16", "train.hidden=[16,16]", "train.iterations=2", "train.eval_steps=30",
                  "obs.critic_params=true", *DR], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    ck = torch.load(run / "checkpoints" / "ckpt-2.pt", weights_only=False)
    critic_in = [v for k, v in ck["algs"][0]["critic_state_dict"].items() if k.endswith("weight")][0]
    assert critic_in.shape[1] == 71
    out = tmp_path / "p.onnx"
    res = subprocess.run([sys.executable, "-m", "marl_viv.export", str(run), "--out", str(out)], capture_output=True,
                         text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    res = subprocess.run([sys.executable, "-m", "marl_viv.evaluate", "--policy", str(out), "--no-plots"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    from_file = json.loads((tmp_path / "p.onnx.eval" / "eval.json").read_text())
    from_run = json.loads((run / "eval.json").read_text())
    assert from_file["delta_d"] == pytest.approx(from_run["delta_d"], abs=1e-4)
