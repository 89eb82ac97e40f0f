"""``python -m marl_viv.bench transfer --rig NAME``: what pre-training on a model saves in rig episodes.

On emulated rigs (twins, ``random:SEED``) and per seed, ways into the same rig stage (one env, a PPO update per
256-step episode), which ends at the first training episode at ``--target`` or after ``--episodes``: ``scratch``,
``nominal``, ``randomised``, ``identified`` (pre-trained on the surrogate identified from a probe, flow speed held),
``identified_law`` (underactuated: that, cloning a robust law searched on the fit), ``tuned`` (the nominal
pre-training's last stage again on the fit), ``chosen`` (underactuated: the better of the nominal and identified_law
policies by rig deployments of their own, :func:`choose`) and ``offline`` (a fresh policy cloned on a Minari dataset
of the nominal policy's zero-shot rig deployment). ``--task underactuated`` pre-trains by ``--curriculum
staggered_2stage``; the rig stage takes the pre-training's spaces (``curriculum.SPACE_KEYS``: clock, plant-aware
critic). A warm-started rig stage caps its exploration at std 0.1 (underactuated: learning rate 1e-4, the main job's)
and keeps the better of its start and its fine-tuned policy (``kept``); each pre-trained policy is deployed zero-shot
and after it. A fitted variant refuses a fit marked poor unless ``--accept-poor-fit``; ``--fits A,B`` takes the rigs'
fits from bench identify folders. A finished run in ``--out`` is reused.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from marl_viv.cli import run_module
from marl_viv.config import PlantCfg, load_config, load_rig_config
from marl_viv.deploy.export import load_policy
from marl_viv.errors import ConfigError
from marl_viv.run_dir import latest_checkpoint, read_json
from marl_viv.training import curriculum

VARIANTS = ("scratch", "nominal", "randomised", "identified", "identified_law", "tuned", "chosen", "offline")
FITTED = ("identified", "identified_law", "tuned", "chosen")      # the variants that pre-train on the rig's fit
LAWS = ("identified_law", "chosen")       # the variants that clone a law searched on the fit (underactuated)
LAW_BUDGET = "quick"      # identified_law's search of the robust law on the fit (python -m marl_viv.baseline)
DEFAULT_VARIANTS = ("scratch", "nominal", "randomised", "identified")
ACCEPT: list = []       # ["--accept-poor-fit"] when run() was told to pre-train on fits marked poor
FINE_TUNE_STD = 0.1     # a pre-trained policy is refined on the rig, not explored again (train.std_cap_end)
PRETRAIN = {"reward.w_u": 0.5, "reward.w_d": 0.5}
# --task: the rig stage's base config, its overrides (the pre-training's reward and exploration), the advance
# metric and its default target, and the pre-training (None: the one-stage run of _curriculum; a curriculum name:
# that curriculum as shipped). The underactuated target is 0.95 x the best classical law's score on the nominal
# surrogate (93.6, python -m marl_viv.baseline --config staggered_2stage), the underactuated benchmark's pass mark.
# "fine_tune": what a warm-started rig stage adds; "population": the candidates of the pre-training's last stage
# (the best by the surrogate's validator goes on; see the module docstring): one for the main job, whose last stage
# is judged by keep_better, which a population cannot be.
TASKS = {
    "fully_actuated": {"base": "fully_actuated", "overrides": PRETRAIN, "metric": "delta_min", "target": 0.9,
                       "pretrain": None, "fine_tune": {}, "population": 1},
    "underactuated": {"base": "underactuated_staggered",
                      "overrides": {"reward.w_u": 0.2, "reward.w_d": 0.8, "reward.w_rate": 0.05,
                                    "train.noise_tau_s": 1.0, "train.squash_mean": True},
                      "metric": "score", "target": 0.889, "pretrain": "staggered_2stage",
                      "fine_tune": {"train.learning_rate": 1e-4, "train.lr_schedule": "fixed"}, "population": 1},
}


def _cmd(args: list[str], log: Path) -> float:
    """Run ``python -m ARGS`` (cli.run_module: one thread, output to ``log``, an error on failure); its wall [s]."""
    return run_module(args, log)[1]


def _curriculum(path: Path, rig: str | None, reset: str, target: float, episodes: int, fine_tune: bool,
                task: str = "fully_actuated", space: dict | None = None) -> Path:
    """A one-stage curriculum file: the fully actuated pre-training on the surrogate (rig None) or the rig stage of
    ``task`` (``fine_tune``: warm-started, its exploration capped at FINE_TUNE_STD; ``space``: the pre-training's
    space keys where they differ from the shipped pre-training's, e.g. the clock of a law searched on a fit)."""
    spec = TASKS[task]
    if rig is None:
        stage = {"name": "pretrain", "overrides": {**PRETRAIN, "env.reset_plant": reset},
                 "advance": {"metric": "delta_downstream", "threshold": 0.9, "patience": 5, "max_episodes": 100}}
    else:
        cap = ({"train.init_std": FINE_TUNE_STD, "train.std_cap_end": FINE_TUNE_STD, **spec["fine_tune"]}
               if fine_tune else {})
        stage = {"name": "rig", "rig": rig, "overrides": {**spec["overrides"], **_space_overrides(task),
                                                         **(space or {}), "train.num_steps_per_env": 256, **cap},
                 "advance": {"metric": spec["metric"], "threshold": target, "patience": 1, "max_episodes": episodes}}
    import yaml

    path.write_text(yaml.safe_dump({"description": "bench transfer", "base": spec["base"], "algo": "ppo",
                                    "stages": [stage]}, sort_keys=False))
    return path


def _space_overrides(task: str) -> dict:
    """The pre-training's values of the keys that shape the spaces (``curriculum.SPACE_KEYS``) where they differ
    from ``task``'s base config: a rig stage needs them to warm-start from its checkpoint."""
    shipped = TASKS[task]["pretrain"]
    if shipped is None:
        return {}
    last = curriculum.stage_configs(curriculum.load(shipped), "ppo")[-1]
    base = load_config(files=[TASKS[task]["base"]])
    out = {}
    for key in curriculum.SPACE_KEYS:
        part, name = key.split(".")
        value = getattr(getattr(last, part), name)
        if value != getattr(getattr(base, part), name):
            out[key] = value
    return out


def _done(run: Path) -> dict | None:
    p = run / "summary.json"
    if not p.exists():
        return None
    s = json.loads(p.read_text())
    return s if not s.get("interrupted") and s.get("exit_code", 0) == 0 and s.get("stage_ends") else None


def _pretrain_curriculum(out: Path, task: str, variant: str, population: int) -> tuple[str, list[str]]:
    """The pre-training's curriculum (a file in ``out`` or a shipped name) and its CLI overrides: ``task``'s, its
    last stage trained as ``population`` candidates when more than one."""
    import yaml

    reset = "randomised" if variant == "randomised" else "never"
    shipped = TASKS[task]["pretrain"]
    if shipped is None:
        path, extra = _curriculum(out / f"pretrain-{variant}.yaml", None, reset, 0.9, 0, False), []
    else:
        path, extra = curriculum.source_path(shipped), ([f"env.reset_plant={reset}"] if variant == "randomised"
                                                         else [])
    if population == 1:
        return str(path) if shipped is None else shipped, extra
    spec = yaml.safe_load(Path(path).read_text())
    spec["stages"][-1]["population"] = population
    dest = out / f"pretrain-{task}-{variant}-p{population}.yaml"
    tmp = dest.with_name(f"{dest.name}.{os.getpid()}")      # atomic: pre-trainings of several rigs share the file
    tmp.write_text(yaml.safe_dump(spec, sort_keys=False))
    os.replace(tmp, dest)
    return str(dest), extra


def check_population(task: str, population: int) -> None:
    """A ConfigError when ``task``'s pre-training cannot train its last stage as ``population`` candidates (a
    keep_better stage ends with the better of its start and its end: one policy, not a population)."""
    shipped = TASKS[task]["pretrain"]
    if population == 1 or shipped is None:
        return
    last = curriculum.load(shipped).stages[-1]
    if last.keep_better:
        raise ConfigError(f"bench transfer --population {population}: the {task} task pre-trains with "
                          f"--curriculum {shipped}, whose last stage ({last.name}) ends with the better of its start "
                          f"and its fine-tuned policy (keep_better), which judges one policy and cannot train "
                          f"candidates. Give --population 1 (the default for this task).")


def pretrain(out: Path, variant: str, seed: int, plant_file: Path | None, tag: str,
             task: str = "fully_actuated", population: int = 1, overrides: tuple = ()) -> dict:
    """The surrogate run a variant warm-starts from (reused when finished): its newest checkpoint and cost. The
    underactuated task pre-trains with the main job's curriculum (``randomised``: every episode from a randomised
    developed state, ``env.reset_plant=randomised`` on every stage); ``population`` > 1: its last stage's
    candidates (run ``pretrain-TAG-pK-sSEED``); ``overrides``: KEY=VALUE added to the training's command."""
    name = f"pretrain-{tag}{_pop(population)}-s{seed}"
    run = out / name
    if _done(run) is None:
        shutil.rmtree(run, ignore_errors=True)
        cur, extra = _pretrain_curriculum(out, task, variant, population)
        extra += ["--plant", str(plant_file), *ACCEPT] if plant_file is not None else []
        _cmd(["marl_viv.train", "--curriculum", cur, "--seed", str(seed), "--run-dir", str(run), "--no-eval",
              *extra, *overrides], out / f"{name}.log")
    return _pretrained(run)


def _baseline(path: Path, args: list[str]) -> dict:
    """``python -m marl_viv.baseline ARGS --json``'s result, saved as ``path`` (run once: reused when there)."""
    if not path.exists():
        log = path.with_suffix(".log")
        _cmd(["marl_viv.baseline", *args, "--json"], log)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(json.loads(log.read_text().strip().splitlines()[-1]), indent=1))
        os.replace(tmp, path)
    return json.loads(path.read_text())


