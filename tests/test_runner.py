"""The one training loop (marl_viv.training.runner): behaviour-preserving against parameters recorded before it existed.

``tests/data/runner_reference.json`` holds, per algorithm, the shape and sum (and SHA-256) of every parameter
tensor after 3 PPO updates of ``python -m marl_viv.train --config fully_actuated --algo A --seed 7`` (plus the
small overrides below), recorded with the hand-written loops that the Runner replaced. Re-record only when a
change of the numbers is intended: ``python tests/test_runner.py --record``.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest
import torch

REF = Path(__file__).parent / "data" / "runner_reference.json"
SMALL = ["env.num_envs=8", "train.num_steps_per_env=32", "env.episode_steps=64", "train.hidden=[32,32]"]
BUDGET = {"ppo": "train.iterations=3", "mappo": "train.iterations=3", "ippo": "train.iterations=3",
          "sb3_ppo": "train.episodes=3", "ppo_curriculum": ""}


def _digest(t: torch.Tensor) -> dict:
    t = t.detach().cpu().contiguous()
    return {"sha256": hashlib.sha256(t.numpy().tobytes()).hexdigest(), "shape": list(t.shape),
            "sum": float(t.double().sum())}


def parameters(run: Path, algo: str) -> dict:
    """{name: digest} of every actor and critic parameter in the run's newest checkpoint."""
    from marl_viv import run_dir

    if algo.startswith("sb3"):
        from stable_baselines3 import PPO

        model = PPO.load(run_dir.latest_checkpoint(run, ".zip"), device="cpu")
        return {k: _digest(v) for k, v in model.policy.state_dict().items()}
    ck = torch.load(run_dir.latest_checkpoint(run, ".pt"), weights_only=False, map_location="cpu")
    out = {}
    for i, alg in enumerate(ck["algs"]):
        for part in ("actor_state_dict", "critic_state_dict"):
            for k, v in alg[part].items():
                out[f"{i}/{part}/{k}"] = _digest(v)
    return out


CURRICULUM = """description: two tiny stages (the runner's reference)
base: underactuated_staggered
algo: ppo
overrides: {env.num_envs: 8, train.num_steps_per_env: 32, train.hidden: '[32,32]', env.episode_steps: 64}
stages:
  - name: s1
    overrides: {reward.w_u: 0.0, reward.w_d: 1.0, train.entropy_coef_end: 0.0}
    advance: {episodes: 1}
  - name: s2
    overrides: {reward.w_u: 0.2, reward.w_d: 0.8, train.learning_rate: 0.0003}
    advance: {episodes: 2}
    carry: [actor, critic, optimizer]
"""


def train_three(tmp_path: Path, algo: str, more: tuple[str, ...] = ()) -> Path:
    from marl_viv.train import main

    run = tmp_path / algo
    if algo == "ppo_curriculum":       # two stages, a warm start between them: 1 + 2 updates
        (tmp_path / "cur.yaml").write_text(CURRICULUM)
        assert main(["--curriculum", str(tmp_path / "cur.yaml"), "--seed", "7", "--run-dir", str(run), "--no-eval",
                     "--quiet"]) == 0
        return run
    extra = SMALL if algo != "sb3_ppo" else ["env.episode_steps=64", "train.batch_size=32"]
    code = main(["--config", "fully_actuated", "--algo", algo, "--seed", "7", "--run-dir", str(run), "--no-eval",
                 "--quiet", BUDGET[algo], *extra, *more])
    assert code == 0
    return run


@pytest.mark.parametrize("algo", ["ppo", "mappo", "ippo", "sb3_ppo", "ppo_curriculum"])
def test_three_iterations_match_the_reference_within_float32_rounding(tmp_path, algo):
    """Each parameter tensor's shape and sum as recorded. Not bit for bit: float32 kernels round differently on
    another CPU (seen: the 7th significant digit after 3 updates), so the sums are compared to 1e-5 relative, far
    below what any change of the algorithm, its settings or its seed moves them (percents)."""
    ref = json.loads(REF.read_text())[algo]
    got = parameters(train_three(tmp_path, algo), algo)
    assert sorted(got) == sorted(ref)
    assert all(got[k]["shape"] == ref[k]["shape"] for k in ref)
    differ = {k: (got[k]["sum"], ref[k]["sum"]) for k in ref
              if got[k]["sum"] != pytest.approx(ref[k]["sum"], rel=1e-5, abs=1e-5)}
    assert not differ, differ


def _moved(got: dict, ref: dict) -> list[str]:
    return [k for k in ref if got[k]["sum"] != pytest.approx(ref[k]["sum"], rel=1e-5, abs=1e-5)]


def test_two_runs_in_one_process_are_bit_identical_and_a_one_percent_change_leaves_the_tolerance(tmp_path):
    """Determinism holds bit for bit on one machine; the cross-CPU tolerance still sees a real change: the
    learning rate 1 % higher moves every parameter tensor's sum out of it."""
    ref = json.loads(REF.read_text())["ppo"]
    a = parameters(train_three(tmp_path / "a", "ppo"), "ppo")
    b = parameters(train_three(tmp_path / "b", "ppo"), "ppo")
    assert {k: v["sha256"] for k, v in a.items()} == {k: v["sha256"] for k, v in b.items()}
    assert not _moved(a, ref)
    c = parameters(train_three(tmp_path / "c", "ppo", ("train.learning_rate=0.00101",)), "ppo")
    assert len(_moved(c, ref)) == len(ref), sorted(set(ref) - set(_moved(c, ref)))


def record() -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        REF.write_text(json.dumps({a: parameters(train_three(Path(d), a), a) for a in BUDGET}, indent=1) + "\n")
    print(f"wrote {REF}")


if __name__ == "__main__" and "--record" in sys.argv:
    torch.set_num_threads(1)
    record()
