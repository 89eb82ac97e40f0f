"""``python -m marl_viv.export RUN``: one self-contained policy file per run, for a rig PC without marl_viv.

    python -m marl_viv.export runs/fully_actuated-ppo-...                      # RUN/policy.onnx + policy.onnx.json
    python -m marl_viv.export RUN --format torchscript --out policy.pt         # policy.pt + policy.pt.json

The file holds the deterministic policy of the run's newest checkpoint as one graph on the joint observation
(float32, Shape (N, 4T), or (N, 4T + 2) with ``obs.clock_hz``) with the observation normaliser and the action
clipping inside; its output is the PWM command of every actuated motor, Shape (N, 1) or (N, 2). For ``mappo``
and ``ippo`` agent i's command depends on its own local-observation columns only. The JSON sidecar
(``FILE.json``) holds the observation layout, agents, action scaling, input and output names, the resolved
config and its SHA-256, and the checkpoint it came from. ``python -m marl_viv.evaluate --policy FILE`` deploys
from the file and its sidecar alone (``--rig NAME`` on a rig). With the clock, the caller feeds sin and cos of
2 pi f k dt, k counting its commands from 0 (the sidecar's ``clock`` block).
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import nn

from marl_viv import run_dir
from marl_viv.cli import cpu_threads
from marl_viv.config import load_config, to_yaml
from marl_viv.envs.core import AGENT_NAMES, local_columns, obs_blocks
from marl_viv.errors import ConfigError
from marl_viv.run_dir import atomic_write_text, read_json
from marl_viv.training.runner import load_run

if TYPE_CHECKING:
    from marl_viv.config import Cfg

FORMATS = {"onnx": ".onnx", "torchscript": ".pt"}


class _SB3Mean(nn.Module):
    """The mean action of an SB3 ActorCriticPolicy (what ``predict(deterministic=True)`` returns before clipping)."""

    def __init__(self, policy):
        super().__init__()
        self.features = policy.pi_features_extractor
        self.mlp = policy.mlp_extractor.policy_net
        self.head = policy.action_net

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.mlp(self.features(obs)))


class JointPolicy(nn.Module):
    """Deterministic joint policy: joint observation (N, 4T) -> clipped commands (N, actuated).

    Args:
        heads: one module per learner, each mapping its input columns to its commands.
        columns: per head, the joint-observation columns it reads (in order).
    """

    def __init__(self, heads: list[nn.Module], columns: list[list[int]]):
        super().__init__()
        self.heads = nn.ModuleList(heads)
        for i, cols in enumerate(columns):
            self.register_buffer(f"cols_{i}", torch.tensor(cols, dtype=torch.long))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Observations (N, obs_dim) -> clipped commands (N, 2)."""
        outs = [head(obs.index_select(1, getattr(self, f"cols_{i}"))) for i, head in enumerate(self.heads)]
        return torch.cat(outs, dim=1).clamp(-1.0, 1.0)


def joint_policy(cfg, trainer) -> tuple[JointPolicy, list[dict]]:
    """The exportable module of a loaded trainer, and per agent the columns its commands depend on."""
    actuated = 2 if cfg.env.actuation == "fully_actuated" else 1
    agents = list(AGENT_NAMES[:actuated])
    joint = list(range(obs_blocks(cfg)[-1][2]))
    local = [local_columns(i, cfg) for i in range(actuated)]
    algo = cfg.train.algo
    if algo == "sb3_ppo":
        heads, columns = [_SB3Mean(trainer.model.policy)], [joint]
    else:
        heads = [alg.get_policy().as_onnx() for alg in trainer.algs]      # rsl-rl's export form: normaliser + MLP
        columns = {"ppo": [joint], "mappo": [sum(local, [])], "ippo": local}[algo]
    reads = [{"agent": a, "columns": (local[i] if algo in ("mappo", "ippo") else joint)} for i, a in enumerate(agents)]
    model = JointPolicy([h.cpu().eval() for h in heads], columns).eval()
    return model, reads


def sidecar(cfg, run: Path, ckpt: Path, fmt: str, file: Path, reads: list[dict]) -> dict:
    """The JSON that travels with an exported policy (see the module docstring)."""
    t = cfg.obs.history
    text = to_yaml(cfg)
    return {
        "format": fmt, "file": file.name, "algo": cfg.train.algo, "actuation": cfg.env.actuation,
        "arrangement": cfg.env.arrangement, "agents": [r["agent"] for r in reads], "history": t,
        "control_period_s": cfg.plant.dt_s * cfg.plant.substeps,
        "input": {"name": "obs", "dtype": "float32", "shape": ["N", obs_blocks(cfg)[-1][2]],
                  "layout": [_block(b, start, stop, cfg) for b, start, stop, _ in obs_blocks(cfg)]},
        "output": {"name": "actions", "dtype": "float32", "shape": ["N", len(reads)],
                   "meaning": "PWM command per actuated motor, clipped to [-1, 1] inside the graph"},
        "action_scaling": {"pwm_range": [-1.0, 1.0],
                           "rpm_at_full_command": [cfg.plant.motor_max_rpm_up, cfg.plant.motor_max_rpm_down]
                           [:len(reads)]},
        "agent_inputs": reads, "run": str(run), "checkpoint": ckpt.name,
        "config_sha256": hashlib.sha256(text.encode()).hexdigest(), "config": text,
    }


