"""System identification: the surrogate fitted to a probe run's logs (:mod:`~marl_viv.sysid.identify`) and the
uncontrolled response sweep that calibrates it against the experiment (:mod:`~marl_viv.sysid.calibrate`)."""
