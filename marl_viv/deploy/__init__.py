"""Deployment: a trained policy run by the paper's protocol with its figures (:mod:`~marl_viv.deploy.evaluate`)
and exported to one self-contained file for a rig PC (:mod:`~marl_viv.deploy.export`)."""
