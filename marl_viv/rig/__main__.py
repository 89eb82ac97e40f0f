"""``python -m marl_viv.rig``: rig tools.

    python -m marl_viv.rig bench --rig emulator --seconds 60 --json
    python -m marl_viv.rig bench --rig myrig --seconds 60 --run-dir runs/rig-bench    # before the first training run
    python -m marl_viv.rig probe --rig twin_stiff --run-dir runs/probe-twin_stiff rig.time_scale=5
    python -m marl_viv.rig twin --seed 3 --out rigs/random3.yaml       # a random twin's rig file (= --rig random:3)

``bench`` connects (handshake, ARM), runs the 10 Hz loop with the safe action (PWM 0) for ``--seconds`` of physical
time, then probes the pure round trip with PING/PONG, DISARMs and prints the timing table of docs/rig.md /
 (wake lateness p50/p95/p99/max, period mean and sd, obs age, command round trip, PING RTT, device-side command
inter-arrival sd, deadline misses, overruns) and the link counters. With ``--run-dir`` the table, the step log and
run_summary.json stay there.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from marl_viv.cli import run_cli
from marl_viv.config import PlantCfg, load_rig_config, twin_plant, twin_yaml
from marl_viv.errors import ConfigError
from marl_viv.rig.plant import RigPlant
from marl_viv.rig.probe import duration_s, probe
from marl_viv.run_dir import atomic_write_text


def bench(rig_name: str, seconds: float, overrides: list[str], run_dir: str | None, pings: int = 50) -> dict:
    """Run the rig's 10 Hz loop with the motors off for ``seconds`` and measure its timing; returns the table."""
    import torch

    torch.set_num_threads(1)
    rig = load_rig_config(rig_name, overrides)
    run = Path(run_dir) if run_dir else Path(tempfile.mkdtemp(prefix="marl_viv_rig_bench_"))
    run.mkdir(parents=True, exist_ok=True)
    plant = RigPlant(rig, run=run, plant_cfg=twin_plant(PlantCfg(), rig))
    n = max(2, int(round(seconds / plant.control_dt)))
    zero = torch.zeros(1, 2)
    t0 = time.monotonic()
    try:
        plant.reset()
        for _ in range(n):
            plant.step(zero)
        wall = time.monotonic() - t0
        plant.link.disarm()
        rtts = [r for r in (plant.link.ping() for _ in range(pings)) if r is not None]
    finally:
        summary = plant.close()
    rtts.sort()
    t = summary["timing"]
    out = {"rig": rig_name, "port": rig.port, "time_scale": rig.time_scale, "seconds": seconds, "ticks": n,
           "wall_s": round(wall, 2), "lateness_ms": t["lateness_ms"], "period_ms": t["period_ms"],
           "obs_age_ms": t["obs_age_ms"], "cmd_rtt_ms": t["cmd_rtt_ms"],
           "ping_rtt_ms": {"n": len(rtts), "p50": rtts[len(rtts) // 2] * 1e3 if rtts else None,
                           "p99": rtts[min(len(rtts) - 1, int(0.99 * len(rtts)))] * 1e3 if rtts else None,
                           "max": rtts[-1] * 1e3 if rtts else None},
           "device_cmd_interarrival_sd_ms": t["device_cmd_interarrival_sd_ms"],
           "deadline_misses": t["deadline_misses"], "overruns": summary["overruns"], "aborts": summary["aborts"],
           "frames": summary["frames"], "steps_executed": summary["steps_executed"],
           "steps_logged": summary["steps_logged"], "steps_lost": summary["steps_lost"], "run_dir": str(run)}

    atomic_write_text(run / "bench.json", json.dumps(out, indent=2, default=float))
    return out


def table(r: dict) -> str:
    """The timing table as text."""
    lat, per, age, rtt, ping = r["lateness_ms"], r["period_ms"], r["obs_age_ms"], r["cmd_rtt_ms"], r["ping_rtt_ms"]
    f = lambda v: "n/a" if v is None else f"{v:.2f}"   # noqa: E731
    return "\n".join([
        f"rig {r['rig']} ({r['port']}), time scale {r['time_scale']}, {r['ticks']} ticks in {r['wall_s']} s; "
        f"times in ms of physical time",
        "| figure | p50 | p95 | p99 | max |", "|-|-|-|-|-|",
        f"| wake lateness | {f(lat['p50'])} | {f(lat['p95'])} | {f(lat['p99'])} | {f(lat['max'])} |",
        f"| obs age at tick | {f(age['p50'])} | {f(age['p95'])} | {f(age['p99'])} | {f(age['max'])} |",
        f"| CMD -> confirming TLM | {f(rtt['p50'])} | {f(rtt['p95'])} | {f(rtt['p99'])} | {f(rtt['max'])} |",
        f"| PING -> PONG ({ping['n']}) | {f(ping['p50'])} | | {f(ping['p99'])} | {f(ping['max'])} |",
        f"period mean {per['mean']:.3f} ms, sd {per['sd']:.2f} ms (min {per['min']:.1f}, max {per['max']:.1f}); "
        f"device-side command inter-arrival sd {r['device_cmd_interarrival_sd_ms']:.2f} ms; deadline misses "
        f"(> 10 ms late) {r['deadline_misses']}; overruns {r['overruns']}; aborts {r['aborts'] or 0}; steps "
        f"executed {r['steps_executed']}, logged {r['steps_logged']}, lost {r['steps_lost']}"])


def main(argv=None) -> int:
    """``python -m marl_viv.rig``: the rig's subcommands; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m marl_viv.rig", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("bench", help="the timing table of the 10 Hz loop on a rig or the emulator")
    b.add_argument("--rig", default="emulator", help="a rig of rigs/ (NAME or YAML path)")
    b.add_argument("--seconds", type=float, default=60.0, help="physical seconds of the loop")
    b.add_argument("--run-dir", default=None, help="keep the table, step log and run_summary.json here")
    b.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    b.add_argument("overrides", nargs="*", help="rig KEY=VALUE overrides (e.g. time_scale=5)")

    p = sub.add_parser("probe", help=f"the identification protocol: an uncontrolled segment, steps, sines and "
                                     f"constant rotation each way on each motor, a still-water free decay (about "
                                     f"{duration_s() / 60:.1f} min of channel time with the defaults; physical time, "
                                     f"divided by rig.time_scale)")
    p.add_argument("--rig", default="emulator", help="a rig of rigs/ (NAME or YAML path), e.g. a twin")
    p.add_argument("--run-dir", required=True, help="where the step logs and probe.json go (a new directory)")
    p.add_argument("--segment-s", type=float, default=10.0, help="seconds per step or sine segment (the "
                                                                 "uncontrolled one lasts three, each constant "
                                                                 "rotation two); default 10")
    p.add_argument("--decay-s", type=float, default=60.0, help="seconds of the still-water free decay at the end "
                   "(the pump stopped: the emulator's own, a physical rig's by the operator, asked at the terminal); "
                   "0 leaves it out; default 60")
    p.add_argument("--json", action="store_true", help="print probe.json")
    p.add_argument("overrides", nargs="*", help="rig KEY=VALUE overrides (e.g. time_scale=5)")
    t = sub.add_parser("twin", help="write the rig file of a random twin (the emulator with a plant drawn from "
                                    "marl_viv.config.TWIN_PRIORS by a seed; --rig random:SEED is the same rig)")
    t.add_argument("--seed", type=int, required=True, help="the twin's seed (>= 0)")
    t.add_argument("--out", default=None, help="the rig YAML to write (default: print it)")
    args = ap.parse_args(argv)
    if args.cmd == "twin":
        if args.seed < 0:
            raise ConfigError(f"--seed {args.seed}: a random twin's seed is a whole number >= 0.")
        text = twin_yaml(args.seed)
        if args.out is None:
            print(text, end="")
        else:
            atomic_write_text(Path(args.out), text)
            load_rig_config(args.out)                 # the file loads as the rig it names
            print(f"wrote {args.out}: random twin {args.seed}")
        return 0
    rig_o = [o.removeprefix("rig.") for o in args.overrides]
    if args.cmd == "probe":
        res = probe(args.rig, rig_o, args.run_dir, args.segment_s, args.decay_s)
        n_abort = sum(len(s["aborts"]) for s in res["segments"])
        print(json.dumps(res) if args.json else
              f"probe of {args.rig}: {len(res['segments'])} segments, {sum(s['steps'] for s in res['segments'])} "
              f"steps, {n_abort} aborts, {res['steps_lost']} steps lost; {Path(args.run_dir) / 'probe.json'}")
        return 130 if res["interrupted"] else 0
    res = bench(args.rig, args.seconds, rig_o, args.run_dir)
    print(json.dumps(res, default=float) if args.json else table(res))
    return 0


if __name__ == "__main__":
    run_cli(main)