def law_on_fit(out: Path, rig: str, plant_file: Path, task: str) -> tuple[Path, dict]:
    """The ``identified_law`` variant's law (searched once per rig): ``python -m marl_viv.baseline --robust`` for the
    pre-training's task on the fit ``plant_file`` (its plants drawn within the fit's spread), saved as
    ``law-RIG.json``; the file and the pre-training's overrides that clone it (``train.imitate_law``;
    ``obs.clock_hz`` at an open-loop law's frequency, off for a feedback law). A rig as far from the nominal plant as
    a random twin needs its own law: on random twin 2's true plant the shipped robust law (searched around the
    nominal plant) scores 30.5."""
    path = out / f"law-{tag(rig)}.json"
    found = _baseline(path, ["--config", TASKS[task]["pretrain"], "--robust", "--budget", LAW_BUDGET, "--plant",
                             str(plant_file), *ACCEPT])
    best = found["best"]
    hz = float(best["params"]["freq_hz_0"]) if best["family"] == "open_loop" else 0.0
    return path, {"train.imitate_law": str(path.resolve()), "obs.clock_hz": hz}


def _pretrained(run: Path) -> dict:
    """A finished pre-training's newest checkpoint and cost."""
    s = _done(run)
    return {"run": str(run), "checkpoint": str(latest_checkpoint(run, ".pt")), "env_steps": s["env_steps"],
            "wall_s": s["wall_s"], "delta_downstream": s["last_log"].get("VIV/delta_downstream")}


