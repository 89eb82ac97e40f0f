"""``python -m marl_viv.bench``: speed and learning figures, each against a baseline measured in the same run.

- ``plant``: env-steps per second of the batched surrogate against single-env plants stepped one after another;
- ``train``: wall time to a deployment with Delta >= 0.9 on both cylinders, batched ``ppo`` (with
  :data:`FAST_PPO`) against the paper's ``sb3_ppo`` protocol, per seed, and their ratio;
- ``underactuated``: the main job and the inline recipe per seed against the best classical law
  (:mod:`marl_viv.experiments.bench_underactuated`);
- ``transfer``: rig episodes to the target on emulated rigs (:mod:`marl_viv.experiments.bench_transfer`);
- ``robustness``: a run's policy on departed plants and over the set R (:mod:`marl_viv.experiments.bench_robustness`);
- ``identify``: probe and fit N random twins (:mod:`marl_viv.experiments.bench_identify`);
- ``report``: regenerate the pages of benchmarks/results from their JSON (:mod:`marl_viv.experiments.bench_report`).

Every result records its command and the machine it ran on.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from marl_viv.cli import cpu_threads
from marl_viv.config import ALGO_PRESETS, PlantCfg, load_config
from marl_viv.envs.rollout import deploy, policy_for_core
from marl_viv.errors import ConfigError
from marl_viv.experiments import bench_identify as bi
from marl_viv.experiments import bench_report
from marl_viv.experiments import bench_robustness as br
from marl_viv.experiments import bench_transfer as bt
from marl_viv.experiments import bench_underactuated as bu
from marl_viv.plant import SurrogatePlant, aot, simd
from marl_viv.training.jobs import load_rig
from marl_viv.training.runner import Plan, drive, make_trainer

# ppo settings for time to target, from sweeps (benchmarks/results/ppo_sweep: envs 64-512, rollouts
# 8-32 steps, lr 2e-3 to 1e-2, init std 0.5-2, gamma 0.9-0.99, hidden 32/64, tanh/elu/relu, epochs 2-5,
# mini-batches 1-4, clip, the adaptive lr; chosen on seeds 0-9, checked on seeds 10-19): 128 envs x 32 steps,
# 5 epochs of one full-batch step, init std 1.5, gamma 0.95 reached Delta >= 0.9 in 4-15 iterations (median 7)
# in all 20 seeds.
FAST_PPO = ("env.num_envs=128", "train.num_steps_per_env=32", "train.learning_rate=3e-3", "train.init_std=1.5",
            "train.gamma=0.95", "train.mini_batches=1")


def _rate(step, n_envs: int, min_seconds: float, min_steps: int = 3) -> float:
    """Env-steps per second of ``step()`` (which advances ``n_envs`` env-steps), timed for >= min_seconds."""
    count, t0 = 0, time.perf_counter()
    while True:
        step()
        count += 1
        elapsed = time.perf_counter() - t0
        if count >= min_steps and elapsed >= min_seconds:
            return count * n_envs / elapsed


def bench_plant(num_envs: list[int], seconds: float = 2.0, device: str = "cpu", compile_: bool = True,
                kernel: str = "auto", baseline_plants: int = 32) -> list[dict]:
    """Measure batched vs serial single-env stepping. Returns one dict per batch size."""
    cfg = PlantCfg(compile=compile_, kernel=kernel)
    results = []
    # baseline: single-env plants stepped one after another (its rate does not depend on how many there are,
    # so a bounded number of them is timed)
    singles = [SurrogatePlant(cfg, num_envs=1, device=device, seed=i) for i in range(baseline_plants)]
    for p in singles:
        p.reset(mode="initial")
    zero1 = torch.zeros(1, 2, device=device)
    t0 = time.perf_counter()
    singles[0].step(zero1)
    first_single = time.perf_counter() - t0

    def serial():
        for p in singles:
            p.step(zero1)

    base_rate = _rate(serial, len(singles), seconds)
    for n in num_envs:
        plant = SurrogatePlant(cfg, num_envs=n, device=device)
        plant.reset(mode="initial")
        zeros = torch.zeros(n, 2, device=device)
        t0 = time.perf_counter()
        plant.step(zeros)
        first = time.perf_counter() - t0
        rate = _rate(lambda: plant.step(zeros), n, seconds)
        results.append({"num_envs": n, "env_steps_per_s": round(rate, 1), "baseline_env_steps_per_s":
                        round(base_rate, 1), "ratio": round(rate / base_rate, 2), "first_call_s": round(first, 2),
                        "baseline_first_call_s": round(first_single, 2)})
    return results


def time_to_target(algo: str, target: float = 0.9, eval_every: int = 5, budget: int | None = None,
                   config: str = "fully_actuated", overrides=(), seed: int = 0, device: str = "cpu") -> dict:
    """Train ``algo`` until a deterministic deployment reaches Delta >= target on both cylinders.

    ppo: evaluated every ``eval_every`` iterations (budget: iterations, default 300). sb3_ppo: the paper's protocol,
    evaluated every ``eval_every`` episodes (budget: episodes, default the paper's 200). Evaluation time is
    measured separately and not counted in ``wall_s``.
    """
    cfg = load_config(files=[config], overrides=[f"train.algo={algo}", f"seed={seed}", f"train.device={device}",
                                                 f"env.device={device}", *overrides], base=ALGO_PRESETS[algo])
    res = {"algo": algo, "reached": False, "num_envs": cfg.env.num_envs}
    evals = {"s": 0.0, "last": None}

    def check(trainer) -> bool:
        t0 = time.perf_counter()
        out = deploy(cfg, policy_for_core(cfg, trainer), cfg.train.eval_steps)
        evals["s"] += time.perf_counter() - t0
        evals["last"] = out
        return out["delta_u"] >= target and out["delta_d"] >= target

    t_build = time.perf_counter()
    tr = make_trainer(cfg)
    res["setup_s"] = round(time.perf_counter() - t_build, 1)   # env, reset bank, compilation: not training
    t_start = time.perf_counter()
    plan = Plan(budget or (cfg.train.episodes if tr.unit == "episode" else 300),
                check=lambda t: t.count % eval_every == 0 and check(t))
    res["reached"] = drive(tr, plan, progress="none") and plan.reason == "target reached"
    if tr.unit == "it":
        res["iterations"] = tr.iteration
    wall = time.perf_counter() - t_start - evals["s"]
    last = evals["last"] or {}
    res.update({"seed": seed, "wall_s": round(wall, 3), "env_steps": int(tr.env_steps), "episodes": int(tr.episodes),
                "eval_s": round(evals["s"], 2), "delta_u": last.get("delta_u"), "delta_d": last.get("delta_d"),
                "dominant_freq_hz": last.get("dominant_freq_hz"), "phase_deg": last.get("phase_deg")})
    return res


def summarise(results: list[dict], seeds: list[int]) -> dict:
    """Per-seed speedups (sb3_ppo wall / ppo wall, its whole wall time where it missed the target), their median
    and minimum, and per algorithm the median wall time and how many seeds reached the target."""
    out: dict = {"summary": {}}
    for algo in dict.fromkeys(r["algo"] for r in results):
        rs = [r for r in results if r["algo"] == algo]
        out["summary"][algo] = {"median_wall_s": round(statistics.median(r["wall_s"] for r in rs), 3),
                                "reached": sum(r["reached"] for r in rs), "runs": len(rs)}
    by = {(r["algo"], r["seed"]): r for r in results}
    ratios = [by["sb3_ppo", s]["wall_s"] / max(by["ppo", s]["wall_s"], 1e-9) for s in seeds
              if ("ppo", s) in by and ("sb3_ppo", s) in by]
    if ratios:
        out["speedup_by_seed"] = [round(x, 2) for x in ratios]
        out["speedup"] = round(statistics.median(ratios), 2)
        out["speedup_min"] = round(min(ratios), 2)
    return out


def parse_seeds(text: str) -> list[int]:
    """Distinct seeds >= 0 from '0,1,2'; a ConfigError otherwise."""
    try:
        seeds = [int(v) for v in text.split(",") if v.strip()]
        assert seeds and min(seeds) >= 0 and len(set(seeds)) == len(seeds)
    except (ValueError, AssertionError):
        raise ConfigError(f"--seeds {text!r} must be a comma-separated list of distinct integers >= 0 "
                          f"(for example 0,1,2; one seed: --seeds 0).") from None
    return seeds


def main_underactuated(args) -> int:
    """``bench underactuated``: see marl_viv.experiments.bench_underactuated."""
    cases, seeds = bu.parse_cases(args.cases), parse_seeds(args.seeds)
    if args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs}: give at least 1 (trainings at the same time).")
    if not 0 < args.ratio <= 2:
        raise ConfigError(f"--ratio {args.ratio}: give a fraction of the baseline's score in (0, 2], e.g. 0.95.")
    cpu_threads()
    out = _out_dir(args, "underactuated")
    res = bu.run(cases, seeds, out, args.jobs, args.ratio, args.budget, args.train_overrides,
                 log=(lambda *a: None) if args.json else print)
    return _report(res, out, args.json,
                   "passed, nominal and robust (seeds): " + ", ".join(f"{c} {n}/{len(seeds)}" for c, n in
                                                                    res["passed"].items())
                   + "; nominal only: " + ", ".join(f"{c} {n}/{len(seeds)}" for c, n in
                                                     res["passed_nominal"].items()))


def _out_dir(args, name: str) -> Path:
    """--out, or runs/bench-NAME-<time>."""
    return Path(args.out) if args.out else Path("runs") / f"bench-{name}-{time.strftime('%Y%m%d-%H%M%S')}"


def _report(res: dict, out: Path, as_json: bool, text: str) -> int:
    """Write OUT/bench.json (with the command and the machine); print the JSON (--json) or ``text``."""
    res["out"] = str(out)
    res["command"], res["machine"] = bench_report.command(ARGV), bench_report.machine()
    (out / "bench.json").write_text(json.dumps(res, indent=2))
    print(json.dumps(res) if as_json else text)
    return 0


def transfer_rigs(text: str, key: str = "--rig") -> list[str]:
    """The rigs of ``--rig A,B``: each a file of rigs/ that runs the device emulator (its truth is known)."""
    rigs = [r.strip() for r in text.split(",") if r.strip()]
    if not rigs:
        raise ConfigError(f"{key} '': name at least one emulator rig of rigs/, e.g. twin_stiff.")
    for r in rigs:
        if load_rig(r, [], key).port != "emulator":
            raise ConfigError(f"{key} {r!r} is a physical port: the benches run emulated rigs only (hours of "
                              f"channel time otherwise, and no true parameters to compare the fit with). Name a "
                              f"twin, or train on the rig with --curriculum sim_to_real --rig {r}.")
    return rigs


def main_identify(args) -> int:
    """``bench identify``: see marl_viv.experiments.bench_identify."""
    if args.seeds is None and not args.rigs and not 1 <= args.twins <= 1000:
        raise ConfigError(f"--twins {args.twins}: give 1 to 1000 random twins (seeds 0 to N-1).")
    # the twins: --seeds (or seeds 0 to --twins - 1 when neither --seeds nor --rigs is given) and --rigs
    seeds = parse_seeds(args.seeds) if args.seeds is not None else [] if args.rigs else list(range(args.twins))
    seeds += transfer_rigs(args.rigs, "--rigs") if args.rigs else []
    for key, v, lo, hi in (("--time-scale", args.time_scale, 1.0, 20.0), ("--segment-s", args.segment_s, 1.0, 60.0),
                           ("--generations", args.generations, 1, 10000), ("--popsize", args.popsize, 4, 1000)):
        if not lo <= v <= hi:
            raise ConfigError(f"{key} {v}: give a value from {lo} to {hi}.")
    if args.decay_s != 0 and args.decay_s < 20:
        raise ConfigError(f"--decay-s {args.decay_s:g}: 0 (no still-water decay) or at least 20 s.")
    cpu_threads()
    settings = {"time_scale": args.time_scale, "segment_s": args.segment_s, "decay_s": args.decay_s,
                "generations": args.generations, "popsize": args.popsize}
    earlier = bi.read_resumes([Path(p.strip()) for p in args.resume.split(",") if p.strip()], settings) \
        if args.resume else []
    out = _out_dir(args, "identify")
    res = bi.run(seeds, out, args.time_scale, args.segment_s, args.decay_s, args.generations, args.popsize,
                 log=(lambda *a: None) if args.json else print, earlier=earlier, machine=bench_report.machine(),
                 command=bench_report.command(ARGV), rejudge=args.rejudge)
    return _report(res, out, args.json, json.dumps(res["summary"], indent=1))


def main_transfer(args) -> int:
    """``bench transfer``: see marl_viv.experiments.bench_transfer."""
    rigs, seeds = transfer_rigs(args.rig), parse_seeds(args.seeds)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in bt.VARIANTS]
    if bad or not variants:
        raise ConfigError(f"--variants {args.variants!r}: name one or more of {', '.join(bt.VARIANTS)}, comma-"
                          f"separated (e.g. --variants nominal,identified).")
    for key, v, lo, hi in (("--time-scale", args.time_scale, 1.0, 20.0), ("--target", args.target, 0.0, 1.0),
                           ("--episodes", args.episodes, 1, 1000), ("--scratch-episodes", args.scratch_episodes,
                                                                    1, 1000), ("--population", args.population, 1, 16),
                           ("--starts", args.starts, 1, 10)):
        if v is not None and not lo <= v <= hi:
            raise ConfigError(f"{key} {v}: give a value from {lo} to {hi}.")
    if args.truth_target and args.target is not None:
        raise ConfigError(f"--target {args.target:g} with --truth-target: give one target rule, a fixed target or each "
                          f"rig's from its true plant.")
    cpu_threads()
    out = _out_dir(args, "transfer")
    res = bt.run(rigs, seeds, out, args.time_scale, args.target, args.episodes, args.scratch_episodes,
                 log=(lambda *a: None) if args.json else print, task=args.task, variants=variants,
                 population=args.population, accept_poor_fit=args.accept_poor_fit,
                 fits_dir=[Path(d) for d in args.fits.split(",") if d] if args.fits else None,
                 truth=args.truth_target, starts=args.starts)
    return _report(res, out, args.json, json.dumps(res["summary"], indent=1))


def main_robustness(args) -> int:
    """``bench robustness``: see marl_viv.experiments.bench_robustness."""
    cpu_threads()
    out = _out_dir(args, "robustness")
    res = br.run(Path(args.run), args.values, log=(lambda *a: None) if args.json else print, law_file=args.law)
    out.mkdir(parents=True, exist_ok=True)
    w = res["worst"]
    return _report(res, out, args.json, f"worst departure: {w['param']} = {w['value']:g}, score {w['score']:.1f} "
                                        f"({w['score_change']:+.1f}); over R: worst {res['robust_worst']:.1f}, mean "
                                        f"{res['robust_mean']:.1f} (best law: {res['baseline_robust_worst']:.1f}, "
                                        f"{res['baseline_robust_mean']:.1f})")


def parser() -> argparse.ArgumentParser:
    """The command line of ``python -m marl_viv.bench`` (subcommands plant, train, underactuated, transfer,
    robustness, identify)."""
    ap = argparse.ArgumentParser(prog="python -m marl_viv.bench", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    pp = sub.add_parser("plant", help="batched surrogate vs serial single-env plants")
    pp.add_argument("--num-envs", default="1,64,1024,4096", help="comma-separated batch sizes")
    pp.add_argument("--seconds", type=float, default=2.0, help="timing window per measurement [s]")
    pp.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    pp.add_argument("--device", default="cpu")
    pp.add_argument("--eager", action="store_true", help="do not compile (eager torch)")
    pp.add_argument("--kernel", default="auto", choices=("auto", "simd", "package"),
                    help="plant.kernel: the AVX-512 kernel, the compiled graphs, or auto (default)")
    pp.add_argument("--json", action="store_true", help="print one JSON object")
    tp = sub.add_parser("train", help="time to Delta >= 0.9 on both cylinders: batched ppo vs the paper's sb3_ppo")
    tp.add_argument("--target", type=float, default=0.9)
    tp.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (each runs every algorithm); "
                    "speedup: the median of the per-seed ratios")
    tp.add_argument("--algos", default="ppo,sb3_ppo", help="comma-separated; the speedup needs ppo and sb3_ppo")
    tp.add_argument("--ppo-overrides", nargs="*", default=list(FAST_PPO), metavar="KEY=VALUE",
                    help="key=value overrides of ppo's preset (default: the tuned FAST_PPO; none: the plain preset)")
    tp.add_argument("--eval-every", default="1,1", help="evaluation interval: ppo iterations,sb3_ppo episodes")
    tp.add_argument("--threads", type=int, default=1)
    tp.add_argument("--device", default="cpu")
    tp.add_argument("--json", action="store_true")
    up = sub.add_parser("underactuated", help="the main job and the inline asymmetric case against the best "
                                              "classical law, per seed")
    up.add_argument("--seeds", default="0,1,2,3,4", help="comma-separated seeds")
    up.add_argument("--cases", default="main,inline", help="comma-separated: main (staggered_2stage), inline "
                    "(inline_asym), main_scratch (staggered_2stage_scratch), inline_scratch, main_robust "
                    "(staggered_robust), inline_robust")
    up.add_argument("--jobs", type=int, default=1, help="trainings run at the same time (one CPU thread each)")
    up.add_argument("--out", default=None, help="folder of the runs, logs and baselines (default "
                                                "runs/bench-underactuated-<time>)")
    up.add_argument("--ratio", type=float, default=0.95, help="pass: score >= ratio x the baseline's score")
    up.add_argument("--budget", choices=("full", "quick"), default="full", help="the baseline search's budget")
    up.add_argument("--train-overrides", nargs="*", default=[], metavar="KEY=VALUE",
                    help="extra key=value overrides for every training (default none: the shipped commands)")
    up.add_argument("--json", action="store_true")
    _transfer_parser(sub)
    _robustness_parser(sub)
    _identify_parser(sub)
    gp = sub.add_parser("report", help="regenerate benchmarks/results/TOPIC.md from the JSON in each topic folder")
    gp.add_argument("--results", default="benchmarks/results", help="the results folder (default benchmarks/results)")
    gp.add_argument("--check", action="store_true", help="change nothing; exit 1 when a page differs from its JSON")
    return ap


def _transfer_parser(sub) -> None:
    """``bench transfer``'s arguments."""
    xp = sub.add_parser("transfer", help="rig episodes to Delta >= 0.9 on emulated rigs (twins): from scratch, or "
                                         "pre-trained on the nominal, a randomised or the identified surrogate")
    xp.add_argument("--rig", default="twin_stiff,twin_slow_motor,twin_flow,twin_respring",
                    help="comma-separated emulator rigs of rigs/ (default: the four shipped twins)")
    xp.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    xp.add_argument("--time-scale", type=float, default=5.0, help="the emulator's time scale (default 5)")
    xp.add_argument("--task", choices=("fully_actuated", "underactuated"), default="fully_actuated",
                    help="fully_actuated (inline, both motors, 0.5 / 0.5) or underactuated (the main job's task: "
                         "staggered, upstream motor, 0.2 / 0.8, pre-trained by --curriculum staggered_2stage)")
    xp.add_argument("--target", type=float, default=None,
                    help="what ends the rig stage: Delta on both cylinders (fully_actuated, default 0.9), or the "
                         "score 0.2 Delta_u + 0.8 Delta_d (underactuated, default 0.889: 0.95 x the best "
                         "classical law)")
    xp.add_argument("--variants", default="scratch,nominal,randomised,identified",
                    help="comma-separated ways into the rig: scratch, nominal, randomised, identified (the default) "
                         "and identified_law (underactuated: cloning a robust law searched on the fit), tuned (the "
                         "nominal pre-training's last stage again on the identified surrogate), chosen "
                         "(underactuated: the better of nominal and identified_law by rig deployments of their own), "
                         "offline (a fresh policy cloned on the nominal policy's logged rig deployment)")
    xp.add_argument("--episodes", type=int, default=10, help="rig episodes allowed after pre-training")
    xp.add_argument("--scratch-episodes", type=int, default=30, help="rig episodes allowed from scratch")
    xp.add_argument("--population", type=int, default=None,
                    help="candidates of the pre-training's last stage, the best on its surrogate's validator going "
                         "on (surrogate time, no rig time; default 1; the underactuated task's keep_better stage "
                         "takes only 1)")
    xp.add_argument("--starts", type=int, default=3, help="deployments of each policy on the rig, from this many "
                    "developed starts of the emulator (evaluate --seed 12345, 12346, ...), their mean the row's "
                    "figure (default 3: one policy's deployments spread by several points)")
    xp.add_argument("--accept-poor-fit", action="store_true",
                    help="pre-train identified/tuned on a fit that identify marked poor (refused otherwise)")
    xp.add_argument("--truth-target", action="store_true", help="underactuated: each rig's target is 0.95 of the "
                    "best classical law's score on its true plant (baseline --budget full on the twin), not of the "
                    "nominal plant's (a twin can lie where no law reaches the nominal target)")
    xp.add_argument("--fits", default=None, help="bench identify --out folders, comma-separated: the fitted "
                    "variants take each rig's fit from the first that has it instead of probing and fitting again")
    xp.add_argument("--out", default=None, help="folder of the runs (default runs/bench-transfer-<time>)")
    xp.add_argument("--json", action="store_true")


def _identify_parser(sub) -> None:
    """The ``identify`` subcommand's arguments."""
    ip = sub.add_parser("identify", help="probe and fit N random twins (--rig random:SEED): each parameter's "
                                         "error, the responses and identify's verdict")
    ip.add_argument("--twins", type=int, default=20, help="random twins, seeds 0 to N-1 (default 20)")
    ip.add_argument("--seeds", default=None, help="which twins instead, comma-separated (e.g. 5,6,7): a chunk of "
                                                  "a long bench, joined to earlier chunks with --resume")
    ip.add_argument("--rigs", default=None, help="emulator rigs of rigs/ (the shipped twins), comma-separated: "
                    "probed and fitted instead of the random twins (as well as them with --seeds)")
    ip.add_argument("--resume", default=None, help="earlier bench identify JSONs with the same settings, comma-"
                    "separated: their twins are kept (not probed again) and the new ones added; the JSON written "
                    "holds them all")
    ip.add_argument("--time-scale", type=float, default=5.0, help="the emulator's time scale (default 5)")
    ip.add_argument("--segment-s", type=float, default=10.0, help="the probe's segment length (default 10 s)")
    ip.add_argument("--decay-s", type=float, default=60.0, help="the probe's still-water decay (default 60 s)")
    ip.add_argument("--generations", type=int, default=120, help="identify's CMA-ES generations (default 120)")
    ip.add_argument("--popsize", type=int, default=32, help="identify's candidates per generation (default 32)")
    ip.add_argument("--out", default=None, help="folder of the probes and fits (default runs/bench-identify-<time>)")
    ip.add_argument("--rejudge", action="store_true", help="judge the fits on disk in --out again from their CMA-ES "
                    "best (identify --from-fit: today's judgement, no search) instead of reusing their reports")
    ip.add_argument("--json", action="store_true")


def _robustness_parser(sub) -> None:
    """The ``robustness`` subcommand's arguments."""
    rp = sub.add_parser("robustness", help="a run's policy on surrogates that depart from its plant, one parameter "
                                           "at a time: where it stops working")
    rp.add_argument("run", help="a run directory of python -m marl_viv.train")
    rp.add_argument("--values", nargs="*", default=[], metavar="plant.KEY=V1,V2",
                    help="absolute values to deploy on instead of the default departures (e.g. "
                         "plant.fn_up_hz=1.28,1.42)")
    rp.add_argument("--law", default=None, metavar="FILE",
                    help="the best classical law to score over R beside the policy: a JSON of python -m "
                         "marl_viv.baseline --json (its 'best'); default: searched (quick budget)")
    rp.add_argument("--out", default=None, help="folder of bench.json (default runs/bench-robustness-<time>)")
    rp.add_argument("--json", action="store_true")


ARGV: list[str] | None = None      # this process's bench arguments (None: sys.argv), recorded with each result


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark the command line names; returns the exit code."""
    global ARGV
    ARGV = argv
    args = parser().parse_args(argv)
    if args.what == "report":
        return bench_report.main(args.results, args.check)
    if args.what == "underactuated":
        return main_underactuated(args)
    if args.what == "transfer":
        return main_transfer(args)
    if args.what == "robustness":
        return main_robustness(args)
    if args.what == "identify":
        return main_identify(args)
    cpu_threads(args.device, args.threads, key="--device")
    return main_train(args) if args.what == "train" else main_plant(args)


def main_train(args) -> int:
    """``bench train``: time to the target, batched ppo against the paper's sb3_ppo, per seed."""
    algos = [a for a in args.algos.split(",") if a]
    bad = [a for a in algos if a not in ("ppo", "sb3_ppo", "mappo", "ippo")]
    if bad:
        raise ConfigError(f"--algos {args.algos!r}: unknown {bad}; choose from ppo, sb3_ppo, mappo, ippo "
                          f"(the speedup needs ppo and sb3_ppo).")
    try:
        every = [int(v) for v in args.eval_every.split(",")]
        assert len(every) == 2 and min(every) >= 1
    except (ValueError, AssertionError):
        raise ConfigError(f"--eval-every {args.eval_every!r} must be two integers >= 1, 'ppo,sb3_ppo' (for "
                          f"example 2,5: every 2nd ppo iteration and every 5th sb3_ppo episode).") from None
    seeds = parse_seeds(args.seeds)
    ppo_ov = list(args.ppo_overrides)
    results = [time_to_target(a, args.target, eval_every=every[a == "sb3_ppo"], seed=seed, device=args.device,
                              overrides=ppo_ov if a != "sb3_ppo" else ()) for seed in seeds for a in algos]
    out = {"results": results, "target": args.target, "seeds": seeds, "threads": torch.get_num_threads(),
           "device": args.device, "ppo_overrides": ppo_ov,
           "eval_every": {"ppo": every[0], "sb3_ppo": every[1]},
           "command": bench_report.command(ARGV), "machine": bench_report.machine()}
    out.update(summarise(results, seeds))
    if args.json:
        print(json.dumps(out))
    else:
        for r in results:
            print(f"seed {r['seed']:3d} {r['algo']:8s} reached={r['reached']} wall {r['wall_s']:8.2f} s  "
                  f"env-steps {r['env_steps']:9d}  episodes {r['episodes']:6d}  Delta_u {r['delta_u']:.3f}  "
                  f"Delta_d {r['delta_d']:.3f}")
        if "speedup" in out:
            print(f"speedup (sb3_ppo wall / ppo wall) by seed: {out['speedup_by_seed']}; median "
                  f"{out['speedup']}, min {out['speedup_min']}")
    return 0


def main_plant(args) -> int:
    """``bench plant``: the batched surrogate's env-steps per second against serial single-env plants."""
    try:
        sizes = [int(v) for v in args.num_envs.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--num-envs {args.num_envs!r} is not a comma-separated list of integers "
                          f"(for example 1,64,1024,4096).") from None
    if not sizes or min(sizes) < 1:
        raise ConfigError(f"--num-envs {args.num_envs!r} must list batch sizes >= 1.")

    res = bench_plant(sizes, args.seconds, args.device, not args.eager, args.kernel)
    packages = [{"key": k, "seconds": round(s, 3), "how": how} for k, s, how in aot.EVENTS]
    kernels = [{"key": k, "seconds": round(s, 3)} for k, s in simd.EVENTS]
    out = {"results": res, "kernel": "eager" if args.eager else ("simd" if kernels else "package"),
           "simd_kernel_start": kernels, "aot_packages": packages, "threads": torch.get_num_threads(),
           "device": args.device, "compiled": not args.eager, "torch": torch.__version__,
           "command": bench_report.command(ARGV), "machine": bench_report.machine()}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{'num_envs':>9} {'env-steps/s':>13} {'baseline':>10} {'ratio':>8} {'first call [s]':>15}")
        for r in res:
            print(f"{r['num_envs']:9d} {r['env_steps_per_s']:13.0f} {r['baseline_env_steps_per_s']:10.0f} "
                  f"{r['ratio']:8.1f} {r['first_call_s']:15.2f}")
        print(f"plant kernel: {out['kernel']}")
        for e in out["aot_packages"]:
            print(f"compiled graph {e['key']}: {e['how']} in {e['seconds']:.3f} s")
        for e in out["simd_kernel_start"]:
            print(f"AVX-512 kernel {e['key']}: built or loaded in {e['seconds']:.3f} s")
    return 0
