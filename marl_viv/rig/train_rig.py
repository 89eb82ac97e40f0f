"""Training on a rig (``python -m marl_viv.train --rig NAME``): the trainers of marl_viv.algo over a RigPlant.

What differs from the surrogate: one env; the plant never resets; every PPO update runs inside
:meth:`RigPlant.hold` (the rig keeps its 10 Hz loop with the safe action, those ticks are logged as ``hold`` and
never trained on); a crash-safe checkpoint follows every update, written while the hold still runs; Ctrl-C or
SIGTERM ends the episode at the next tick and DISARMs (a second signal skips everything but the shutdown);
``--resume`` after a SIGKILL keeps every logged step and marks what came after the last checkpoint as orphaned.

Exit codes: 0 done; 130 / 143 after SIGINT / SIGTERM; 75 the link did not come back (RigLost); 74 the step log
could not be written (DiskError).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from marl_viv.config import PlantCfg
from marl_viv.errors import DiskError, RigLost
from marl_viv.rig.plant import RigPlant
from marl_viv.rig.session import RunLock, orphaned_steps, prepare_resume, write_checkpoint
from marl_viv.runner import Plan, Runner, hyperparameter_text, make_trainer


def effective_plant_cfg(cfg, rig=None) -> PlantCfg:
    """The surrogate config the emulator must run: cfg.plant with the offset of env.arrangement (as the core), and
    a twin's ``plant:`` overrides from the rig file when ``rig`` has them."""
    from marl_viv.config import twin_plant
    from marl_viv.envs.core import ARRANGEMENT_OFFSET

    env = cfg.env
    offset = cfg.plant.offset_over_d if env.arrangement == "custom" else ARRANGEMENT_OFFSET[env.arrangement]
    plant = dataclasses.replace(cfg.plant, offset_over_d=offset)
    return plant if rig is None else twin_plant(plant, rig)


def train_rig(cfg, rig_cfg, run: Path, resume: bool, stop) -> tuple[dict, int]:
    """Train ``cfg.train.algo`` on the rig. Returns (summary, exit code)."""
    from marl_viv.envs.core import TandemCore

    lock = RunLock(run)
    ck, orphans = prepare_resume(run) if resume else (None, [])
    plant = RigPlant(rig_cfg, run=run, plant_cfg=effective_plant_cfg(cfg, rig_cfg), seed=cfg.seed,
                     episode_steps=cfg.env.episode_steps)
    plant.counters["resumes"] = int(resume)
    stop.on_signal = plant.request_stop
    code, error = 0, None
    t0 = time.time()
    tr = None
    try:
        tr = make_trainer(cfg, run, core=TandemCore(cfg, plant=plant))
        _train(tr, cfg, run, plant, ck, stop)
    except RigLost as err:
        code, error = err.exit_code, str(err)
    except DiskError as err:
        code, error = err.exit_code, str(err)
    except KeyboardInterrupt:           # the second signal: shut down now, no checkpoint
        code = 128 + (stop.signum or 2)
    finally:
        interrupted = stop.signum is not None
        rig_summary = plant.close(interrupted=interrupted)
        if tr is not None and hasattr(tr, "close"):
            tr.close()
        w = _WRITERS.pop(str(run), None)
        if w is not None:
            w.close()
        lock.release()
    if code == 0 and stop.signum is not None:
        code = 128 + stop.signum
    rig_summary["steps_orphaned"] = orphaned_steps(run)
    rig_summary["orphaned_episodes_at_resume"] = orphans
    from marl_viv.run_dir import atomic_write_text

    atomic_write_text(run / "run_summary.json", json.dumps(rig_summary, indent=2, default=float))
    summary = {"rig": rig_cfg.port, "wall_s": round(time.time() - t0, 2), "exit_code": code,
               "rig_summary": "run_summary.json"}
    if tr is not None:
        summary.update({"episodes": tr.episodes, "env_steps": tr.env_steps, "updates": _updates(tr),
                        "last_log": tr.last_log})
    if error:
        summary["error"] = error
        print(f"error: {error}", flush=True)
    return summary, code


def _updates(tr) -> int:
    return int(tr.iteration)


def _checkpoint(tr, run, plant, suffix):
    try:
        write_checkpoint(tr.save, run, _updates(tr), tr.episodes, plant.episode_index, suffix)
        plant.counters["checkpoints_written"] += 1
    except OSError:
        plant.counters["checkpoints_failed"] += 1
        raise
    _board(run, plant, _updates(tr))


_WRITERS: dict = {}


def _board(run, plant, update: int) -> None:
    """TensorBoard Rig/* after each update (the counters of docs/rig.md and the recent timing)."""
    from torch.utils.tensorboard import SummaryWriter

    from marl_viv.rig.timing import timing_table

    w = _WRITERS.get(str(run))
    if w is None:
        w = _WRITERS[str(run)] = SummaryWriter(str(Path(run) / "rig"))
    c = plant.counters
    lc, dc = plant.link.counters, plant.link.decoder.counters
    recent = {k: v[-300:] for k, v in plant.timing.items()}
    t = timing_table(recent)
    scalars = {"aborts": sum(c["aborts"].values()), "host_watchdog_stops": c["host_watchdog_stops"],
               "device_watchdog_trips": c["device_watchdog_trips"], "reconnects": c["reconnects"],
               "soft_limit_stops": c["soft_limit_stops"], "hard_limit_stops": c["hard_limit_stops"],
               "invalid_samples": c["invalid_samples"], "overruns": c["overruns"], "steps_held": c["steps_held"],
               "steps_executed": c["steps_executed"], "tlm_lost": lc.tlm_lost, "rx_rejected": dc.rejected(),
               "nacks": lc.nacks, "lateness_p99_ms": t["lateness_ms"]["p99"], "obs_age_p99_ms": t["obs_age_ms"]["p99"],
               "period_sd_ms": t["period_ms"]["sd"]}
    for k, v in scalars.items():
        if v == v:   # not NaN
            w.add_scalar(f"Rig/{k}", v, update)
    w.flush()


def _train(tr, cfg, run, plant, ck, stop) -> None:
    """The Runner's loop over the rig: a crash-safe checkpoint after every update, inside the hold."""
    if ck is not None:
        tr.restore_counters(tr.load(ck["path"]))
        tr.episodes = int(ck["episodes"])        # the manifest's count (a rig checkpoint is named by update)
    else:
        tr.add_text("hyperparameters", hyperparameter_text(cfg))
    tr.after_update = lambda t: _checkpoint(t, run, plant, t.suffix)
    total = cfg.train.episodes if tr.unit == "episode" else cfg.train.iterations
    Runner(tr, run, stop, save_interval=None, progress="echo").train(Plan(total))


__all__ = ["train_rig", "effective_plant_cfg"]