def _last_stage(cur: str) -> str:
    """The name of the last stage of a curriculum (a file, or a shipped name)."""
    return curriculum.load(cur).stages[-1].name


def tune(out: Path, seed: int, plant_file: Path, rig: str, task: str = "fully_actuated", population: int = 1) -> dict:
    """The ``tuned`` variant's surrogate run (reused when finished): the nominal pre-training of ``seed``, then the
    pre-training's last stage on the identified surrogate ``plant_file``, warm-started from it (run
    ``pretrain-tuned-RIG[-pK]-sSEED``). Its checkpoint and cost: both runs' env-steps, every candidate's (the
    warm start carries the nominal run's counter, which is taken off)."""
    nominal = pretrain(out, "nominal", seed, None, "nominal", task, population)
    name = f"pretrain-tuned-{rig}{_pop(population)}-s{seed}"
    run = out / name
    if _done(run) is None:
        shutil.rmtree(run, ignore_errors=True)
        cur, extra = _pretrain_curriculum(out, task, "tuned", population)
        _cmd(["marl_viv.train", "--curriculum", cur, "--stage", _last_stage(cur), "--init", nominal["checkpoint"],
              "--plant", str(plant_file), *ACCEPT, "--seed", str(seed), "--run-dir", str(run), "--no-eval", *extra],
             out / f"{name}.log")
    tuned = _pretrained(run)
    carried = _done(Path(nominal["run"]))["stage_ends"][-1]["env_steps"]   # the counter the warm start took over
    return {**tuned, "env_steps": tuned["env_steps"] - carried + nominal["env_steps"]}


def _pop(population: int) -> str:
    """The name suffix of runs that come from a pre-training with a population (none for one candidate)."""
    return "" if population == 1 else f"-p{population}"


def tag(rig: str) -> str:
    """A rig's name in file names: ``random:3`` -> ``random3``; a shipped twin's name as it is."""
    return rig.replace(":", "")


