"""Curricula: named, ordered stages of any config overrides, with advance rules and warm starts (docs/curricula.md).

A curriculum is ``curricula/NAME.yaml``: ``description``, ``base`` (a file of configs/), ``algo``, ``overrides``
for every stage, and ``stages``, each with ``name``, ``overrides``, ``advance`` (``{episodes: N}`` per env,
``{budget: N}`` in the trainer's own unit, or ``{metric, threshold, patience, max_episodes}``) and ``carry`` (any
of ``actor``, ``critic``, ``optimizer``). A plain or rig run is a one-stage curriculum with a budget rule. A
stage may also have ``population: K`` with ``select: nominal | robust`` (K candidates from the same warm start, the
best by a validation deployment goes on) or ``rig: NAME`` (the stage trains on that rig, one env that is never
reset, ``RIG_STAGE_DEFAULTS``; warm-started, it ends with the better policy, ``keep_better``). Each stage builds
its environment afresh from its own config; a stage that would change the observation or action spaces
(``SPACE_KEYS``) is refused before training starts.

    cur = load("staggered_2stage")                  # validated: unknown keys, metrics, carry parts refused
    cfgs = stage_configs(cur, cur.algo)             # one typed config per stage
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from pathlib import Path

from marl_viv.config import ALGO_PRESETS, RIG_DIR, Cfg, load_config, random_twin_seed, resolve_config_path, shipped_dir
from marl_viv.errors import ConfigError

CURRICULA_DIR = shipped_dir("curricula")
CARRY_PARTS = ("actor", "critic", "optimizer")
RIG_STAGE_DEFAULTS = ("env.num_envs=1", "env.reset_plant=never", "env.uncontrolled_fraction=0.0",
                      "env.randomise.redraw=never")
SPACE_KEYS = ("env.actuation", "obs.history", "obs.include_neighbour", "obs.critic_params",
              "obs.clock_hz")   # change the spaces
SELECT = ("nominal", "robust")
METRICS = ("delta_upstream", "delta_downstream", "delta_min", "score", "rms_upstream", "rms_downstream", "reward")


@dataclass
class AdvanceRule:
    """When a stage ends: after ``episodes`` per env; after ``budget`` of the trainer's budget units (PPO
    iterations for ppo, mappo and ippo, episodes per env for sb3_ppo: the rule of a plain or rig run, whose budget
    is ``train.iterations`` or ``train.episodes``); or when ``metric`` >= ``threshold`` for ``patience``
    consecutive iterations (at most ``max_episodes`` per env)."""

    episodes: int | None = None
    budget: int | None = None
    metric: str | None = None
    threshold: float = 0.9
    patience: int = 3
    max_episodes: int = 1000

    def describe(self) -> str:
        """The rule in words."""
        if self.budget is not None:
            return f"after {self.budget} budget units (iterations; episodes per env for sb3_ppo)"
        if self.metric is None:
            return f"after {self.episodes} episodes per env"
        return (f"when {self.metric} >= {self.threshold} for {self.patience} iterations "
                f"(at most {self.max_episodes} episodes per env)")


@dataclass
class Stage:
    """One stage: its name, config overrides, advance rule and the parts it carries from the previous stage."""
    name: str
    overrides: dict
    advance: AdvanceRule
    carry: list = field(default_factory=lambda: list(CARRY_PARTS))
    population: int = 1       # candidates trained from the same start with different seeds; the best one goes on
    rig: str | None = None    # a rig (rigs/NAME.yaml or a path) to train this stage on instead of the surrogate
    select: str = "nominal"   # how a population (or keep_better) judges: nominal (the task's plant) or robust (R)
    keep_better: bool = False  # the stage ends with the better of its start and its trained policy (a rig stage:
    #                            when warm-started; load() makes it default on for a rig stage)


@dataclass
class Curriculum:
    """A named sequence of stages over a base config and an algorithm."""
    name: str
    description: str
    base: str
    algo: str
    overrides: dict
    stages: list


def available() -> list[str]:
    """The names of the shipped curricula (curricula/*.yaml)."""
    return sorted(p.stem for p in CURRICULA_DIR.glob("*.yaml"))


def source_path(name: str) -> Path:
    """The YAML file of a curriculum name or path (it may not exist)."""
    return Path(name) if str(name).endswith((".yaml", ".yml")) else CURRICULA_DIR / f"{name}.yaml"


def load(name: str, display_name: str | None = None) -> Curriculum:
    """Read and check ``curricula/NAME.yaml`` (or a YAML path)."""
    from omegaconf import OmegaConf

    path = source_path(name)
    if not path.exists():
        close = difflib.get_close_matches(str(name), available(), n=1)
        raise ConfigError(f"Unknown curriculum {str(name)!r}. Available: {', '.join(available())}."
                          f"{f' Did you mean {close[0]!r}?' if close else ''}")
    raw = _read_yaml(path, OmegaConf)
    where = f"curriculum {path.name}"
    allowed = {"description", "base", "algo", "overrides", "stages"}
    _no_unknown(raw, allowed, where)
    if not raw.get("stages"):
        raise ConfigError(f"{where} has no stages: give a list of stages with name, overrides, advance.")
    stages = [_stage(st, i, where) for i, st in enumerate(raw["stages"])]
    names = [s.name for s in stages]
    if len(set(names)) != len(names):
        raise ConfigError(f"{where}: stage names must be unique, got {names}.")
    return Curriculum(display_name or path.stem, raw.get("description", ""), raw.get("base", "fully_actuated"),
                      raw.get("algo", "ppo"), dict(raw.get("overrides") or {}), stages)


def _stage(st: dict, i: int, where: str) -> Stage:
    """Stage ``i`` of a curriculum file, checked (every bad key or value is a ConfigError naming it)."""
    swhere = f"{where}, stage {i + 1}"
    _no_unknown(st, {"name", "overrides", "advance", "carry", "population", "rig", "select", "keep_better"},
                swhere)
    population = st.get("population", 1)
    if not isinstance(population, int) or isinstance(population, bool) or not 1 <= population <= 16:
        raise ConfigError(f"{swhere}: population = {population!r}; give the number of candidates to train and "
                          f"select from, an integer from 1 (no selection) to 16.")
    select = st.get("select", "nominal")
    if select not in SELECT:
        raise ConfigError(f"{swhere}: select = {select!r}; choose from {', '.join(SELECT)} (nominal: the "
                          f"validation score on the task's plant; robust: the mean score over the robustness "
                          f"set R of marl_viv.envs.rollout.ROBUST_SET).")
    rig = _stage_rig(st, population, swhere)
    keep = st.get("keep_better", rig is not None)
    if not isinstance(keep, bool) or (keep and population > 1):
        raise ConfigError(f"{swhere}: keep_better = {keep!r}; it is true or false (whether the stage ends with "
                          f"the better of its starting and its trained policy, by validation on the surrogate or "
                          f"by a deployment on a stage's rig), and not for a population (which selects its "
                          f"best candidate itself). Give true or false, or drop it.")
    if select != "nominal" and rig is not None:
        raise ConfigError(f"{swhere}: select = {select!r} on the rig {rig!r}: a rig stage judges its start and "
                          f"end by deploying both on the rig, not by validation on the surrogate. Drop select.")
    if select != "nominal" and population == 1 and not keep:
        raise ConfigError(f"{swhere}: select = {select!r} judges the candidates of a population or the start "
                          f"and end of a keep_better stage, but the stage has neither. Give population: 2 or "
                          f"more or keep_better: true, or drop select.")
    rule = _advance(st.get("advance") or {}, swhere)
    carry = list(st.get("carry", CARRY_PARTS))
    bad = [c for c in carry if c not in CARRY_PARTS]
    if bad:
        raise ConfigError(f"{swhere}: carry {bad} is not allowed; choose from {', '.join(CARRY_PARTS)}.")
    return Stage(st.get("name") or f"stage{i + 1}", dict(st.get("overrides") or {}), rule, carry,
                 population, rig, select, keep)


def _advance(adv: dict, swhere: str) -> AdvanceRule:
    """A stage's ``advance:`` rule, checked."""
    _no_unknown(adv, {"episodes", "budget", "metric", "threshold", "patience", "max_episodes"},
                swhere + " advance")
    rule = AdvanceRule(**adv)
    if sum(x is not None for x in (rule.episodes, rule.budget, rule.metric)) != 1:
        raise ConfigError(f"{swhere}: advance must give one of 'episodes: N' (per env), 'budget: N' (iterations; "
                          f"episodes per env for sb3_ppo) or 'metric: NAME' (with threshold, patience, "
                          f"max_episodes), got {adv!r}.")
    for key in ("episodes", "budget"):
        n = getattr(rule, key)
        if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < 1):
            raise ConfigError(f"{swhere}: advance {key} = {n!r}; give a whole number of at least 1.")
    if rule.metric is not None and rule.metric not in METRICS:
        raise ConfigError(f"{swhere}: advance metric {rule.metric!r} is unknown; use one of {', '.join(METRICS)}.")
    return rule


def _read_yaml(path: Path, omegaconf) -> dict:
    """The curriculum file's content; a malformed file is a ConfigError, not a traceback."""
    try:
        return omegaconf.to_container(omegaconf.load(path))
    except Exception as err:          # yaml's scanner and parser errors, omegaconf's own: a malformed file
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ConfigError(f"curriculum {str(path)!r} is not readable YAML ({first}; {type(err).__name__}). Fix the "
                          f"file (indentation, a missing colon or bracket), or start from one of curricula/.") from None


def _stage_rig(st: dict, population: int, where: str) -> str | None:
    """The stage's ``rig:`` (a name in rigs/ or a YAML path), checked to exist; None for a surrogate stage."""
    rig = st.get("rig")
    if rig is None:
        return None
    if not isinstance(rig, str) or not rig.strip():
        raise ConfigError(f"{where}: rig = {rig!r}; give the name of a file in rigs/ (e.g. emulator, twin_stiff) "
                          f"or the path of a rig YAML, or leave the key out to train the stage on the surrogate.")
    if population > 1:
        raise ConfigError(f"{where}: population = {population} on the rig {rig!r}; candidates are selected on the "
                          f"surrogate only (each would cost its own channel time). Put the population in a "
                          f"surrogate stage before the rig stage.")

    try:
        if random_twin_seed(rig) is None:
            resolve_config_path(rig, RIG_DIR)
    except ConfigError as err:
        raise ConfigError(f"{where}: rig {rig!r}: {err}") from None
    return rig


def _no_unknown(d: dict, allowed: set, where: str) -> None:
    for k in d:
        if k not in allowed:
            close = difflib.get_close_matches(k, sorted(allowed), n=1)
            raise ConfigError(f"Unknown key {k!r} in {where}. Allowed: {', '.join(sorted(allowed))}."
                              f"{f' Did you mean {close[0]!r}?' if close else ''}")


def _dotlist(d: dict) -> list[str]:
    return [f"{k}={'true' if v is True else 'false' if v is False else v}" for k, v in d.items()]


def stage_configs(cur: Curriculum, algo: str, cli_overrides=(), seed: int | None = None) -> list[Cfg]:
    """The validated config of every stage, built before anything trains.

    Raises:
        ConfigError: an invalid key or value in a stage (named), or a stage that changes the observation or
            action space (naming the key).
    """
    cfgs = []
    for st in cur.stages:
        on_rig = list(RIG_STAGE_DEFAULTS) if st.rig is not None else []
        dl = _dotlist(cur.overrides) + on_rig + _dotlist(st.overrides) + list(cli_overrides) + [f"train.algo={algo}"]
        if seed is not None:
            dl.append(f"seed={seed}")
        try:
            cfgs.append(load_config(files=[cur.base], overrides=dl, base=ALGO_PRESETS[algo]))
        except ConfigError as err:
            raise ConfigError(f"Curriculum {cur.name!r}, stage {st.name!r}: {err}") from None
        if st.rig is not None:
            _check_rig_stage(cur, st, cfgs[-1])
    first = cfgs[0]
    for st, cfg in zip(cur.stages[1:], cfgs[1:]):
        for key in SPACE_KEYS:
            a, b = _get(first, key), _get(cfg, key)
            if a != b:
                raise ConfigError(f"Curriculum {cur.name!r}, stage {st.name!r} sets {key}={b!r} (the first stage "
                                  f"has {a!r}): that changes the observation or action space, so no policy can be "
                                  f"warm-started across it. Keep {key} the same in every stage.")
    return cfgs


def _check_rig_stage(cur: Curriculum, st: Stage, cfg: Cfg) -> None:
    """A rig stage is one physical plant that is never reset (its defaults); refuse a stage or CLI key that undoes
    that."""
    for key, want in (("env.num_envs", 1), ("env.reset_plant", "never"), ("env.uncontrolled_fraction", 0.0),
                      ("env.randomise.redraw", "never")):
        got = _get(cfg, key)
        if got != want:
            raise ConfigError(f"Curriculum {cur.name!r}, stage {st.name!r} trains on the rig {st.rig!r}, but {key} = "
                              f"{got!r}: a rig is one plant that cannot be reset, so a rig stage needs {key}={want!r} "
                              f"(its default). Drop the {key} override from the stage or the command line (a "
                              f"command-line override applies to every stage).")


def _get(cfg, key: str):
    obj = cfg
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def _metric(log: dict, name: str) -> float | None:
    """A training metric of an iteration's log; ``delta_min`` is the smaller of the two cylinders' Delta."""
    if name == "delta_min":
        both = [log.get("VIV/delta_upstream"), log.get("VIV/delta_downstream")]
        return None if None in both else min(both)
    return log.get(f"VIV/{name}")


class RuleState:
    """Progress of a stage under its advance rule (checkpointed)."""

    def __init__(self, rule: AdvanceRule, num_envs: int, state: dict | None = None):
        self.rule, self.num_envs = rule, num_envs
        s = state or {}
        self.episodes = int(s.get("episodes", 0))        # total finished episodes in this stage (all envs)
        self.streak = int(s.get("streak", 0))
        self.reason = s.get("reason")
        self.start = s.get("start")                      # the trainer's count when the stage began (a budget rule)

    def done_units(self, count: int) -> int:
        """Budget units done in this stage at the trainer's ``count``."""
        return count - (self.start or 0)

    def update(self, new_episodes: int, log: dict, count: int = 0) -> bool:
        """Account one iteration (``count``: the trainer's budget count after it); True when the stage is
        complete."""
        self.episodes += new_episodes
        per_env = self.episodes / self.num_envs
        r = self.rule
        if r.budget is not None:
            if self.done_units(count) >= r.budget:
                self.reason = f"budget {r.budget} reached"
                return True
            return False
        if r.metric is None:
            if per_env >= r.episodes:
                self.reason = f"{r.episodes} episodes per env"
                return True
            return False
        value = _metric(log, r.metric)
        if new_episodes and value is not None:
            self.streak = self.streak + 1 if value >= r.threshold else 0
        if self.streak >= r.patience:
            self.reason = f"{r.metric} >= {r.threshold} for {r.patience} iterations"
            return True
        if per_env >= r.max_episodes:
            self.reason = f"max_episodes {r.max_episodes} reached"
            return True
        return False

    def as_dict(self) -> dict:
        """The rule's state, for a checkpoint."""
        return {"episodes": self.episodes, "streak": self.streak, "reason": self.reason, "start": self.start}


def resolve_task(name: str, overrides=()) -> tuple[Cfg, str]:
    """A config file of configs/ or, failing that, the last stage of a curriculum of curricula/."""
    try:
        resolve_config_path(name)
        return load_config(files=[name], overrides=list(overrides)), f"config {name}"
    except ConfigError as err:
        if name not in available():
            raise ConfigError(f"--config {name!r}: {err} Curricula (their last stage is searched): "
                              f"{', '.join(available())}.") from None
    cur = load(name)
    cfg = stage_configs(cur, cur.algo, list(overrides))[-1]
    return cfg, f"curriculum {name}, stage {cur.stages[-1].name}"


