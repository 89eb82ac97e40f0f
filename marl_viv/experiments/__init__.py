"""Experiments: benchmarks against in-run baselines (:mod:`~marl_viv.experiments.bench` and its subcommands), the
centralised-vs-single-agent comparison and the paper's study as independent trials."""
