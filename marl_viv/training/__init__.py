"""Training: the one loop (:mod:`~marl_viv.training.runner`), curricula of reward-weight stages with warm starts
(:mod:`~marl_viv.training.curriculum`, :mod:`~marl_viv.training.curriculum_run`), the rig stage and its run
session, and the jobs ``python -m marl_viv.train`` runs (:mod:`~marl_viv.training.command`)."""
