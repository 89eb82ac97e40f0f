"""The robust law search (python -m marl_viv.baseline --robust): its objective, its plant sets, the batched scoring of
laws on plant sets against one law at a time, and a small search end to end through the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from marl_viv.classical import laws
from marl_viv.config import FIT_SPREAD, RANDOMISED_FIELDS, RandomiseCfg, load_config
from marl_viv.envs.rollout import validate_batch


def test_the_objective_is_the_mean_of_the_worst_quarter():
    s = np.array([[90.0, 80.0, 70.0, 95.0, 60.0, 99.0, 85.0, 88.0],
                  [75.0] * 8])
    assert laws.robust_objective(s).tolist() == [65.0, 75.0]           # worst 2 of 8: (60 + 70) / 2
    assert laws.robust_objective(s[:, :2]).tolist() == [80.0, 75.0]     # at least one set


def test_plant_sets_are_reproducible_and_inside_the_ranges():
    cfg = load_config(files=["underactuated_staggered"])
    a, b, c = laws.plant_sets(cfg, 3), laws.plant_sets(cfg, 3), laws.plant_sets(cfg, 4)
    for name in RANDOMISED_FIELDS:
        lo, hi = (float(v) * float(getattr(cfg.plant, name)) for v in getattr(cfg.env.randomise, name))
        assert a[name].shape == (laws.ROBUST_SETS,) and torch.equal(a[name], b[name])
        assert float(a[name].min()) >= min(lo, hi) - 1e-12 and float(a[name].max()) <= max(lo, hi) + 1e-12
        if hi > lo:
            assert not torch.equal(a[name], c[name])


def test_laws_on_plant_sets_in_one_batch_score_as_each_alone():
    cfg = load_config(files=["underactuated_staggered"], overrides=["reward.w_u=0.2", "reward.w_d=0.8"])
    fam = laws.OpenLoopFamily(1, "sine")
    thetas = np.array([[-0.8, 1.0, 0.5, 0.0, 0.0, 1.0, 0.0], [0.0, 0.9, 0.6, 0.0, 0.0, 1.0, 0.0]])
    sets = {k: v[:3] for k, v in laws.plant_sets(cfg, 0).items()}
    got = laws.scores_on_plants(cfg, fam, thetas, 120, 11, sets)
    assert got.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            _, alone = validate_batch(cfg, laws.law_policy(fam, thetas[i]), 120, torch.tensor([11 + j]),
                                      {k: v[j:j + 1] for k, v in sets.items()})
            assert got[i, j] == pytest.approx(float(alone[0]), abs=1e-6)
    assert not np.allclose(got[0], got[0, 0])                             # the sets are different plants


def test_a_small_robust_search_through_the_cli(tmp_path, monkeypatch):
    """``baseline --robust``: each family's law (two open-loop waves and the feedback law), each with its worst and
    mean over R; the winner is the one with the best re-scored robust objective, and its R figures are those of a
    direct validation. On a plant file (an identified rig, ``--plant``): R lies around that plant; a fit marked poor
    is refused."""
    plant = tmp_path / "identified.yaml"
    plant.write_text("plant: {fn_up_hz: 1.25, zeta_up: 0.004}\nfit: {verdict: good fit, reasons: []}\n")
    cmd = [sys.executable, "-m", "marl_viv.baseline", "--config", "underactuated_staggered", "--budget", "quick",
           "--robust", "--json", "--plant", str(plant), "train.eval_steps=150", "reward.w_u=0.2", "reward.w_d=0.8"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout)
    assert out["plant"] == str(plant)
    assert out["objective"] == "robust" and sorted(r["family"] for r in out["laws"]) == ["feedback"] + ["open_loop"] * 2
    scores = [r["search_score"] for r in out["laws"]]
    assert scores == sorted(scores, reverse=True) and out["best"] == out["laws"][0]
    from marl_viv.envs.rollout import validate_robust

    cfg = load_config(files=["underactuated_staggered"], overrides=["plant.fn_up_hz=1.25", "plant.zeta_up=0.004",
                                                                     "train.eval_steps=150", "reward.w_u=0.2",
                                                                     "reward.w_d=0.8"])
    fam, theta = laws.law_of(out["best"])
    direct = validate_robust(cfg, laws.law_policy(fam, theta), 150)
    # the figures are those of the law as written in the JSON: exactly what deploying the file gives
    assert (out["best"]["robust_mean"], out["best"]["robust_worst"]) == (direct["mean"], direct["worst"])
    assert out["best"]["robust_worst_condition"] == direct["worst_condition"]
    plant.write_text("plant: {fn_up_hz: 1.25}\nfit: {verdict: poor fit, reasons: [fn_up_hz at a bound]}\n")
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert res.returncode == 2 and "marked this fit poor (fn_up_hz at a bound)" in res.stderr, res.stderr[-2000:]
    assert "--accept-poor-fit" in res.stderr and "Traceback" not in res.stderr


def test_a_fits_plant_file_draws_the_plants_a_policy_trains_across_within_the_fits_spread(tmp_path):
    """``--plant FILE`` of an identified fit sets env.randomise to FIT_SPREAD (the robust search's plant sets and a
    training's plants lie that close to the fit); the user's own range wins; a hand-written file (no ``fit:``)
    keeps the wide defaults."""
    from marl_viv.training.command import parse

    fit = tmp_path / "identified.yaml"
    fit.write_text("plant: {u_reduced: 6.657, fn_up_hz: 1.25}\nfit: {verdict: good fit, reasons: []}\n")
    cfg = load_config(files=["underactuated_staggered"], overrides=parse(["--plant", str(fit)]).overrides)
    assert cfg.plant.u_reduced == 6.657
    assert {k: tuple(getattr(cfg.env.randomise, k)) for k in FIT_SPREAD} == FIT_SPREAD
    sets = laws.plant_sets(cfg, seed=3)
    for k, (lo, hi) in FIT_SPREAD.items():
        v = float(getattr(cfg.plant, k))
        assert lo * v - 1e-9 <= float(sets[k].min()) and float(sets[k].max()) <= hi * v + 1e-9, k
    assert float(sets["u_reduced"].max() - sets["u_reduced"].min()) > 0.03 * 6.657      # drawn, not held
    mine = parse(["--plant", str(fit), "env.randomise.u_reduced=[0.9,1.1]"]).overrides
    assert load_config(files=["underactuated_staggered"], overrides=mine).env.randomise.u_reduced == [0.9, 1.1]
    fit.write_text("plant: {fn_up_hz: 1.25}\n")
    plain = load_config(files=["underactuated_staggered"], overrides=parse(["--plant", str(fit)]).overrides)
    assert plain.env.randomise.u_reduced == RandomiseCfg().u_reduced and plain.plant.fn_up_hz == 1.25
