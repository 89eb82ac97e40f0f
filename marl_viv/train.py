"""``python -m marl_viv.train``: train a controller on the embedded surrogate.

Examples::

    python -m marl_viv.train --config fully_actuated --algo ppo
    python -m marl_viv.train --config fully_actuated --algo sb3_ppo train.episodes=200
    python -m marl_viv.train --config underactuated_inline_asym --algo ppo reward.w_u=0.3 train.iterations=300
    python -m marl_viv.train --resume runs/fully_actuated-ppo-20261213-081500

The run directory holds config.yaml, version.txt, TensorBoard events, checkpoints/ckpt-<n>, summary.json and,
after training, eval.json and the deployment figures (python -m marl_viv.evaluate). Ctrl-C (or SIGTERM) finishes the
current iteration, writes a checkpoint and exits 130; --resume continues with the same iteration counter, optimiser
and normaliser state.
"""

from __future__ import annotations

from marl_viv.cli import run_cli
from marl_viv.deploy.evaluate import evaluate_run
from marl_viv.training.command import parse, run_job


def main(argv: list[str] | None = None) -> int:
    """Parse the command line and run the job it names, deploying the final policy (marl_viv.deploy); returns the
    exit code."""
    return run_job(parse(argv), argv, evaluate=evaluate_run)


if __name__ == "__main__":
    run_cli(main)