def identify_rig(out: Path, rig: str, scale: float, fits: list[Path] | None = None) -> tuple[Path, dict]:
    """Probe the rig and fit the surrogate to it (once per rig), or take its fit from the first folder of ``fits``
    that has it (bench identify --out folders: the same probe and fit settings); the plant file and its report."""
    probe, fitted = out / f"probe-{tag(rig)}", out / f"identified-{tag(rig)}.yaml"
    report = fitted.with_name(fitted.name + ".json")
    out.mkdir(parents=True, exist_ok=True)
    if fits and not report.exists():
        given = next((d / fitted.name for d in fits if (d / fitted.name).exists()
                      and (d / f"{fitted.name}.json").exists()), None)
        if given is None:
            raise ConfigError(f"--fits {','.join(str(d) for d in fits)!r} has no fit of {rig} ({fitted.name} and "
                              f"{fitted.name}.json, as python -m marl_viv.bench identify --out writes them). Fit it "
                              f"there first (bench identify --seeds or --rigs), add its folder to --fits, or leave "
                              f"--fits out to probe and fit every rig here.")
        read_json(given.with_name(given.name + ".json"), f"The fit report of {rig}", "Fit the rig again.")
        shutil.copyfile(given, fitted)
        shutil.copyfile(given.with_name(given.name + ".json"), report)
    if not report.exists():
        shutil.rmtree(probe, ignore_errors=True)
        _cmd(["marl_viv.rig", "probe", "--rig", rig, "--run-dir", str(probe), f"time_scale={scale}"],
             out / f"probe-{tag(rig)}.log")
        u = load_rig_config(rig).plant.get("u_reduced", PlantCfg().u_reduced)    # the channel's measured flow speed
        _cmd(["marl_viv.identify", str(probe), "--out", str(fitted), f"plant.u_reduced={u}"],
             out / f"identify-{tag(rig)}.log")
    return fitted, json.loads(report.read_text())


FIRST_START = 12345      # evaluate --seed of a policy's first deployment: the emulator's developed start
STARTS = [FIRST_START + k for k in range(3)]      # run(starts=K): the starts every policy is deployed from


def deploy(out: Path, run: Path, rig: str, scale: float, name: str, starts: list[int] | None = None) -> dict:
    """Export ``run``'s policy (once) and deploy it deterministically on ``rig`` for 100 s from each start of
    STARTS (the emulator's developed state of ``evaluate --seed``; a chaotic rig's deployments of one policy spread
    by several points, so one is no measurement): the first in ``OUT/NAME``, the k-th in ``OUT/NAME.start-k``. The
    mean ``delta_u`` / ``delta_d`` over the starts, and each start's (``starts``; other starts than STARTS: given)."""
    evs = []
    for k, seed in enumerate(STARTS if starts is None else starts):
        dest = out / (name if k == 0 else f"{name}.start-{k + 1}")
        if not (dest / "eval.json").exists():
            shutil.rmtree(dest, ignore_errors=True)       # a deployment cut short (the bench stopped): its own folder
            if not (run / "policy.onnx").exists():
                _cmd(["marl_viv.export", str(run)], out / f"{run.name}.export.log")
            _cmd(["marl_viv.evaluate", "--policy", str(run / "policy.onnx"), "--rig", rig, "--out", str(dest),
                  "--no-plots", "--seed", str(seed), f"rig.time_scale={scale}"], out / f"{dest.name}.log")
        ev = json.loads((dest / "eval.json").read_text())
        evs.append({"seed": seed, "delta_u": ev["delta_u"], "delta_d": ev["delta_d"]})
    mean = lambda key: sum(e[key] for e in evs) / len(evs)  # noqa: E731
    return {"delta_u": mean("delta_u"), "delta_d": mean("delta_d"), "starts": evs}


def _scores(ev: dict, task: str) -> list[float]:
    """Each start's deploy_score x 100 of a :func:`deploy`."""
    return [round(100 * deploy_score(e["delta_u"], e["delta_d"], task), 2) for e in ev["starts"]]


