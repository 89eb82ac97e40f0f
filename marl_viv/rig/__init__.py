"""The physical rig: serial codec and link, the device firmware and its emulator, the safe 10 Hz loop
(:class:`marl_viv.rig.plant.RigPlant`, a plant like the surrogate) and the probe (``python -m marl_viv.rig``).
Training on a rig is the training layer's (:mod:`marl_viv.training.rig_stage`)."""
