"""Classical baselines (marl_viv.baseline): the law families, the search, the CLI and its errors."""

import json
import math

import numpy as np
import pytest
import torch

from marl_viv.baseline import main as baseline_main     # the entry point of python -m marl_viv.baseline
from marl_viv.classical import laws
from marl_viv.training.curriculum import resolve_task
from marl_viv.config import load_config
from marl_viv.errors import ConfigError


def _core(num_envs=3, history=15):
    from marl_viv.envs.core import TandemCore

    cfg = load_config(files=["underactuated_inline_asym"], overrides=[f"env.num_envs={num_envs}",
                                                                      f"obs.history={history}"])
    core = TandemCore(cfg)
    core.reset(seed=0)
    return core


def test_open_loop_law_is_the_written_formula():
    core = _core()
    fam = laws.OpenLoopFamily(1, "sine")
    theta = torch.tensor([[-0.7, 1.0, 0.5, 0.0, 0.3, 1.5, 90.0]], dtype=torch.float64)
    for k in (0, 3, 17):
        t = 0.1 * k
        want = -0.7 + math.sin(2 * math.pi * 0.5 * t) + 0.3 * math.sin(2 * math.pi * 1.5 * t - math.pi / 2)
        assert float(fam.actions(theta, k, core)[0, 0]) == pytest.approx(max(-1.0, min(1.0, want)), abs=1e-12)
    sq = laws.OpenLoopFamily(2, "square")
    th2 = torch.tensor([[0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 90.0, 0.0, 1.0, 0.0]], dtype=torch.float64)
    a = sq.actions(th2, 1, core)[0]          # t = 0.1 s, f = 1 Hz: phase 36 deg; motor 1 lags 90 deg: -54 deg
    assert a.tolist() == [1.0, -1.0]


def test_feedback_law_reads_the_delayed_measured_displacements():
    core = _core(num_envs=2)
    for _ in range(5):
        core.step(torch.zeros(2, 1))
    fam = laws.FeedbackFamily(1)
    theta = torch.tensor([[0.1, 0.5, 3.0, -0.25, 0.0], [0.0, 0.0, 0.0, 1.0, 14.0]], dtype=torch.float64)
    a = fam.actions(theta, 0, core)
    h = core.hist.double()                           # (N, 4, T), oldest first: index T-1-d is d steps ago
    want0 = 0.1 + 0.5 * h[0, 0, 15 - 1 - 3] - 0.25 * h[0, 1, 15 - 1]
    want1 = h[1, 1, 0]
    assert float(a[0, 0]) == pytest.approx(float(want0.clamp(-1, 1)), abs=1e-6)
    assert float(a[1, 0]) == pytest.approx(float(want1.clamp(-1, 1)), abs=1e-6)


def test_batched_score_matches_the_deployment_protocol():
    """simulate() scores a law as deploy() does: one law alone, the same start, the same Delta."""
    cfg = load_config(files=["underactuated_inline_asym"], overrides=["train.eval_steps=400"])
    fam = laws.OpenLoopFamily(1, "sine")
    theta = np.array([0.0, 0.75, 0.35, 0.0, 0.0, 1.0, 0.0])
    dep = laws.deploy_law(cfg, fam, theta, seed=12345)
    d = laws.simulate(cfg, fam, theta[None], 400, seed=12345)[0]
    assert d[0] == pytest.approx(dep["delta_u"], abs=1e-9) and d[1] == pytest.approx(dep["delta_d"], abs=1e-9)
    assert laws.score_of(d[None], cfg)[0] == pytest.approx(100 * (0.2 * d[0] + 0.8 * d[1]))


def test_quick_search_finds_a_strong_inline_law():
    """The inline asymmetric case (0.2 / 0.8): a small search finds a law of score >= 85 (a 0.35 Hz sine of
    amplitude 0.75 scores ~93 on the surrogate); a law that does nothing scores ~0."""
    cfg = load_config(files=["underactuated_inline_asym"])
    fam = laws.OpenLoopFamily(1, "sine")
    res = laws.search(cfg, fam, generations=3, popsize=8, starts=1, finalists=4, repeats=2, log=lambda *a: None)
    dep = laws.deploy_law(cfg, fam, res["theta"])
    score = 100 * (0.2 * dep["delta_u"] + 0.8 * dep["delta_d"])
    assert score >= 85.0, (score, fam.describe(res["theta"]))
    assert res["env_steps"] == (440 + 3 * 8 + 4 * 2) * 1000
    idle = laws.simulate(cfg, fam, np.zeros((1, 7)) + [0, 0, 1, 0, 0, 1, 0], 1000)[0]
    assert abs(laws.score_of(idle[None], cfg)[0]) < 10.0


def test_cli_json_schema_and_curriculum_last_stage(capsys):
    cfg, what = resolve_task("staggered_2stage")
    assert (cfg.reward.w_u, cfg.reward.w_d, cfg.env.arrangement) == (0.2, 0.8, "staggered")
    assert "both_weighted" in what
    with pytest.raises(ConfigError, match="Curricula .*staggered_2stage"):
        resolve_task("staggerd_2stage")
    code = baseline_main(["--config", "underactuated_inline_asym", "--budget", "quick", "--json",
                          "train.eval_steps=300"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["w_u"] == 0.2 and out["env_steps"] > 0
    assert {r["family"] for r in out["laws"]} == {"open_loop", "feedback"} and len(out["laws"]) == 3
    for r in out["laws"]:
        assert set(r) >= {"law", "params", "delta_u", "delta_d", "score", "search_score", "env_steps", "wall_s"}
        assert r["score"] == pytest.approx(100 * (0.2 * r["delta_u"] + 0.8 * r["delta_d"]))
    assert out["best"] == max(out["laws"], key=lambda r: r["score"])