def on_rig(out: Path, rig: str, seed: int, variant: str, init: str | None, scale: float, target: float,
           episodes: int, task: str = "fully_actuated", imitate: str | None = None, space: dict | None = None) -> dict:
    """The rig stage of one variant (warm-started from the checkpoint ``init``, or from a policy cloned on the
    dataset ``imitate``), then the deterministic deployment of its policy on the rig."""
    run = out / f"{tag(rig)}-s{seed}-{variant}"
    if _done(run) is None:
        shutil.rmtree(run, ignore_errors=True)
        shutil.rmtree(out / f"deploy-{run.name}", ignore_errors=True)
        warm = init is not None or imitate is not None
        cur = _curriculum(out / f"rig-{tag(rig)}-{variant}.yaml", rig, "never", target, episodes, warm, task, space)
        extra = ["--init", init] if init else []
        # the cloning runs in the rig's first hold: 1000 Adam steps (a few seconds) fit 100 s of logged steps
        extra += [f"train.imitate_dataset={imitate}", "train.imitate_steps=1000"] if imitate else []
        _cmd(["marl_viv.train", "--curriculum", str(cur), "--seed", str(seed), "--run-dir", str(run),
              f"rig.time_scale={scale}", *extra], out / f"{tag(rig)}-s{seed}-{variant}.log")
    s, ev = _done(run), deploy(out, run, rig, scale, f"deploy-{run.name}")
    end = s["stage_ends"][-1]
    rig_sum = json.loads((run / "run_summary.json").read_text())
    reached = end["reason"].startswith(TASKS[task]["metric"])
    judged = end.get("keep_better")          # the no-harm rule's rig deployments (a warm-started stage)
    kept = {} if judged is None else {"kept": judged["kept"], "judged_start_score": judged["start"]["score"],
                                      "judged_fine_tuned_score": judged["fine_tuned"]["score"],
                                      "judged_start_scores": judged["start"].get("scores"),
                                      "judged_fine_tuned_scores": judged["fine_tuned"].get("scores")}
    return {"rig_episodes": int(end["episodes_per_env"]), "reached": reached, **kept,
            "train_score": s["last_log"].get("VIV/score"),
            "train_delta_u": s["last_log"].get("VIV/delta_upstream"),
            "train_delta_d": s["last_log"].get("VIV/delta_downstream"),
            "deployed_delta_u": ev["delta_u"], "deployed_delta_d": ev["delta_d"], "deployed_scores": _scores(ev, task),
            "aborts": rig_sum.get("aborts", {}), "rig_wall_s": s["wall_s"]}


def offline_dataset(out: Path, rig: str, seed: int, scale: float, task: str, population: int) -> dict:
    """The ``offline`` variant's dataset (made once): the nominal pre-training's zero-shot deployment on ``rig``
    (its logged rig steps) as a Minari dataset folder under ``out/datasets``; its path and step count."""
    nominal = pretrain(out, "nominal", seed, None, "nominal", task, population)
    dep = f"zeroshot-{rig}-s{seed}-nominal{_pop(population)}"
    deploy(out, Path(nominal["run"]), rig, scale, dep)
    name = "".join(c if c.isalnum() else "_" for c in f"{rig}-s{seed}-nominal{_pop(population)}")
    dataset_id = f"marl_viv/{name}-v0"
    path = out / "datasets" / dataset_id
    if not (path / "data" / "metadata.json").exists():
        shutil.rmtree(path, ignore_errors=True)
        _cmd(["marl_viv.dataset", str(out / dep), "--out", str(out / "datasets"), "--id", dataset_id],
             out / f"dataset-{rig}-s{seed}.log")
    meta = json.loads((path / "data" / "metadata.json").read_text())
    return {"path": str(path), "steps": meta.get("total_steps")}


TRUTH_SHARE = 0.95       # --truth-target: this share of the best law's score on the rig's true plant


def truth_target(out: Path, rig: str, task: str) -> dict:
    """``--truth-target``: the best classical law on the emulated rig's true plant (``python -m marl_viv.baseline
    --budget full`` on the twin's parameters, once per rig; ``truth-law-RIG.json``) and the rig's target, TRUTH_SHARE
    of its score: the nominal target (0.95 of the best law on the nominal plant) carried to this rig. The quick
    budget is no yardstick: on random twins 0, 1, 2 it found 91.1, 92.5 and 52.7, the full one 95.6, 92.9 and 91.6
    (twin 2's best: a delayed feedback law)."""
    truth = [f"plant.{k}={v}" for k, v in load_rig_config(rig).plant.items()]
    best = _baseline(out / f"truth-law-{tag(rig)}.json", ["--config", TASKS[task]["pretrain"], "--budget", "full",
                                                          *truth])["best"]
    return {"best_law": best["law"], "best_score": round(best["score"], 2),
            "target": round(TRUTH_SHARE * best["score"] / 100.0, 4)}


