"""Classical control laws: what an engineer gets without learning (``python -m marl_viv.baseline`` searches them).

Searches two families of laws on the batched surrogate, for any config or a curriculum's last stage, and reports
the best of each with Delta_u, Delta_d, the score ``w_u Delta_u + w_d Delta_d`` and the search's cost:

- ``open_loop``: per motor ``a_i(t) = clip(b_i + A_i w(2 pi f_i t - phi_i) + B_i w(2 pi g_i t - psi_i), -1, 1)``,
  ``w`` sine or square, ``phi_1`` the downstream motor's lag; a grid, then CMA-ES (``cma``) from the best points;
- ``feedback``: ``a_i(t) = clip(b_i + k_ui Y_u(t - d_ui)/D + k_di Y_d(t - d_di)/D, -1, 1)`` with delays inside the
  observation history (a law a PPO actor can represent), tuned by CMA-ES.

Candidates are scored in batches; the best of each family is then run by :func:`marl_viv.envs.rollout.deploy` from
the same start as every trained policy's deployment, and that is the figure reported.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from marl_viv.config import Cfg, check_clock, law_path
from marl_viv.envs.core import TandemCore, parameter_pool
from marl_viv.envs.dataset import imitation_pairs
from marl_viv.envs.rollout import deploy, validate, validate_batch, validate_robust
from marl_viv.errors import ConfigError

TAIL_S = 40.0
FREQ_RANGE_HZ = (0.05, 4.5)       # below Nyquist (5 Hz) at the 10 Hz control rate
WAVES = ("sine", "square")


# ------------------------------------------------------------------------------------------------------- laws
@dataclass
class OpenLoopFamily:
    """Per motor (bias, amp, freq, phase, amp2, freq2, phase2); phase of motor 0's first harmonic fixed at 0.

    Vectors are in natural units: bias and amplitudes in PWM units, frequencies in Hz, phases in degrees.
    """

    motors: int
    wave: str = "sine"
    name: str = "open_loop"
    per_motor = ("bias", "amp", "freq_hz", "phase_deg", "amp2", "freq2_hz", "phase2_deg")

    def labels(self) -> list[str]:
        """The names of the law's parameters."""
        return [f"{k}_{m}" for m in range(self.motors) for k in self.per_motor]

    def bounds(self, history: int) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the parameters."""
        lo = [-1.0, 0.0, FREQ_RANGE_HZ[0], 0.0, 0.0, FREQ_RANGE_HZ[0], 0.0] * self.motors
        hi = [1.0, 1.5, FREQ_RANGE_HZ[1], 360.0, 1.0, FREQ_RANGE_HZ[1], 360.0] * self.motors
        return np.array(lo), np.array(hi)

    def actions(self, theta: torch.Tensor, k: int, core: TandemCore) -> torch.Tensor:
        """Commands at control step ``k`` for a batch of laws ``theta`` (M, 7 motors) -> (M, motors)."""
        t = k * core.plant.control_dt
        th = theta.view(theta.shape[0], self.motors, 7)
        w = torch.sin if self.wave == "sine" else (lambda x: torch.sign(torch.sin(x)))
        ph1 = 2 * math.pi * th[..., 2] * t - torch.deg2rad(th[..., 3])
        ph2 = 2 * math.pi * th[..., 5] * t - torch.deg2rad(th[..., 6])
        a = th[..., 0] + th[..., 1] * w(ph1) + th[..., 4] * w(ph2)
        return a.clamp(-1.0, 1.0)

    def describe(self, theta: np.ndarray) -> str:
        """The law in words, for reports."""
        th = np.asarray(theta).reshape(self.motors, 7)
        parts = []
        for m, (b, a, f, ph, a2, f2, ph2) in enumerate(th):
            s = f"a_{m} = {b:+.2f} {a:+.2f} {self.wave}(2pi {f:.3f} Hz t" + (f" - {ph:.0f} deg)" if m else ")")
            if a2 >= 0.02:
                s += f" {a2:+.2f} {self.wave}(2pi {f2:.3f} Hz t - {ph2:.0f} deg)"
            parts.append(s + ", clipped to [-1, 1]")
        return "; ".join(parts)

    def grid(self, history: int) -> np.ndarray:
        """One-harmonic grid: bias x amplitude x frequency (x lag of motor 1 when both act)."""
        biases = np.linspace(-1.0, 1.0, 11)
        amps = np.array([0.25, 0.5, 0.75, 1.0])
        freqs = np.array([0.2, 0.35, 0.5, 0.7, 1.0, 1.6, 2.0, 2.27, 2.5, 3.0])
        lags = np.array([0.0, 90.0, 180.0, 270.0])
        rows = []
        if self.motors == 1:
            for b in biases:
                for a in amps:
                    for f in freqs:
                        rows.append([b, a, f, 0.0, 0.0, 1.0, 0.0])
        else:   # the same frequency on both motors, zero bias on the downstream one
            for b in biases[::2]:
                for a in amps:
                    for f in freqs:
                        for lag in lags:
                            rows.append([b, a, f, 0.0, 0.0, 1.0, 0.0, 0.0, a, f, lag, 0.0, 1.0, 0.0])
        return np.array(rows)


@dataclass
class FeedbackFamily:
    """Per motor (bias, gain on Y_u, delay of Y_u, gain on Y_d, delay of Y_d); delays in control steps."""

    motors: int
    name: str = "feedback"
    per_motor = ("bias", "k_u", "d_u_steps", "k_d", "d_d_steps")

    def labels(self) -> list[str]:
        """The names of the law's parameters."""
        return [f"{k}_{m}" for m in range(self.motors) for k in self.per_motor]

    def bounds(self, history: int) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the parameters (delays up to ``history`` steps)."""
        lo = [-1.0, -20.0, 0.0, -20.0, 0.0] * self.motors
        hi = [1.0, 20.0, history - 1.0, 20.0, history - 1.0] * self.motors
        return np.array(lo), np.array(hi)

    def actions(self, theta: torch.Tensor, k: int, core: TandemCore) -> torch.Tensor:
        """The commands of parameter sets ``theta`` (num_envs, n) at step ``k``. Shape (num_envs, 2)."""
        th = theta.view(theta.shape[0], self.motors, 5)
        t = core.history
        rows = torch.arange(theta.shape[0])[:, None]
        # core.hist[:, c, t - 1 - d] is channel c (0: Y_u, 1: Y_d) d steps ago
        du = (t - 1 - th[..., 2].round().long()).clamp(0, t - 1)
        dd = (t - 1 - th[..., 4].round().long()).clamp(0, t - 1)
        yu = core.hist[:, 0].to(theta.dtype)[rows, du]
        yd = core.hist[:, 1].to(theta.dtype)[rows, dd]
        return (th[..., 0] + th[..., 1] * yu + th[..., 3] * yd).clamp(-1.0, 1.0)

    def describe(self, theta: np.ndarray) -> str:
        """The law in words, for reports."""
        th = np.asarray(theta).reshape(self.motors, 5)
        return "; ".join(f"a_{m} = {b:+.2f} {ku:+.2f} Y_u(t - {round(du)} steps)/D {kd:+.2f} Y_d(t - {round(dd)} "
                         f"steps)/D, clipped" for m, (b, ku, du, kd, dd) in enumerate(th))

    def grid(self, history: int) -> np.ndarray:
        """64 random laws in the bounds (the CMA-ES starts from the best)."""
        rng = np.random.default_rng(0)
        lo, hi = self.bounds(history)
        return lo + (hi - lo) * rng.random((64, lo.size))


# ------------------------------------------------------------------------------------------------------- simulation
def _eval_cfg(cfg: Cfg, num_envs: int, steps: int, seed: int) -> Cfg:
    ecfg = copy.deepcopy(cfg)
    ecfg.env.num_envs, ecfg.env.episode_steps, ecfg.env.reset_plant = num_envs, steps + 1, "never"
    ecfg.env.randomise.redraw = "never"
    ecfg.env.device = "cpu"
    ecfg.seed = seed
    return ecfg


def simulate(cfg: Cfg, family, thetas: np.ndarray, steps: int, seed: int = 0) -> np.ndarray:
    """Delta (M, 2) of M laws, one env each, run together in one batch from developed uncontrolled states.

    Args:
        cfg: the task; family: OpenLoopFamily or FeedbackFamily; thetas: (M, n_params) in natural units.
        steps: control steps (the tail of 40 s is scored); seed: env k of the batch is seeded seed + k.
    """
    m = thetas.shape[0]
    core = TandemCore(_eval_cfg(cfg, m, steps, seed))
    core.reset(seed=seed)
    theta = torch.as_tensor(thetas, dtype=torch.float64)
    tail = min(steps, int(round(TAIL_S / core.plant.control_dt)))
    sq = torch.zeros(m, 2, dtype=torch.float64)
    alive = torch.ones(m, dtype=torch.bool)
    for k in range(steps):
        res = core.step(family.actions(theta, k, core).to(core.dtype))
        alive &= ~res.terminated
        if k >= steps - tail:
            sq += core.ywin[:, -1].double().pow(2)
    delta = 1.0 - (sq / tail).sqrt() / core.baseline.double()
    delta[~alive] = -10.0            # a law that trips the safety limit is out
    return delta.numpy()


def score_of(delta: np.ndarray, cfg: Cfg) -> np.ndarray:
    """Reward-weighted score w_u Delta_u + w_d Delta_d, normalised by w_u + w_d [%]. Shape (M,)."""
    w = np.array([cfg.reward.w_u, cfg.reward.w_d])
    return 100.0 * (delta @ w) / max(w.sum(), 1e-12)


def law_policy(family, theta: np.ndarray) -> Callable:
    """A ``core -> actions`` function that runs one law in every env of a core (``theta`` (n_params,)), or law i in
    env i (``theta`` (num_envs, n_params)), its clock counting control steps from the first call (a fresh function
    per deployment)."""
    th = torch.as_tensor(np.atleast_2d(np.asarray(theta, dtype=np.float64)))
    k = [0]

    def act(core):
        a = family.actions(th.expand(core.num_envs, -1) if th.shape[0] == 1 else th, k[0], core)
        k[0] += 1
        return a.to(core.dtype)
    return act


def law_of(found: dict) -> tuple:
    """(family, theta) of a law as :func:`best_laws` reports it (``family``, ``wave``, ``params``, ``motors``
    from the number of parameters)."""
    try:
        params = found["params"]
        per = 7 if found["family"] == "open_loop" else 5
        motors = len(params) // per
        fam = OpenLoopFamily(motors, found["wave"]) if found["family"] == "open_loop" else FeedbackFamily(motors)
        return fam, np.array([float(params[k]) for k in fam.labels()])
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise ConfigError(f"The law {str(found)[:200]!r} is not a law of marl_viv.baseline ({type(err).__name__}: "
                          f"{err}): it needs 'family' (open_loop or feedback), 'wave' and 'params' as "
                          f"'python -m marl_viv.baseline --json' prints them under 'best'. Give that file's "
                          f"output, or leave the option out to search the law.") from None


def deploy_law(cfg: Cfg, family, theta: np.ndarray, seed: int = 12345) -> dict:
    """The law run by the deployment protocol itself (marl_viv.envs.rollout.deploy, one env from the same start)."""
    res = deploy(cfg, law_policy(family, theta), cfg.train.eval_steps, seed)
    return {key: v for key, v in res.items() if not key.startswith("_")}


# ------------------------------------------------------------------------------------------------------- imitation
IMITATION_ENVS, IMITATION_STEPS, IMITATION_ROLLOUTS = 256, 600, 2
IMITATION_NOISE = 0.3      # std of the noise added to the commands run in every other env of the data rollouts


def resolve_law(cfg: Cfg, spec: str, log=print) -> dict:
    """The law a ``train.imitate_law`` value names: searched (``search``), or the ``best`` of a JSON file."""
    path = law_path(spec)
    if path is None:
        log("imitation: searching the task's best classical law (marl_viv.baseline, quick budget) ...")
        found = best_laws(cfg, "quick", log=lambda *a: None)[0]
        check_clock(cfg, found, f"train.imitate_law = {spec!r} (the law found: {found['law']})")
        return found
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ConfigError(f"train.imitate_law = {spec!r}: {path} cannot be read as JSON ({err}). Give the output of "
                          f"'python -m marl_viv.baseline --config TASK --json' saved to a file.") from None
    found = data.get("best", data) if isinstance(data, dict) else data
    check_law(cfg, found, f"train.imitate_law = {spec!r}")
    check_clock(cfg, found, f"train.imitate_law = {spec!r}")
    return found


def check_law(cfg: Cfg, found: dict, where: str) -> None:
    """``found`` is a law of marl_viv.baseline for as many motors as ``cfg``'s task actuates (ConfigError)."""
    fam, _ = law_of(found)
    motors = 2 if cfg.env.actuation == "fully_actuated" else 1
    if fam.motors != motors:
        raise ConfigError(f"{where} is a law for {fam.motors} motor(s), but this task actuates {motors} "
                          f"(env.actuation={cfg.env.actuation!r}). Search a law for this task: python -m "
                          f"marl_viv.baseline --config TASK --json.")