def _block(name: str, start: int, stop: int, cfg) -> dict:
    if name == "clock":
        return {"block": name, "columns": [start, stop], "order": "sin, cos of 2 pi f k dt", "hz": cfg.obs.clock_hz,
                "k": "control steps since the policy's first step (0 at the first command)"}
    return {"block": name, "columns": [start, stop], "order": "oldest first"}


def export_run(run: Path, fmt: str = "onnx", out: Path | None = None) -> Path:
    """Write the policy file and its sidecar; returns the policy file's path."""
    if fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r}: choose onnx (onnxruntime) or torchscript (torch.jit).")
    cfg, tr = load_run(run)
    ckpt = run_dir.latest_checkpoint(run, ".zip" if cfg.train.algo == "sb3_ppo" else ".pt")
    model, reads = joint_policy(cfg, tr)
    out = Path(out) if out else run / f"policy{FORMATS[fmt]}"
    out.parent.mkdir(parents=True, exist_ok=True)
    example = torch.zeros(1, obs_blocks(cfg)[-1][2])
    tmp = out.with_name(out.name + ".tmp")
    with torch.no_grad():
        if fmt == "torchscript":
            torch.jit.trace(model, example).save(str(tmp))
        else:
            _onnx_export(model, example, tmp)
    tmp.replace(out)
    atomic_write_text(out.with_name(out.name + ".json"), json.dumps(sidecar(cfg, run, ckpt, fmt, out, reads), indent=2))
    return out


def _onnx_export(model: nn.Module, example: torch.Tensor, path: Path) -> None:
    try:
        import onnx  # noqa: F401  (torch's exporter needs it)
    except ImportError:
        raise ConfigError("--format onnx needs the onnx package: pip install 'marl_viv[export]' (onnx, onnxruntime), "
                          "or use --format torchscript.") from None
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (example,), str(path), input_names=["obs"], output_names=["actions"],
                          dynamic_axes={"obs": {0: "N"}, "actions": {0: "N"}}, dynamo=False)


# ------------------------------------------------------------------------------------------------------- loading
def load_policy(path: str | Path) -> tuple:
    """(sidecar dict, act) of an exported file: ``act(obs float32 array (N, 4T)) -> commands array (N, actuated)``."""
    import numpy as np

    path = Path(path)
    meta_path = path.with_name(path.name + ".json")
    if not path.is_file() or not meta_path.is_file():
        what = "no such file" if not path.is_file() else "no sidecar " + str(meta_path)
        raise ConfigError(f"--policy {str(path)!r}: {what}. "
                          f"Pass a file written by python -m marl_viv.export (it writes FILE and FILE.json).")
    fix = "Export the run again (python -m marl_viv.export RUN), which writes both files anew."
    meta = read_json(meta_path, f"--policy {str(path)!r}: its sidecar", fix)
    fmt = meta.get("format") if isinstance(meta, dict) else None
    if fmt not in FORMATS or not isinstance(meta.get("config"), str):
        raise ConfigError(f"--policy {str(path)!r}: its sidecar has format {fmt!r} and "
                          f"{'a' if isinstance(meta, dict) and 'config' in meta else 'no'} config; a marl_viv sidecar "
                          f"names a format of {sorted(FORMATS)} and holds the run's config. {fix}")
    try:
        if fmt == "onnx":
            try:
                import onnxruntime as ort
            except ImportError:
                raise ConfigError("An ONNX policy needs onnxruntime: pip install onnxruntime (or export with --format "
                                  "torchscript).") from None
            sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            return meta, lambda obs: sess.run(["actions"], {"obs": np.asarray(obs, dtype=np.float32)})[0]
        module = torch.jit.load(str(path), map_location="cpu")
    except ConfigError:
        raise
    except Exception as err:       # onnxruntime and torch.jit raise their own types for a damaged file
        first = str(err).strip().splitlines()[0][:200] if str(err).strip() else type(err).__name__
        raise ConfigError(f"--policy {str(path)!r} is not a valid {fmt} policy file ({first}): it is damaged, "
                          f"truncated or another file under that name. {fix}") from None

    def act(obs):
        with torch.no_grad():
            return module(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy()
    return meta, act


def config_of(meta: dict) -> Cfg:
    """The resolved config stored in a sidecar (its hash checked)."""
    import yaml

    text = meta["config"]
    if hashlib.sha256(text.encode()).hexdigest() != meta.get("config_sha256"):
        raise ConfigError("The policy's sidecar config does not match its config_sha256: the JSON was edited or is "
                          "damaged. Export the run again.")
    return load_config(base=yaml.safe_load(text))


def main(argv: list[str] | None = None) -> int:
    """Export a run's policy to ONNX or TorchScript; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m marl_viv.export", description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="run directory written by python -m marl_viv.train")
    ap.add_argument("--format", default="onnx", choices=sorted(FORMATS), help="onnx (default) or torchscript")
    ap.add_argument("--out", default=None, help="policy file (default RUN/policy.onnx or RUN/policy.pt)")
    args = ap.parse_args(argv)
    cpu_threads()
    out = export_run(Path(args.run), args.format, args.out)
    print(f"wrote {out} and {out.name}.json")
    return 0