def _variant_row(out: Path, rig: str, seed: int, variant: str, fit: Path | None, scale: float, target: float,
                 episodes: int, task: str, population: int) -> dict:
    """One row of the bench: ``variant``'s pre-training (none from scratch) and zero-shot deployment on ``rig``,
    then its rig stage and deployment."""
    pre, zero, label = None, {}, variant
    if variant == "offline":
        ds = offline_dataset(out, rig, seed, scale, task, population)
        return {"rig": rig, "seed": seed, "variant": variant, "dataset_steps": ds["steps"],
                **on_rig(out, rig, seed, f"offline{_pop(population)}", None, scale, target, episodes, task,
                         imitate=ds["path"]), "pretrain_env_steps": 0}
    space, shot = None, variant
    if variant != "scratch":
        label = f"{variant}{_pop(population)}"
        name = f"identified-{tag(rig)}" if variant == "identified" else variant
        if variant == "identified_law":
            pre, space = identified_law(out, rig, seed, fit, task, population)
        elif variant == "chosen":
            pre, space, choice = choose(out, rig, seed, fit, scale, task, population)
            zero, shot = choice, choice["chosen"]
        else:
            pre = (tune(out, seed, fit, rig, task, population) if variant == "tuned"
                   else pretrain(out, variant, seed, fit, name, task, population))
        # the chosen policy's zero-shot deployment is its variant's own (one folder when both variants run)
        ev = deploy(out, Path(pre["run"]), rig, scale, f"zeroshot-{tag(rig)}-s{seed}-{shot}{_pop(population)}")
        zero = {**zero, "zero_shot_delta_u": ev["delta_u"], "zero_shot_delta_d": ev["delta_d"],
                "zero_shot_scores": _scores(ev, task)}
    row = {"rig": rig, "seed": seed, "variant": variant, **zero,
           **on_rig(out, rig, seed, label, pre and pre["checkpoint"], scale, target, episodes, task, space=space),
           "pretrain_env_steps": pre and pre["env_steps"]}
    if pre is not None:
        row["kept_is_zero_shot"] = same_policy(Path(pre["run"]) / "policy.onnx",
                                               out / f"{tag(rig)}-s{seed}-{label}" / "policy.onnx")
    return row


def identified_law(out: Path, rig: str, seed: int, fit: Path, task: str, population: int) -> tuple[dict, dict]:
    """The ``identified_law`` pre-training (reused when finished): the main job's curriculum on the fit ``fit``,
    cloning the law :func:`law_on_fit` searched there; the run and the rig stage's space (the law's clock)."""
    _, law = law_on_fit(out, rig, fit, task)
    pre = pretrain(out, "identified_law", seed, fit, f"identified-law-{tag(rig)}", task, population,
                   tuple(f"{k}={v}" for k, v in law.items()))
    return pre, {"obs.clock_hz": law["obs.clock_hz"]}


CHOICE_STARTS = [FIRST_START + 100 + k for k in range(2)]    # the choice's own developed starts (not STARTS)
CHOICE_MARGIN = 1.0      # points of deploy_score x 100 by which the fit's law must beat the nominal policy


def choose(out: Path, rig: str, seed: int, fit: Path, scale: float, task: str, population: int) -> tuple:
    """The ``chosen`` variant's start: the nominal and the identified_law pre-trainings of ``seed``, each deployed
    on the rig from the CHOICE_STARTS (2 x 100 s each, starts of their own, so that the zero-shot figure, taken from
    STARTS, is no maximum of draws), and the identified_law policy taken only when its mean beats the nominal one's
    by more than CHOICE_MARGIN (the nominal policy is the default; a deployment spreads by a point or two). Neither
    wins on every rig (underactuated-judged-chosen.json, means on the rig): on random twin 2 the nominal policy
    deploys 29 and the fit's law's clone 87.4; on twin 0 the clone 89.3, the nominal policy 91.0. Returns (the
    chosen pre-training, its rig stage's space, {``chosen``, ``choice_scores``: each candidate's scores,
    ``choice_deployments``})."""
    cands = {"nominal": (pretrain(out, "nominal", seed, None, "nominal", task, population), None)}
    cands["identified_law"] = identified_law(out, rig, seed, fit, task, population)
    scores = {n: _scores(deploy(out, Path(pre["run"]), rig, scale, f"choice-{tag(rig)}-s{seed}-{n}{_pop(population)}",
                                CHOICE_STARTS), task) for n, (pre, _) in cands.items()}
    mean = {n: sum(v) / len(v) for n, v in scores.items()}
    pick = "identified_law" if mean["identified_law"] > mean["nominal"] + CHOICE_MARGIN else "nominal"
    return (*cands[pick], {"chosen": pick, "choice_scores": scores,
                           "choice_deployments": len(CHOICE_STARTS) * len(cands)})


def same_policy(a: Path, b: Path, n: int = 256) -> bool:
    """Whether two exported policies are one: their commands on ``n`` random observations (seed 0) agree exactly.
    A rig stage that kept its start kept the zero-shot policy itself; its second deployment measures the rig's
    spread, not the stage (``no_harm`` counts it as no harm, ``no_harm_measured`` by its deployment)."""
    (ma, fa), (mb, fb) = load_policy(a), load_policy(b)
    if ma["input"]["shape"] != mb["input"]["shape"]:
        return False
    x = np.random.default_rng(0).normal(0.0, 0.5, (n, int(ma["input"]["shape"][1]))).astype(np.float32)
    return bool(np.array_equal(np.asarray(fa(x)), np.asarray(fb(x))))


