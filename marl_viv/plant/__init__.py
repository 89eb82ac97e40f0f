"""Plants: the batched surrogate model of the tandem-cylinder rig (and, in marl_viv.plant.rig, the real rig)."""

from marl_viv.plant.surrogate import PlantStep, SurrogatePlant

__all__ = ["SurrogatePlant", "PlantStep"]
