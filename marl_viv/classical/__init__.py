"""Classical control laws (open-loop and delayed feedback), their search, and imitation of a law into a trainer's
actor (:mod:`~marl_viv.classical.laws`): the yardstick every learned policy is scored against, and its warm start."""