def run(rigs: list[str], seeds: list[int], out: Path, scale: float = 5.0, target: float | None = None,
        episodes: int = 10, scratch_episodes: int = 30, log=print, task: str = "fully_actuated",
        variants=DEFAULT_VARIANTS, population: int | None = None, accept_poor_fit: bool = False,
        fits_dir: list[Path] | None = None, truth: bool = False, starts: int = 3) -> dict:
    """Every rig, seed and variant (see the module docstring) of ``task``; returns the bench's JSON.
    ``population``: the pre-training's last-stage candidates (default: the task's); ``accept_poor_fit``: pre-train
    on a fit that identify marked poor (else a ConfigError before any pre-training on it); ``fits_dir``: bench
    identify folders whose fits of the rigs are taken instead of probing and fitting them again; ``truth``: each
    rig's target is TRUTH_SHARE of the best law on its true plant (:func:`truth_target`; underactuated);
    ``starts``: the emulator's developed starts each policy is deployed from (:func:`deploy`: their mean)."""
    target = TASKS[task]["target"] if target is None else target
    population = TASKS[task]["population"] if population is None else population
    check_population(task, population)
    laws = [v for v in LAWS if v in variants]
    if laws and TASKS[task]["pretrain"] is None:
        raise ConfigError(f"--variants {','.join(laws)} with --task {task}: that variant re-searches the classical law "
                          f"that the underactuated pre-training clones, and the {task} pre-training clones none. Use "
                          f"--task underactuated, or the identified variant.")
    if truth and TASKS[task]["metric"] != "score":
        raise ConfigError(f"--truth-target with --task {task}: its target (Delta >= {TASKS[task]['target']} on both "
                          f"cylinders) is absolute, not a share of the best law's score. Use it with --task "
                          f"underactuated, or leave it out.")
    out.mkdir(parents=True, exist_ok=True)
    references = {rig: truth_target(out, rig, task) for rig in rigs} if truth else {}
    targets = {rig: references[rig]["target"] if truth else target for rig in rigs}
    fitted = set(FITTED) & set(variants)
    fits = {rig: identify_rig(out, rig, scale, fits_dir) for rig in rigs} if fitted else {}
    poor = {rig: rep.get("reasons") for rig, (_, rep) in fits.items() if rep.get("verdict") == "poor fit"}
    if poor and not accept_poor_fit:
        raise ConfigError(f"bench transfer: the fit of {', '.join(sorted(poor))} is poor ("
                          + "; ".join(f"{r}: {'; '.join(why or [])}" for r, why in poor.items())
                          + f"), and the {'/'.join(sorted(fitted))} variant would pre-train on it. The probes and "
                            f"fits are kept in {str(out)!r}; pass --accept-poor-fit to pre-train on them anyway, or "
                            f"leave those variants out.")
    ACCEPT[:] = ["--accept-poor-fit"] if accept_poor_fit else []
    STARTS[:] = [FIRST_START + k for k in range(starts)]
    rows = []
    for seed in seeds:             # seed by seed: an interrupted bench has every rig of its first seeds
        for rig in rigs:
            for variant in [v for v in VARIANTS if v in variants]:
                row = _variant_row(out, rig, seed, variant, fits[rig][0] if variant in fitted else None,
                                   scale, targets[rig], scratch_episodes if variant == "scratch" else episodes, task,
                                   population)
                rows.append(row)
                (out / "partial.json").write_text(json.dumps(rows, indent=1))     # what an interrupted bench has
                shot = "" if "zero_shot_delta_u" not in row else (f"zero-shot {100 * row['zero_shot_delta_u']:.1f}"
                                                                  f" / {100 * row['zero_shot_delta_d']:.1f} %; ")
                shot += "" if "chosen" not in row else f"chose {row['chosen']}; "
                log(f"{rig} seed {seed} {variant:10s}: {shot}{row['rig_episodes']:3d} rig episodes "
                    f"({'reached' if row['reached'] else 'not reached'}); deployed after them "
                    f"{100 * row['deployed_delta_u']:.1f} / {100 * row['deployed_delta_d']:.1f} %")
    return {"results": rows, "identified": {rig: _fit_table(rep) for rig, (_, rep) in fits.items()},
            "summary": _summary(rows, rigs, episodes, targets, task, variants), "task": task,
            "metric": TASKS[task]["metric"], "target": target, "time_scale": scale, "population": population,
            "deploy_starts": list(STARTS),
            **({"truth_targets": references} if truth else {})}


