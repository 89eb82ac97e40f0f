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


# How far 3 updates may land from the reference: the summed |difference| of the tensors' sums, relative to the summed
# |sum|. Measured against the reference (recorded on an Intel CPU with AVX-512, whose plant runs the hand-written
# kernel) on an AMD EPYC without AVX-512 (whose plant runs the compiled graphs): 1.4e-6 (sb3_ppo) to 3.0e-5
# (ppo_curriculum); the same 3 updates with the learning rate 1 % higher: 2.9e-3 (ppo), 2.8e-3 (mappo, ippo),
# 3.7e-4 (sb3_ppo). Per tensor a sum near zero moves by percents on another CPU, so no per-tensor tolerance holds.
REL_L1 = 2e-4


def distance(got: dict, ref: dict) -> float:
    """sum_k |got_k - ref_k| / sum_k |ref_k| over the parameter tensors' sums."""
    return sum(abs(got[k]["sum"] - ref[k]["sum"]) for k in ref) / sum(abs(v["sum"]) for v in ref.values())


@pytest.mark.parametrize("algo", ["ppo", "mappo", "ippo", "sb3_ppo", "ppo_curriculum"])
def test_three_iterations_match_the_reference_within_float32_rounding(tmp_path, algo):
    """Each parameter tensor's shape as recorded, and the sums within REL_L1 of the reference. Not bit for bit:
    float32 kernels round differently on another CPU (and the plant runs another kernel without AVX-512), and
    3 updates of a chaotic plant grow that, far less than any change of the algorithm, its settings or its seed."""
    ref = json.loads(REF.read_text())[algo]
    got = parameters(train_three(tmp_path, algo), algo)
    assert sorted(got) == sorted(ref)
    assert all(got[k]["shape"] == ref[k]["shape"] for k in ref)
    assert distance(got, ref) <= REL_L1, distance(got, ref)


def test_two_runs_in_one_process_are_bit_identical_and_a_one_percent_change_leaves_the_tolerance(tmp_path):
    """Determinism holds bit for bit on one machine; the cross-CPU tolerance still sees a real change: the
    learning rate 1 % higher lands ten times the tolerance away."""
    ref = json.loads(REF.read_text())["ppo"]
    a = parameters(train_three(tmp_path / "a", "ppo"), "ppo")
    b = parameters(train_three(tmp_path / "b", "ppo"), "ppo")
    assert {k: v["sha256"] for k, v in a.items()} == {k: v["sha256"] for k, v in b.items()}
    assert distance(a, ref) <= REL_L1
    c = parameters(train_three(tmp_path / "c", "ppo", ("train.learning_rate=0.00101",)), "ppo")
    assert distance(c, ref) > 10 * REL_L1, distance(c, ref)


def record() -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        REF.write_text(json.dumps({a: parameters(train_three(Path(d), a), a) for a in BUDGET}, indent=1) + "\n")
    print(f"wrote {REF}")


if __name__ == "__main__" and "--record" in sys.argv:
    torch.set_num_threads(1)
    record()
