"""The GPU checks no session of this project has been able to run yet (no GPU was lent): one prepared script.

    python benchmarks/gpu_check.py [OUT_DIR]        # on a machine with a CUDA GPU and a CUDA build of torch

Each check runs even if an earlier one failed, and the script prints one JSON object (also written to
``OUT_DIR/gpu_check.json``; default ``$OUT`` or ``gpu_check/``), with ``ok`` per check and the error of a failed one:

1. ``plant_step``: one control step of the plant on the GPU (torch.compile path) from the CPU kernel's state
   equals the CPU step to float32 rounding (state within 1e-4 relative + 1e-6 absolute).
2. ``plant_amplitudes``: 60 s uncontrolled from the same developed state, RMS(Y/D) of each cylinder of 16 envs on
   the GPU within 1 % of the CPU's (the trajectories part at rounding; the limit cycle must not).
3. ``train_<algo>``: ``python -m marl_viv.train --device cuda`` for ppo, mappo, ippo (2 iterations) and sb3_ppo
   (2 episodes) through the CLI: exit 0, checkpoint, eval.json; then ``--resume`` of the ppo run to 4 iterations,
   and ``python -m marl_viv.evaluate`` of it.
4. ``bench_plant``: ``python -m marl_viv.bench plant --device cuda`` at 1 to 65,536 envs (figures, not limits).
5. ``bench_train``: ``python -m marl_viv.bench train --device cuda --algos ppo --seeds 0`` (time to target on
   the GPU; the CPU figures are in the README, rerun them on the same machine to compare).

About 5-10 minutes on one GPU, most of it first compilations. ``GPU_CHECK_DEVICE=cpu`` runs the same script on
the CPU (a dry run of the script itself: the device comparisons are then trivially equal).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

import torch

DEV = os.environ.get("GPU_CHECK_DEVICE", "cuda")
TINY = ["env.num_envs=4", "train.num_steps_per_env=16", "train.hidden=[32,32]", "train.eval_steps=60",
        "env.episode_steps=32"]


def _run(cmd: list[str], timeout: float = 900) -> subprocess.CompletedProcess:
    res = subprocess.run([sys.executable, *cmd], capture_output=True, text=True, timeout=timeout)
    if res.returncode != 0:
        raise RuntimeError(f"exit {res.returncode}: {' '.join(cmd)}\n{res.stdout[-1500:]}\n{res.stderr[-3000:]}")
    return res


def plant_step() -> dict:
    from marl_viv.config import PlantCfg
    from marl_viv.plant import SurrogatePlant

    cpu = SurrogatePlant(PlantCfg(), num_envs=37, seed=5)
    gpu = SurrogatePlant(PlantCfg(), num_envs=37, device=DEV, seed=5)
    g = torch.Generator().manual_seed(0)
    worst = 0.0
    for _ in range(30):
        a = torch.where(torch.rand(37, 2, generator=g) < 0.5, -1.0, 1.0)
        gpu.load_state_dict(cpu.state_dict())
        cpu.step(a)
        gpu.step(a.to(DEV))
        err = (gpu.x.cpu() - cpu.x).abs() / (1e-4 * cpu.x.abs() + 1e-6)
        worst = max(worst, float(err.max()))
    assert worst <= 1.0, f"GPU step differs from the CPU step by {worst:.2f}x the tolerance"
    return {"worst_over_tolerance": round(worst, 4)}


def plant_amplitudes() -> dict:
    from marl_viv.config import PlantCfg
    from marl_viv.plant import SurrogatePlant

    out = {}
    for dev in ("cpu", DEV):
        p = SurrogatePlant(PlantCfg(), num_envs=16, device=dev, seed=3)
        p.reset(seed=3)
        zeros = torch.zeros(16, 2, device=dev)
        ys = torch.stack([p.step(zeros).y_over_d.cpu() for _ in range(600)])
        out[dev] = ys.pow(2).mean(0).sqrt()
    rel = float(((out[DEV] - out["cpu"]).abs() / out["cpu"]).max())
    assert rel < 0.01, f"GPU amplitudes differ from the CPU's by {100 * rel:.2f} %"
    return {"max_rel_rms_diff": round(rel, 5), "rms_cpu_env0": out["cpu"][0].tolist()}


def train_algo(out: Path, algo: str) -> dict:
    run = out / f"train-{algo}"
    budget = "train.episodes=2" if algo == "sb3_ppo" else "train.iterations=2"
    t0 = time.perf_counter()
    _run(["-m", "marl_viv.train", "--config", "fully_actuated", "--algo", algo, "--device", DEV, "--run-dir",
          str(run), *TINY, budget])
    res = {"seconds": round(time.perf_counter() - t0, 1)}
    assert (run / "eval.json").exists() and list((run / "checkpoints").glob("ckpt-2.*")), "files missing"
    if algo == "ppo":
        _run(["-m", "marl_viv.train", "--resume", str(run), "train.iterations=4", "--no-eval"])
        summary = json.loads((run / "summary.json").read_text())
        assert summary["iterations"] == 4, f"resume ended at iteration {summary['iterations']}"
        ev = _run(["-m", "marl_viv.evaluate", str(run), "--no-plots"])
        res["evaluate"] = json.loads(ev.stdout.strip().splitlines()[-1])["delta_u"]
    return res


def bench_plant() -> dict:
    res = _run(["-m", "marl_viv.bench", "plant", "--device", DEV, "--num-envs", "1,1024,4096,16384,65536",
                "--json"])
    return json.loads(res.stdout)


def bench_train() -> dict:
    res = _run(["-m", "marl_viv.bench", "train", "--device", DEV, "--algos", "ppo", "--seeds", "0", "--json"])
    return json.loads(res.stdout)


def main() -> int:
    if DEV != "cpu" and not torch.cuda.is_available():
        print("gpu_check: no CUDA GPU visible to this torch "
              f"({torch.__version__}); run it on a machine with one and a CUDA build of torch.", file=sys.stderr)
        return 2
    out = Path(sys.argv[1] if len(sys.argv) > 1 else os.environ.get("OUT", "gpu_check"))
    out.mkdir(parents=True, exist_ok=True)
    checks = [("plant_step", plant_step), ("plant_amplitudes", plant_amplitudes)]
    checks += [(f"train_{a}", lambda a=a: train_algo(out, a)) for a in ("ppo", "mappo", "ippo", "sb3_ppo")]
    checks += [("bench_plant", bench_plant), ("bench_train", bench_train)]
    report = {"torch": torch.__version__, "device": DEV,
              "gpu": torch.cuda.get_device_name(0) if DEV != "cpu" else None, "checks": {}}
    for name, fn in checks:
        t0 = time.perf_counter()
        try:
            report["checks"][name] = {"ok": True, **fn()}
        except Exception as exc:       # report every check: one failure must not hide the others
            report["checks"][name] = {"ok": False, "error": f"{type(exc).__name__}: {exc}"[:4000],
                                      "where": traceback.format_exc()[-2000:]}
        report["checks"][name]["wall_s"] = round(time.perf_counter() - t0, 1)
        (out / "gpu_check.json").write_text(json.dumps(report, indent=2))
    report["ok"] = all(c["ok"] for c in report["checks"].values())
    (out / "gpu_check.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