def _fit_table(rep: dict) -> dict:
    true = rep.get("true") or {}
    return {k: {"fit": v, "true": true.get(k), "rel": (v / true[k] - 1) if true.get(k) else None}
            for k, v in rep["values"].items()} | {"response_error": rep.get("response_error")}


def at_target(delta_u: float, delta_d: float, task: str, target: float) -> bool:
    """Whether a deployment reaches ``task``'s target: Delta >= target on both cylinders (fully actuated), or the
    score 0.2 Delta_u + 0.8 Delta_d >= target (underactuated)."""
    if TASKS[task]["metric"] == "score":
        return deploy_score(delta_u, delta_d, task) >= target
    return min(delta_u, delta_d) >= target


def deploy_score(delta_u: float, delta_d: float, task: str) -> float:
    """A deployment's score in [.., 1]: the task's reward weights on Delta (underactuated 0.2 / 0.8, fully actuated
    0.5 / 0.5); the no-harm criterion compares a kept policy's and its zero-shot deployment by it."""
    w = TASKS[task]["overrides"]
    return w["reward.w_u"] * delta_u + w["reward.w_d"] * delta_d


NO_HARM = 0.01      # the kept policy deploys no worse than zero-shot within one point of deploy_score


def _summary(rows: list[dict], rigs: list[str], episodes: int, target: float | dict, task: str = "fully_actuated",
             variants=DEFAULT_VARIANTS) -> dict:
    """Per rig and variant: the seeds that reached the target and the median rig episodes (unreached count as
    their budget), the seeds at the target zero-shot, and the seeds at it either way (``at_target``: a policy that
    deploys at the target before any rig episode needs none); the seeds whose kept policy deploys at the target
    after the stage (``kept_at_target``) and those whose kept policy is the zero-shot one (``kept_zero_shot``,
    :func:`same_policy`) or deploys no worse than it within NO_HARM (``no_harm``, of ``pretrained`` seeds; by the
    deployments alone ``no_harm_measured``); and whether identified (and tuned) pre-training reached it on every seed
    within ``episodes`` (``identified_within_budget``) and in a median of fewer rig episodes than nominal
    pre-training (``identified_beats_nominal``; ``tuned_...`` likewise). ``target``: one for every rig, or each
    rig's ({rig: target})."""
    import statistics

    out = {}
    for rig in rigs:
        per = {}
        for v in [v for v in VARIANTS if v in variants]:
            rs = [r for r in rows if r["rig"] == rig and r["variant"] == v]
            t = target[rig] if isinstance(target, dict) else target
            zero = [at_target(r.get("zero_shot_delta_u", 0), r.get("zero_shot_delta_d", 0), task, t) for r in rs]
            per[v] = {"reached": sum(r["reached"] for r in rs), "seeds": len(rs),
                      "median_rig_episodes": statistics.median(r["rig_episodes"] for r in rs) if rs else None,
                      "zero_shot_at_target": sum(zero), "at_target": sum(z or r["reached"] for z, r in zip(zero, rs))}
            after = [r for r in rs if "deployed_delta_u" in r]
            shot = [r for r in after if "zero_shot_delta_u" in r]
            if after:
                per[v]["kept_at_target"] = sum(at_target(r["deployed_delta_u"], r["deployed_delta_d"], task, t)
                                               for r in after)
            if shot:
                measured = [deploy_score(r["deployed_delta_u"], r["deployed_delta_d"], task)
                            >= deploy_score(r["zero_shot_delta_u"], r["zero_shot_delta_d"], task) - NO_HARM
                            for r in shot]
                same = [bool(r.get("kept_is_zero_shot")) for r in shot]
                per[v] |= {"pretrained": len(shot), "no_harm": sum(m or k for m, k in zip(measured, same)),
                           "no_harm_measured": sum(measured), "kept_zero_shot": sum(same)}
        for v in [v for v in FITTED if v in per and "nominal" in per]:
            ide, nom = per[v], per["nominal"]
            per[f"{v}_within_budget"] = ide["reached"] == ide["seeds"] and ide["median_rig_episodes"] <= episodes
            per[f"{v}_beats_nominal"] = (ide["median_rig_episodes"] or 0) < (nom["median_rig_episodes"] or 0)
        out[rig] = per
    return out


__all__ = ["run", "deploy_score", "VARIANTS", "DEFAULT_VARIANTS", "FITTED"]
