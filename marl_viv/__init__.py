"""marl_viv: reinforcement learning of rotary VIV/WIV control for tandem cylinders, on a surrogate or a real rig.

Importing the package registers the Gymnasium env ``marl_viv/TandemVIV-v0``.
"""

__version__ = "0.1.0"


def _register() -> None:
    try:
        import gymnasium
    except ImportError:  # gymnasium is a dependency; stay importable without it for tooling
        return
    if "marl_viv/TandemVIV-v0" not in gymnasium.registry:
        gymnasium.register(id="marl_viv/TandemVIV-v0", entry_point="marl_viv.envs.gymnasium_env:TandemVIVEnv")


_register()