def imitation_data(cfg: Cfg, law: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """Observations and the law's commands from IMITATION_ROLLOUTS batched rollouts of the law, each from developed
    uncontrolled starts (the law's clock shifted by 7 steps per rollout; with ``obs.clock_hz`` it is the core's
    clock), on randomised plants when the config trains across plants. Every step is kept from the first, whose
    action history is the uncontrolled one a deployment starts from. Every other env runs the law's command plus
    Gaussian noise (std IMITATION_NOISE) and is labelled with the clean command (DART: Laskey et al. 2017, CoRL),
    so the actor learns the law away from the law's own action history. Without the first steps, an actor fitted to
    a loss of ~0 copied the next command from its past ones and deployed far below an open-loop law (a square law
    at 85 cloned to -24); without the noise, the shipped law's clone lost 7.6 points under noise on its commands
    (the law 1.2, this clone 1.3). Returns (obs (M, obs_dim) float32, commands (M, actuated motors) float32)."""
    # Written here, not with the imitation library's DAgger/BC: those roll out SB3 policies on Gymnasium envs one
    # by one; this is one batched core, and an open-loop law's label needs only its own clock.
    fam, theta = law_of(law)
    ecfg = copy.deepcopy(cfg)
    ecfg.env.num_envs, ecfg.env.episode_steps, ecfg.env.device = IMITATION_ENVS, IMITATION_STEPS + 1, "cpu"
    ecfg.env.reset_plant = "randomised" if cfg.env.randomise.redraw == "episode" else "never"
    ecfg.env.randomise.redraw, ecfg.env.uncontrolled_fraction = "never", 0.0
    core = TandemCore(ecfg)
    gen = torch.Generator().manual_seed(int(cfg.seed) + 31337)      # its own stream: the run's is untouched
    noisy = IMITATION_NOISE * (torch.arange(core.num_envs) % 2 == 1).to(core.dtype)[:, None]     # (N, 1)
    xs, ys = [], []
    for r in range(IMITATION_ROLLOUTS):
        core.reset(seed=int(cfg.seed) + 7919 * (r + 1))
        act = law_policy(fam, theta)
        for _ in range(0 if cfg.obs.clock_hz > 0 else 7 * r):     # with the clock, the law runs on the core's
            act(core)
        for _ in range(IMITATION_STEPS):
            a = act(core).clamp(-1.0, 1.0)
            xs.append(core.observation().float().clone())
            ys.append(a.float().clone())
            core.step((a + noisy * torch.randn(a.shape, generator=gen, dtype=a.dtype)).clamp(-1.0, 1.0))
    return torch.cat(xs), torch.cat(ys)


def imitate_into(trainer, cfg: Cfg, log=print) -> dict | None:
    """``train.imitate_law``: behaviour-clone the law into ``trainer``'s actor (a fresh ppo run or first stage).

    Returns the imitation's summary (law, samples, final loss, the law's and the imitating actor's validation
    scores) or None without ``train.imitate_law``.
    """
    if cfg.train.imitate_dataset is not None:
        return _imitate_dataset(trainer, cfg, log)
    if cfg.train.imitate_law is None:
        return None
    t0 = time.time()
    law = resolve_law(cfg, cfg.train.imitate_law, log)
    obs, actions = imitation_data(cfg, law)
    loss = trainer.imitate(obs, actions, cfg.train.imitate_steps)
    fam, theta = law_of(law)
    ref = validate(cfg, law_policy(fam, theta), cfg.train.eval_steps)["score"]
    got = validate(cfg, trainer.core_policy(), cfg.train.eval_steps)["score"]
    out = {"law": law.get("law"), "samples": int(obs.shape[0]), "loss": round(loss, 5), "law_score": round(ref, 2),
           "actor_score": round(got, 2), "wall_s": round(time.time() - t0, 1)}
    log(f"imitation of {out['law']}: {out['samples']:,} samples, {cfg.train.imitate_steps} steps, loss "
        f"{loss:.4f}; validation score: law {ref:.1f}, actor {got:.1f} ({out['wall_s']:.0f} s)")
    trainer.add_text("imitation", json.dumps(out))
    return out


def _imitate_dataset(trainer, cfg: Cfg, log=print) -> dict:
    """``train.imitate_dataset``: behaviour-clone a Minari dataset's actions into ``trainer``'s actor."""
    t0 = time.time()
    obs, actions, dataset_id = imitation_pairs(cfg, cfg.train.imitate_dataset)
    loss = trainer.imitate(obs, actions, cfg.train.imitate_steps)
    out = {"dataset": dataset_id, "samples": int(obs.shape[0]), "loss": round(loss, 5),
           "wall_s": round(time.time() - t0, 1)}
    log(f"imitation of the dataset {dataset_id}: {out['samples']:,} samples, {cfg.train.imitate_steps} steps, loss "
        f"{loss:.4f} ({out['wall_s']:.0f} s)")
    trainer.add_text("imitation", json.dumps(out))
    return out


# ------------------------------------------------------------------------------------------------------- search
def search(cfg: Cfg, family, generations: int = 25, popsize: int = 24, starts: int = 2, steps: int | None = None,
           seed: int = 0, finalists: int = 8, repeats: int = 4, log=print) -> dict:
    """Grid, then CMA-ES from the ``starts`` best grid points; then the ``finalists`` best laws seen are re-scored
    from ``repeats`` fresh developed starts each and the best mean wins (one noisy score picks lucky laws).

    Returns:
        the winning law ``theta`` (natural units), its mean re-scored score, and the search's cost.
    """
    import cma

    steps = steps or cfg.train.eval_steps
    t0, env_steps = time.time(), 0
    lo, hi = family.bounds(cfg.obs.history)
    span = hi - lo
    seen_th, seen_s = [], []

    def run(th: np.ndarray, batch_seed: int) -> np.ndarray:
        nonlocal env_steps
        s = score_of(simulate(cfg, family, th, steps, batch_seed), cfg)
        env_steps += th.shape[0] * steps
        seen_th.append(th)
        seen_s.append(s)
        return s

    grid = family.grid(cfg.obs.history)
    s = run(grid, seed)
    order = np.argsort(-s)
    label = f"{family.name}" + (f"/{family.wave}" if hasattr(family, "wave") else "")
    log(f"  {label}: grid of {grid.shape[0]} laws, best score {s[order[0]]:.1f}")
    for start in order[:starts]:
        es = cma.CMAEvolutionStrategy((grid[start] - lo) / span, 0.15,      # CMA-ES in the unit box
                                      {"bounds": [0, 1], "popsize": popsize, "seed": seed + 1 + int(start),
                                       "verbose": -9})
        for g in range(generations):
            xs = np.array(es.ask())
            es.tell(list(xs), list(-run(lo + xs * span, seed + 1000 * (g + 1) + int(start))))
        log(f"  {label}: CMA-ES from grid law {int(start)}: best score seen {np.concatenate(seen_s).max():.1f}")
    all_th, all_s = np.concatenate(seen_th), np.concatenate(seen_s)
    top = all_th[np.argsort(-all_s)[:finalists]]
    again = score_of(simulate(cfg, family, np.repeat(top, repeats, axis=0), steps, seed + 7), cfg)
    env_steps += top.shape[0] * repeats * steps
    mean = again.reshape(top.shape[0], repeats).mean(1)
    i = int(np.argmax(mean))
    log(f"  {label}: {top.shape[0]} finalists re-scored from {repeats} starts each: best mean {mean[i]:.1f}")
    return {"family": family, "theta": top[i], "search_score": float(mean[i]), "env_steps": env_steps,
            "wall_s": time.time() - t0}


# ------------------------------------------------------------------------------------------------ robust search
ROBUST_SETS = 32          # plant sets of a robust search, drawn from env.randomise's ranges by the search's seed
ROBUST_SHARE = 0.25       # the robust objective: the mean score over each law's worst quarter of those sets


def robust_objective(scores: np.ndarray) -> np.ndarray:
    """Scores (M, P) of M laws on P plant sets -> (M,): the mean over each law's worst ROBUST_SHARE of the sets (a
    conditional value at risk: a law that fails on a few plants loses, unlike under the mean)."""
    q = max(1, int(round(ROBUST_SHARE * scores.shape[1])))
    return np.sort(scores, axis=1)[:, :q].mean(1)


def plant_sets(cfg: Cfg, seed: int) -> dict[str, torch.Tensor]:
    """ROBUST_SETS parameter sets uniform in ``env.randomise``'s ranges (the plants a policy trains across), drawn
    from ``seed`` alone: ``{plant field: Shape (ROBUST_SETS,)}``."""
    pcfg = copy.deepcopy(cfg)
    pcfg.env.randomised_pool, pcfg.seed = ROBUST_SETS, seed
    return parameter_pool(pcfg)


def scores_on_plants(cfg: Cfg, family, thetas: np.ndarray, steps: int, seed: int, sets: dict) -> np.ndarray:
    """Scores (M, P) of M laws, each run on every one of the P plant sets ``sets`` from developed uncontrolled
    states (set j's start from stream ``seed + j`` for every law), in one batch of M x P envs."""
    m, p = thetas.shape[0], len(next(iter(sets.values())))
    per_env = {k: v.repeat(m) for k, v in sets.items()}                  # env i * P + j: law i on set j
    seeds = torch.full((m * p,), seed) + torch.arange(p).repeat(m)
    _, score = validate_batch(cfg, law_policy(family, np.repeat(thetas, p, axis=0)), steps, seeds, per_env)
    return score.view(m, p).numpy()


def robust_search(cfg: Cfg, family, theta: np.ndarray, generations: int, popsize: int, seed: int = 0,
                  finalists: int = 6, log=print) -> dict:
    """CMA-ES from ``theta`` (a nominal search's winner) for :func:`robust_objective` over :func:`plant_sets`,
    each generation from fresh starts; the ``finalists`` best laws seen are re-scored on a second draw of sets and
    starts, and the best wins (what it scores there is its ``search_score``)."""
    import cma

    steps, t0 = cfg.train.eval_steps, time.time()
    lo, hi = family.bounds(cfg.obs.history)
    span = hi - lo
    sets = plant_sets(cfg, seed)
    seen_th, seen_s = [theta[None]], [robust_objective(scores_on_plants(cfg, family, theta[None], steps, seed, sets))]
    es = cma.CMAEvolutionStrategy(np.clip((theta - lo) / span, 0, 1), 0.04,
                                  {"bounds": [0, 1], "popsize": popsize, "seed": seed + 1, "verbose": -9})
    for g in range(generations):
        xs = np.array(es.ask())
        th = lo + xs * span
        s = robust_objective(scores_on_plants(cfg, family, th, steps, seed + 1000 * (g + 1), sets))
        es.tell(list(xs), list(-s))
        seen_th.append(th)
        seen_s.append(s)
    all_th, all_s = np.concatenate(seen_th), np.concatenate(seen_s)
    top = all_th[np.argsort(-all_s)[:finalists]]
    again = robust_objective(scores_on_plants(cfg, family, top, steps, seed + 7, plant_sets(cfg, seed + 1)))
    i = int(np.argmax(again))
    env_steps = (1 + generations * popsize + top.shape[0]) * ROBUST_SETS * steps
    label = f"{family.name}" + (f"/{family.wave}" if hasattr(family, "wave") else "")
    log(f"  {label}: robust CMA-ES over {ROBUST_SETS} plant sets: the worst quarter's mean {all_s[0]:.1f} -> "
        f"{again[i]:.1f} (re-scored on other sets)")
    return {"family": family, "theta": top[i], "search_score": float(again[i]), "env_steps": int(env_steps),
            "wall_s": time.time() - t0}


def best_laws(cfg: Cfg, budget: str = "full", seed: int = 0, log=print, robust: bool = False) -> list[dict]:
    """Search both families; every best law re-run by the deployment protocol and scored over the robustness set
    R. Sorted by deployed score; with ``robust``, each family's winner is then refined by :func:`robust_search`
    and the laws are sorted by the robust objective (``search_score``). Over the wide default ranges a delayed
    feedback law, tuned to one plant's phase, loses that ranking (staggered_2stage: 15.7 against the sine law's
    83.4); over a fit's spread (``--plant``, FIT_SPREAD) it can win: on random twin 2's fit it scored 68.2 there,
    the sine law 39.9, and 87.9 on the twin's true plant (python benchmarks/law_on_twins.py 2 --law FILE)."""
    motors = 2 if cfg.env.actuation == "fully_actuated" else 1
    gens, pop, starts = {"full": (25, 24, 2), "quick": (6, 12, 1)}[budget]
    found = []
    for fam in [OpenLoopFamily(motors, w) for w in WAVES] + [FeedbackFamily(motors)]:
        f = search(cfg, fam, gens, pop, starts, seed=seed, log=log)
        if robust:
            r = robust_search(cfg, fam, f["theta"], gens, pop, seed=seed, log=log)
            r["env_steps"] += f["env_steps"]
            r["wall_s"] += f["wall_s"]
            f = r
        found.append(f)
    out = []
    for f in found:
        # the law as written (params to 4 digits): the plant is chaotic, so a file's law deployed again must give
        # the figures reported beside it, which the unrounded winner does not (72.7 against 72.2 over R, measured)
        f["theta"] = np.round(f["theta"], 4)
        dep = deploy_law(cfg, f["family"], f["theta"])
        delta = np.array([dep["delta_u"], dep["delta_d"]])
        rob = validate_robust(cfg, law_policy(f["family"], f["theta"]), cfg.train.eval_steps)
        out.append({"family": f["family"].name, "wave": getattr(f["family"], "wave", None),
                    "law": f["family"].describe(f["theta"]),
                    "params": dict(zip(f["family"].labels(), np.round(f["theta"], 4).tolist())),
                    "delta_u": float(delta[0]), "delta_d": float(delta[1]),
                    "score": float(score_of(delta[None], cfg)[0]), "search_score": f["search_score"],
                    "objective": "robust" if robust else "nominal",
                    "robust_worst": rob["worst"], "robust_worst_condition": rob["worst_condition"],
                    "robust_mean": rob["mean"],
                    "dominant_freq_hz": dep["dominant_freq_hz"], "mean_rpm": dep["mean_rpm"],
                    "saturated": dep["saturated"], "env_steps": f["env_steps"], "wall_s": round(f["wall_s"], 2)})
    return sorted(out, key=lambda r: -(r["search_score"] if robust else r["score"]))
