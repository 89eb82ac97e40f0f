"""Typed configuration: structured dataclasses, merged from YAML files and ``key=value`` overrides.

This is the only module that uses omegaconf. Every field carries a docstring (the string literal that follows it),
which :func:`field_docs` reads back for ``--help``; numeric fields carry an allowed range and string fields their
choices, checked by :func:`validate`. Unknown keys, wrong types and out-of-range values become one-paragraph
:class:`ConfigError` messages with the closest valid key ("Did you mean ..."). The root config ``Cfg`` has
``plant.*`` (PlantCfg, docs/model.md), ``env.*`` (EnvCfg), ``obs.*`` (ObsCfg), ``reward.*`` (RewardCfg),
``train.*`` (TrainCfg); a rig file is a RigCfg (docs/rig.md).
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import functools
import inspect
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Optional, Sequence

from marl_viv.errors import ConfigError


def shipped_dir(name: str) -> Path:
    """A folder of shipped files (``configs``, ``curricula``, ``rigs``): an installed wheel's package data
    (``marl_viv/_data/NAME``, pyproject.toml maps the folders there), else the clone's top-level folder (an editable
    install, or the source tree on ``PYTHONPATH``)."""
    here = Path(__file__).resolve().parent
    data = here / "_data" / name
    return data if data.is_dir() else here.parent / name


CONFIG_DIR = shipped_dir("configs")
LAWS_DIR = shipped_dir("curricula") / "laws"     # classical laws a policy can imitate (train.imitate_law)


def knob(default: Any, lo: float | None = None, hi: float | None = None, choices: Sequence[Any] | None = None,
         factory: Any = None) -> Any:
    """A dataclass field with an allowed closed range ``[lo, hi]`` or a set of ``choices`` in its metadata."""
    meta = {"lo": lo, "hi": hi, "choices": tuple(choices) if choices is not None else None}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class PlantCfg:
    """The surrogate plant: every constant of docs/model.md (symbols in brackets).

    Any numeric field may also be given per env to the plant as a tensor of shape ``(num_envs,)``.
    """

    u_reduced: float = knob(7.0, 0.5, 30.0)
    """Reduced velocity U = U_inf / (f_ref D) [-]; the paper's control runs are at 7."""
    spacing_over_d: float = knob(5.5, 2.0, 12.0)
    """Centre-to-centre spacing L/D of the two cylinders [-]."""
    offset_over_d: float = knob(0.0, -2.0, 2.0)
    """Lateral offset H/D of the downstream cylinder [-]; set from env.arrangement unless it is 'custom'."""
    fn_up_hz: float = knob(1.35, 0.1, 10.0)
    """Natural frequency in still water of the upstream cylinder f_n,u [Hz]; also f_ref, the scale of U."""
    fn_down_hz: float = knob(1.31, 0.1, 10.0)
    """Natural frequency in still water of the downstream cylinder f_n,d [Hz]."""
    zeta_up: float = knob(0.001, 0.0, 0.5)
    """Structural damping ratio of the upstream cylinder zeta_u [-]."""
    zeta_down: float = knob(0.0025, 0.0, 0.5)
    """Structural damping ratio of the downstream cylinder zeta_d [-]."""
    mass_ratio: float = knob(33.04, 1.0, 1000.0)
    """Mass ratio m* = M / (rho pi D^2 L_imm / 4) [-]."""
    added_mass_coeff: float = knob(1.0, 0.0, 2.0)
    """Potential-flow added-mass coefficient C_A [-]; mu = (m* + C_A) pi / 4."""
    strouhal: float = knob(0.2, 0.05, 0.5)
    """Strouhal number St [-]; Omega_f = 2 pi St U_inf / D."""
    vdp_eps: float = knob(0.3, 0.01, 2.0)
    """Van der Pol parameter epsilon of both wake oscillators [-] (Facchinetti et al. 2004)."""
    coupling_a: float = knob(80.0, 0.0, 500.0)
    """Acceleration coupling A of the wake to the body [-] (tuned; Facchinetti: 12)."""
    lift_cl0: float = knob(0.355, 0.0, 2.0)
    """Reference lift coefficient C_L0 of a fixed cylinder [-] (tuned; Facchinetti: 0.3)."""
    lambda_u_peak: float = knob(4.9, 1.0, 20.0)
    """U_p, centre of the lift-magnitude factor lambda(U) = exp(-[ln(U/U_p)/w]^2) [-]."""
    lambda_w_lo: float = knob(0.4, 0.01, 5.0)
    """w_lo, width of lambda(U) below U_p [-]."""
    lambda_w_hi: float = knob(0.8, 0.01, 5.0)
    """w_hi, width of lambda(U) above U_p [-]."""
    stall_gamma_up: float = knob(0.8, 0.0, 5.0)
    """Stall (fluid) damping gamma_u = C_D / (4 pi St) of the upstream cylinder [-]."""
    stall_gamma_down: float = knob(0.5, 0.0, 5.0)
    """Stall damping gamma_d of the downstream cylinder [-] (lower drag inside the wake)."""
    lift_cl0_down: float = knob(0.45, 0.0, 2.0)
    """C_L0d, own-shedding lift factor of the downstream cylinder when fully inside the wake [-]."""
    motor_tau_s: float = knob(0.07, 0.005, 1.0)
    """First-order motor time constant tau_m [s] (95 % of full speed in 3 tau_m)."""
    motor_max_rpm_up: float = knob(600.0, 0.0, 5000.0)
    """Upstream motor speed at |a| = 1, Omega_max,u [rpm]."""
    motor_max_rpm_down: float = knob(400.0, 0.0, 5000.0)
    """Downstream motor speed at |a| = 1, Omega_max,d [rpm]."""
    motor_deadband: float = knob(0.0, 0.0, 0.5)
    """Coulomb deadband a_db: commands with |a| < a_db give no torque [-]."""
    circulation_lag_n: float = knob(2.0, 0.01, 50.0)
    """n_Gamma: circulation build-up lag tau_Gamma = n_Gamma D / U_inf [-]."""
    magnus_k: float = knob(2.0, 0.0, 10.0)
    """k_M: quasi-steady Magnus lift slope per unit spin ratio [-]."""
    magnus_alpha_sat: float = knob(3.0, 0.1, 20.0)
    """alpha_s: saturation of the Magnus lift, C_M = k_M alpha_s tanh(alpha/alpha_s) [-]."""
    shedding_alpha_crit: float = knob(2.0, 0.1, 20.0)
    """alpha_c: spin ratio above which intrinsic shedding is suppressed [-] (Kang 1999: ~1.9)."""
    shedding_p: float = knob(4.0, 1.0, 20.0)
    """p: sharpness of shedding suppression s = 1 - |alpha/alpha_c|^p [-]."""
    rotation_forcing_cr: float = knob(0.3, 0.0, 5.0)
    """c_r: rotation forces the wake like a transverse velocity c_r Omega D / 2 [-]."""
    wake_deflection_k: float = knob(0.5, 0.0, 5.0)
    """k_delta: wake deflection at the downstream station per unit lagged spin ratio [D]."""
    convection_cv: float = knob(0.78, 0.1, 2.0)
    """c_v: vortex convection speed / U_inf; the wake delay is tau = L / (c_v U_inf) [-]."""
    centreline_cy: float = knob(0.7, 0.0, 2.0)
    """c_y: the upstream-wake centreline follows c_y times the delayed upstream displacement [-]."""
    wake_halfwidth_bg: float = knob(1.0, 0.05, 10.0)
    """b_G: wake half-width of the proximity gate G = exp(-(Delta/b_G)^2) [D]."""
    street_forcing_kappa: float = knob(1.5, 0.0, 20.0)
    """kappa: forcing of the downstream wake oscillator by the incoming street [-]."""
    deficit_k: float = knob(0.05, 0.0, 0.9)
    """k_def: velocity deficit at the downstream station, u_d = 1 - k_def G_m [-]."""
    wake_stiffness_ck: float = knob(2.5, 0.0, 20.0)
    """C_K: wake-stiffness lift slope per D of offset (wake-induced vibration) [-]."""
    stiffness_width_bw: float = knob(1.0, 0.05, 10.0)
    """b_W: width of the wake-stiffness profile [D]."""
    stiffness_lag_n: float = knob(1.0, 0.01, 50.0)
    """n_s: wake-stiffness lag tau_s = n_s D / U_inf [-]."""
    gate_lag_n: float = knob(10.0, 0.1, 500.0)
    """n_E: vortex-street gate time constant tau_E = n_E D / U_inf [-]."""
    cancellation_beta: float = knob(1.0, 0.0, 20.0)
    """beta_c: weight of downstream-rotation cancellation of the incoming street [-]."""
    alpha_ref: float = knob(2.0, 0.01, 20.0)
    """alpha_ref: spin-ratio scale of the cancellation term [-]."""
    gate_max: float = knob(2.0, 0.0, 20.0)
    """g_max: cap of the street gate g = min(E, g_max) [-]."""
    exposure_lag_s: float = knob(3.0, 0.01, 100.0)
    """T_x: time constant of the slow wake-exposure filter m_w [s]."""
    q_max: float = knob(20.0, 1.0, 1000.0)
    """Numerical guard: |q| is clipped to q_max after each substep [-]."""
    sensor_noise_std: float = knob(0.002, 0.0, 0.5)
    """Displacement sensor noise sigma_y [D] (35 um on the rig's 17.5 mm cylinders)."""
    sensor_quant: float = knob(0.0005, 0.0, 0.1)
    """Displacement sensor quantisation step [D]; 0 disables quantisation."""
    rpm_quant: float = knob(1.0, 0.0, 100.0)
    """Encoder speed quantisation step [rpm]; 0 disables quantisation."""
    flow_on: bool = True
    """False gives still water (no fluid forces): the free-decay configuration."""
    dt_s: float = knob(0.005, 1e-4, 0.02)
    """Integrator substep [s]; the control step is substeps * dt_s (0.1 s on the rig)."""
    substeps: int = knob(20, 1, 200)
    """Integrator substeps per control step [-]."""
    dtype: str = knob("float32", choices=("float32", "float64"))
    """Floating-point precision of the plant state."""
    compile: bool = True
    """Run the control step as ahead-of-time compiled graphs (built once per machine, ~1.5 min, then cached in
    ~/.cache/marl_viv or $MARL_VIV_CACHE); False runs eager torch (slow, no start-up)."""
    kernel: str = knob("auto", choices=("auto", "simd", "package"))
    """With compile: simd = the hand-written AVX-512 control-step kernel (plant.simd; float32 on a CPU with
    AVX-512), package = the compiled graphs of dynamics.py, auto = simd where it applies, else package."""
    warmup_s: float = knob(120.0, 0.0, 3600.0)
    """Uncontrolled warm-up of the reset bank of developed limit-cycle states [s]."""
    bank_extra_s: float = knob(5.0, 0.0, 60.0)
    """The reset bank samples the developed state at a random extra 0..bank_extra_s seconds [s]."""
    bank_snapshots: int = knob(10, 1, 200)
    """Number of developed-state snapshots per parameter set in the reset bank [-]."""


RANDOMISED_FIELDS = ("fn_up_hz", "fn_down_hz", "zeta_up", "zeta_down", "u_reduced", "motor_tau_s",
                     "motor_max_rpm_up", "motor_max_rpm_down", "magnus_k", "rotation_forcing_cr", "sensor_noise_std")


# The plants around an identified fit (a plant file of python -m marl_viv.identify): env.randomise's ranges that
# ``train --plant`` and ``baseline --plant`` take for it, as factors of the fitted values. Each covers the largest
# error of the good fits over 20 random twins (benchmarks/results/identify/random-today.json: f_n 0.12 %, damping
# 5.6 %, motor lag 9.8 %, top speeds 1.8 %, Magnus slope 14.3 %, c_r 19.1 %, noise 4.7 %) and the flow speed a
# meter holds (3 %). The defaults below are for a rig nobody identified; a fit is known far better than that.
FIT_SPREAD = {"fn_up_hz": (0.99, 1.01), "fn_down_hz": (0.99, 1.01), "zeta_up": (0.8, 1.25), "zeta_down": (0.8, 1.25),
              "u_reduced": (0.97, 1.03), "motor_tau_s": (0.85, 1.15), "motor_max_rpm_up": (0.97, 1.03),
              "motor_max_rpm_down": (0.97, 1.03), "magnus_k": (0.85, 1.15), "rotation_forcing_cr": (0.8, 1.2),
              "sensor_noise_std": (0.8, 1.25)}


@dataclass
class RandomiseCfg:
    """Ranges of the per-env plant parameters, as factors [low, high] of the task's own plant value (uniform draws).

    The defaults hold the robustness set R of ``python -m marl_viv.bench robustness`` (f_n x0.9-1.1, damping x0.5-2,
    flow speed x0.9-1.1, motor lag x2, top speeds -20 %, Magnus slope and rotation forcing x0.8-1.2, sensor noise x3)
    with a margin. [1, 1] holds a parameter at its nominal value.
    """

    redraw: str = knob("never", choices=("never", "episode"))
    """never: every env keeps the task's plant (reset_plant=randomised still draws from these ranges); episode: every
    env draws a new parameter set from the pool at each episode start. The plant's state runs on into the new set
    (as a rig that drifts) unless the env restarts (env.uncontrolled_fraction, reset_plant), which then starts
    from the new set's developed uncontrolled state."""
    fn_up_hz: list = knob(None, 0.05, 20.0, factory=lambda: [0.88, 1.12])
    """Upstream natural frequency f_n,u, factor range [-]."""
    fn_down_hz: list = knob(None, 0.05, 20.0, factory=lambda: [0.88, 1.12])
    """Downstream natural frequency f_n,d, factor range [-]."""
    zeta_up: list = knob(None, 0.0, 100.0, factory=lambda: [0.4, 2.5])
    """Upstream damping ratio zeta_u, factor range [-]."""
    zeta_down: list = knob(None, 0.0, 100.0, factory=lambda: [0.4, 2.5])
    """Downstream damping ratio zeta_d, factor range [-]."""
    u_reduced: list = knob(None, 0.05, 20.0, factory=lambda: [0.88, 1.12])
    """Flow speed (reduced velocity U), factor range [-]."""
    motor_tau_s: list = knob(None, 0.05, 20.0, factory=lambda: [0.8, 2.5])
    """Motor lag (time constant), factor range [-]."""
    motor_max_rpm_up: list = knob(None, 0.05, 20.0, factory=lambda: [0.75, 1.05])
    """Upstream motor top speed, factor range [-]."""
    motor_max_rpm_down: list = knob(None, 0.05, 20.0, factory=lambda: [0.75, 1.05])
    """Downstream motor top speed, factor range [-]."""
    magnus_k: list = knob(None, 0.0, 20.0, factory=lambda: [0.75, 1.25])
    """Magnus lift slope, factor range [-]."""
    rotation_forcing_cr: list = knob(None, 0.0, 20.0, factory=lambda: [0.75, 1.25])
    """Rotation forcing of the wake c_r, factor range [-]."""
    sensor_noise_std: list = knob(None, 0.0, 100.0, factory=lambda: [1.0, 4.0])
    """Displacement sensor noise, factor range [-]."""


@dataclass
class EnvCfg:
    """The control task, shared by every view (PettingZoo, Gymnasium, rsl-rl, SB3)."""

    actuation: str = knob("fully_actuated", choices=("fully_actuated", "underactuated"))
    """fully_actuated: both motors (two agents); underactuated: upstream motor only, downstream command 0."""
    arrangement: str = knob("inline", choices=("inline", "staggered", "custom"))
    """inline: H/D = 0; staggered: H/D = 1; custom: H/D from plant.offset_over_d."""
    num_envs: int = knob(1, 1, 1_000_000)
    """Number of batched plants (first tensor dimension everywhere)."""
    episode_steps: int = knob(256, 1, 1_000_000)
    """Control steps per episode (0.1 s each); an episode ends by truncation."""
    reset_plant: str = knob("never", choices=("never", "uncontrolled", "randomised"))
    """Plant at episode start: never (runs on, as the rig), uncontrolled (developed state) or randomised."""
    uncontrolled_fraction: float = knob(0.0, 0.0, 1.0)
    """With reset_plant=never: this fraction of the batch (its first round(fraction * num_envs) envs) restarts
    every episode from the developed uncontrolled state, as a deployment does, while the others run on; training
    then sees the states a deployment starts from (not on a rig, which cannot be reset)."""
    safety_limit: float = knob(2.5, 0.05, 100.0)
    """|Y/D| above this terminates the episode (safety abort) [D]."""
    randomised_pool: int = knob(64, 1, 100_000)
    """Number of pre-warmed parameter sets drawn from env.randomise's ranges, which reset_plant=randomised and
    randomise.redraw=episode draw from (each set's developed states and uncontrolled RMS are warmed up once,
    batched)."""
    randomise: RandomiseCfg = field(default_factory=RandomiseCfg)
    """Training across plants: the ranges of the per-env plant parameters and when they are redrawn."""
    device: str = "cpu"
    """Torch device of the plant and core: cpu, cuda or cuda:N (train --device sets it with train.device; the
    rsl-rl view moves observations to the learner's device where the two differ)."""


@dataclass
class ObsCfg:
    """Observation: the last T steps of Y_u/D, Y_d/D, a_u, a_d (oldest first)."""

    history: int = knob(15, 1, 1000)
    """T, the number of past control steps in the observation."""
    include_neighbour: bool = False
    """Multi-agent: add the other cylinder's Y/D history to each agent's local observation."""
    critic_params: bool = False
    """Asymmetric actor-critic: the global state (the critic's input) also holds the plant's parameters that
    env.randomise draws, as log factors of the task's values (0 = nominal; a rig, whose values are unknown, gives
    0). The actor, and so the exported policy, never sees them."""
    clock_hz: float = knob(0.0, 0.0, 10.0)
    """A clock in the observation (actor and critic): sin and cos of 2 pi f t appended after the four blocks, t the
    time since the core's first reset [s], running on across episodes. 0 = off (the paper's observation). Set it
    to the frequency of an open-loop law that ``train.imitate_law`` clones: the actor can then carry the law
    exactly (a function of the clock) and add feedback on top; without it a clone must infer the law's phase from
    the histories, which breaks on plants that respond differently."""


@dataclass
class RewardCfg:
    """Reward r = -w_u RMS_Nw(Y_u/D) - w_d RMS_Nw(Y_d/D) - w_rate sum_i (a_i,t - a_i,t-1)^2."""

    w_u: float = knob(0.5, 0.0, 100.0)
    """Weight of the upstream RMS."""
    w_d: float = knob(0.5, 0.0, 100.0)
    """Weight of the downstream RMS."""
    window: int = knob(5, 1, 1000)
    """N_w, the sliding RMS window [control steps]."""
    w_rate: float = knob(0.0, 0.0, 100.0)
    """Weight of the command-rate penalty: w_rate * sum over the actuated motors of (a_t - a_{t-1})^2 is subtracted
    each step (commands after clipping, [-1, 1]). 0 = the paper's reward. A small weight (0.02) makes fast
    saturated switching (2-5 Hz, which calms only the upstream cylinder) a poor optimum, and costs a slow law
    (0.5 Hz) almost nothing; it also spares the motors."""
    abort_penalty: bool = True
    """On a safety abort, charge the rest of the episode at the limit: -(w_u + w_d) * safety_limit * steps left.
    Without it, ending an episode early by driving a cylinder past the limit is a way to collect less penalty."""


ALGOS = ("sb3_ppo", "ppo", "mappo", "ippo")


@dataclass
class TrainCfg:
    """The trainer. Defaults are the paper's PPO settings; each algorithm's preset (ALGO_PRESETS) overrides some."""

    algo: str = knob("ppo", choices=ALGOS)
    """sb3_ppo: SB3 PPO, the paper's protocol; ppo: rsl-rl PPO on batched envs (joint action); mappo: one actor
    per cylinder on its local observation, one critic on the global state; ippo: independent actor and critic per
    cylinder on its local observation."""
    iterations: int = knob(150, 1, 10**7)
    """Learning iterations (ppo, mappo): each collects num_steps_per_env steps from every env, then updates."""
    episodes: int = knob(200, 1, 10**7)
    """sb3_ppo: training budget in episodes of env.episode_steps (one PPO update per episode, as the paper)."""
    num_steps_per_env: int = knob(64, 1, 10**6)
    """Rollout length per env and iteration (ppo, mappo)."""
    learning_rate: float = knob(2e-4, 1e-7, 1.0)
    """Adam learning rate."""
    hidden: list = knob(None, factory=lambda: [256, 256])
    """Hidden layer sizes of actor and critic MLPs."""
    activation: str = knob("tanh", choices=("tanh", "elu", "relu"))
    """Activation of the MLPs."""
    epochs: int = knob(10, 1, 1000)
    """PPO epochs per update."""
    mini_batches: int = knob(4, 1, 10**5)
    """Mini-batches per epoch (ppo, mappo)."""
    batch_size: int = knob(128, 1, 10**7)
    """Mini-batch size (sb3_ppo)."""
    gamma: float = knob(0.99, 0.0, 1.0)
    """Discount factor."""
    lam: float = knob(0.95, 0.0, 1.0)
    """GAE lambda."""
    clip: float = knob(0.2, 0.0, 10.0)
    """PPO clip range."""
    entropy_coef: float = knob(0.01, 0.0, 10.0)
    """Entropy bonus coefficient (at the start of the run or curriculum stage, with entropy_coef_end)."""
    entropy_coef_end: Optional[float] = knob(None, 0.0, 10.0)
    """ppo, mappo, ippo: anneal the entropy bonus linearly from entropy_coef to this value over the run (over each
    curriculum stage: its episode budget); null keeps it constant. Exploring widely first and ending nearly
    deterministic makes the last training episodes behave like the deterministic deployment."""
    init_std: float = knob(1.0, 1e-3, 10.0)
    """Initial standard deviation of the Gaussian policy."""
    max_grad_norm: float = knob(0.5, 0.0, 1000.0)
    """Gradient-norm clip."""
    lr_schedule: str = knob("fixed", choices=("fixed", "adaptive"))
    """ppo, mappo, ippo: fixed learning rate, or rsl-rl's adaptive one (divided or multiplied by 1.5 per
    mini-batch when the policy's KL divergence leaves [desired_kl / 2, 2 desired_kl]; bounded to [1e-5, 1e-2])."""
    desired_kl: float = knob(0.01, 1e-6, 10.0)
    """Target KL divergence of lr_schedule=adaptive."""
    std_cap_end: Optional[float] = knob(None, 1e-3, 10.0)
    """ppo, mappo, ippo: an upper bound on the policy's standard deviation, lowered linearly from init_std to this
    value over the run (over each curriculum stage); null: no bound. Without it an entropy bonus can grow the noise
    until the stochastic policy works through its noise and the deterministic one (the deployment) does not."""
    squash_mean: bool = False
    """ppo, mappo, ippo: tanh on the actor's mean, so the deterministic command stays inside [-1, 1]. Without it a
    mean that drifts far past a bound is clipped for every sample (all noise included), its advantage signal
    vanishes and the policy stays saturated (a steady full-speed rotation, Delta ~ 0)."""
    noise_tau_s: float = knob(0.0, 0.0, 100.0)
    """ppo, mappo, ippo: correlation time of the rollout exploration noise [s]: an AR(1) (discrete Ornstein-Uhlenbeck)
    process per env and action, unit variance, so PPO's Gaussian log-probabilities are unchanged (marl_viv.algo.noise);
    0 = white noise (rsl-rl's own). Slow actuation laws (0.3-0.7 Hz) are explored far more often with tau ~ 1 s."""
    obs_normalization: bool = False
    """Empirical observation normalisation in the actor and critic (ppo, mappo)."""
    device: str = "cpu"
    """Torch device of the learner: cpu, cuda or cuda:N (train --device sets it and env.device)."""
    threads: int = knob(1, 1, 256)
    """torch CPU threads (1 avoids erratic small-MLP timings on few cores)."""
    imitate_law: Optional[str] = None
    """ppo: before the first update, fit the actor's deterministic command to a classical law by behaviour cloning
    on rollouts of the law (on randomised plants when env.randomise.redraw=episode), so PPO starts from the law.
    A name of curricula/laws/ (e.g. staggered_2stage), a path to the JSON of python -m marl_viv.baseline --json,
    or 'search' (marl_viv.baseline's quick search on this config first); null: no imitation."""
    imitate_dataset: Optional[str] = None
    """ppo: before the first update, fit the actor's deterministic command to the actions of a Minari dataset (python
    -m marl_viv.dataset: the logged rig steps of a good policy, say) by behaviour cloning; a dataset id under
    $MINARI_DATASETS_PATH or a dataset folder. Works on --rig (no surrogate rollouts). null: none."""
    imitate_steps: int = knob(4000, 1, 10**6)
    """Adam steps (mini-batches of 1024 observations) of the behaviour cloning of train.imitate_law."""
    critic_warmup: int = knob(0, 0, 10**6)
    """ppo after train.imitate_law: the first this many iterations update only the critic, the actor keeps the
    imitated law (an untrained critic's advantages would otherwise undo the imitation within tens of updates)."""
    save_interval: int = knob(10, 1, 10**7)
    """Checkpoint every this many iterations (episodes for sb3_ppo)."""
    keep_checkpoints: int = knob(3, 0, 10**6)
    """Retention: keep the newest this many checkpoints of a run (0: all of them), plus every stage's last one and
    the candidate a population stage selects; older ones are removed once the newer one is on disk. A rig run keeps
    its own crash-safe set (the newest 3 and every 25th update)."""
    eval_steps: int = knob(1000, 10, 10**6)
    """Deterministic deployment length of evaluate (the paper: 1000 steps = 100 s)."""
    judge_deployments: int = knob(3, 1, 20)
    """A warm-started rig stage's no-harm rule: rig deployments of each of its two policies (start, fine-tuned),
    interleaved; the fine-tuned one is kept only if its mean score beats the start's by two standard errors of the
    difference. One deployment of a chaotic rig spreads by several points."""


# Per-algorithm defaults, applied under the YAML files and the CLI overrides.
ALGO_PRESETS = {
    "sb3_ppo": {"env": {"num_envs": 1}, "train": {"algo": "sb3_ppo"}},
    "ppo": {"env": {"num_envs": 256}, "train": {"algo": "ppo", "learning_rate": 1e-3, "epochs": 5, "hidden": [64, 64],
                                                "entropy_coef": 0.0, "init_std": 0.5, "max_grad_norm": 1.0}},
    "ippo": {"env": {"num_envs": 256}, "train": {"algo": "ippo", "learning_rate": 1e-3, "epochs": 5, "hidden": [64, 64],
                                                 "entropy_coef": 0.0, "init_std": 0.5, "max_grad_norm": 1.0}},
    "mappo": {"env": {"num_envs": 256}, "train": {"algo": "mappo", "learning_rate": 1e-3, "epochs": 5,
                                                  "hidden": [64, 64],
                                                  "entropy_coef": 0.0, "init_std": 0.5, "max_grad_norm": 1.0}},
}


@dataclass
class Cfg:
    """Root configuration."""

    plant: PlantCfg = field(default_factory=PlantCfg)
    """The surrogate plant."""
    env: EnvCfg = field(default_factory=EnvCfg)
    """The task."""
    obs: ObsCfg = field(default_factory=ObsCfg)
    """Observations."""
    reward: RewardCfg = field(default_factory=RewardCfg)
    """Rewards."""
    train: TrainCfg = field(default_factory=TrainCfg)
    """The trainer."""
    seed: int = knob(0, 0, 2**31 - 1)
    """Base seed; env k of a batch is seeded seed + k."""


@dataclass
class FaultCfg:
    """Seeded fault injection of the device emulator (docs/rig.md); rates are per byte or per frame."""

    seed: int = knob(0, 0, 2**31 - 1)
    """Seed of the fault stream (the same seed injects the same faults at the same bytes)."""
    flip_per_byte: float = knob(0.0, 0.0, 0.5)
    """Probability of one flipped bit per byte, in both directions."""
    drop_per_frame: float = knob(0.0, 0.0, 0.5)
    """Probability that a whole frame is dropped, in both directions."""
    dup_per_frame: float = knob(0.0, 0.0, 0.5)
    """Probability that a device frame is sent twice (a replayed TLM)."""
    garbage_per_s: float = knob(0.0, 0.0, 100.0)
    """Rate of garbage bursts (1..40 random bytes, zeros included) on the device->host stream [1/s]."""


@dataclass
class RigCfg:
    """A physical rig (rigs/<name>.yaml): link, identity, calibration, safety limits and timeouts.

    Times are physical; ``time_scale`` s > 1 divides every period and timeout on the host and in the emulator
    alike (tests run the whole protocol s times faster than real time).
    """

    port: str = "emulator"
    """Serial port URL (anything serial.serial_for_url accepts: /dev/ttyACM0, /dev/serial/by-id/..., a pty path),
    or 'emulator' to start the device emulator (the surrogate behind the firmware rules) on a pseudo-terminal."""
    baud: int = knob(230400, 9600, 4_000_000)
    """Baud rate (8N1, no flow control); native USB CDC ignores it."""
    device_id: int = knob(0x56495631, 0, 2**32 - 1)
    """The device id HELLO_ACK must report; any other device is refused before anything moves."""
    time_scale: float = knob(1.0, 1.0, 50.0)
    """Speed-up of every period and timeout (1 = real time; tests use 5)."""
    control_period_s: float = knob(0.1, 0.01, 1.0)
    """Control period T [s] (10 Hz)."""
    tlm_hz: int = knob(50, 10, 500)
    """Telemetry rate requested in HELLO [Hz]."""
    wdt_ms: int = knob(250, 100, 1000)
    """Device watchdog requested in HELLO [ms]: outputs 0 and FAULT after this long without a valid command."""
    host_wdt_ms: float = knob(150.0, 50.0, 1000.0)
    """Host supervisor: a step still running this long after its wake-up is DISARMed and aborted [ms]."""
    obs_stale_ms: float = knob(50.0, 5.0, 1000.0)
    """Telemetry older than this at a tick flags the step obs_stale; 3 in a row abort the episode [ms]."""
    link_stale_ms: float = knob(200.0, 20.0, 5000.0)
    """No valid frame for this long: LINK_STALE, abort and DISARM [ms]."""
    link_down_s: float = knob(1.0, 0.1, 60.0)
    """No frame for this long (or an I/O error): LINK_DOWN, reconnect with backoff [s]."""
    reconnect_give_up_s: float = knob(300.0, 1.0, 86400.0)
    """Give up reconnecting after this long: checkpoint and exit 75 [s]."""
    fault_clear_wait_s: float = knob(10.0, 0.0, 600.0)
    """How long the host retries CLEAR_FAULT (allowed causes only) while the cause, e.g. a displacement past the
    hard limit, is still present [s]."""
    handshake_timeout_s: float = knob(5.0, 0.5, 60.0)
    """HELLO is repeated every 250 ms for up to this long (bootloader time) [s]."""
    y_um_per_d: float = knob(17500.0, 1.0, 1e7)
    """Sensor calibration: micrometres per cylinder diameter (D = 17.5 mm on the reference rig)."""
    y_offset_um: list = knob(None, factory=lambda: [0.0, 0.0])
    """Sensor zero offsets of (upstream, downstream) [um], subtracted before scaling."""
    pwm_scale: list = knob(None, factory=lambda: [1.0, 1.0])
    """Motor calibration: factor (and sign) from the policy's command to the PWM sent, per motor."""
    y_hard_um: int = knob(35000, 1, 10**7)
    """The firmware's hard displacement limit the device must report [um] (2 D; the soft limit 0.8 of it, and
    the settling threshold after a soft stop half of that, 0.8 D, sits above the uncontrolled amplitude 0.7 D)."""
    soft_limit_frac: float = knob(0.8, 0.1, 1.0)
    """Host soft limit as a fraction of y_hard: past it, abort with safety_stop and wait before re-arming."""
    firmware_min: list = knob(None, factory=lambda: [1, 0, 0])
    """The oldest firmware version (major, minor, patch) the host accepts in HELLO_ACK."""
    pwm_max: float = knob(1.0, 0.0, 1.0)
    """The PWM clamp the device must report (the firmware's own; the host cannot raise it)."""
    v_max_d_per_s: float = knob(10.0, 0.1, 1000.0)
    """Largest plausible |dY/dt| [D/s]; a faster jump between samples is a sensor spike (obs_valid = 0)."""
    baseline_rms: list = knob(None, factory=lambda: [0.0, 0.0])
    """Uncontrolled RMS of Y/D (upstream, downstream) on this rig, the reference of Delta; 0 = measure it from
    the surrogate (emulator only)."""
    fsync_every: int = knob(50, 1, 10**6)
    """fsync the step log every this many steps (and at each episode end)."""
    min_free_gib: float = knob(1.0, 0.0, 10**4)
    """Preflight: free disk space the run directory needs, rechecked each episode [GiB]."""
    emulator_faults: FaultCfg = field(default_factory=FaultCfg)
    """Fault injection of the emulator (port: emulator)."""
    plant: dict = knob(None, factory=dict)
    """A twin (port: emulator only): plant.* keys that the emulator's plant takes instead of the task's, e.g.
    {fn_up_hz: 1.40, motor_tau_s: 0.067}: a rig that departs from the nominal surrogate as a real channel does.
    Each key and value is checked like a plant.* override of the task config."""


# ----------------------------------------------------------------------------------------------------------------
# docs, validation, loading
# ----------------------------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass: ``{field_name: docstring}`` (read from its source, as tyro does).
    Cached per class: ``inspect.getsource`` parses the whole module to find a class, and ``train --help``'s text,
    built on every ``train`` start, asks for an owner class once per field (151 calls, 3.1 s on the AMD VM)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def iter_fields(cls: type, prefix: str = "") -> Iterator[tuple]:
    """Yield ``(dotted_key, dataclasses.Field, owner_class)`` for every leaf field of a config dataclass."""
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            yield from iter_fields(type(default), key + ".")
        else:
            yield key, f, cls


def all_keys(cls: type = Cfg) -> list[str]:
    """Every valid dotted key of the config class, for "Did you mean" suggestions."""
    return [k for k, _, _ in iter_fields(cls)]


def suggest(key: str, cls: type = Cfg) -> str:
    """A "Did you mean ..." clause for an unknown dotted key ('' if nothing is close)."""
    keys = all_keys(cls)
    leaf = key.rsplit(".", 1)[-1]
    close = difflib.get_close_matches(key, keys, n=1, cutoff=0.5)
    if not close:
        close = [k for k in keys if k.rsplit(".", 1)[-1] == leaf]
    if not close:
        by_leaf = {k.rsplit(".", 1)[-1]: k for k in keys}
        leaves = difflib.get_close_matches(leaf, list(by_leaf), n=1, cutoff=0.6)
        close = [by_leaf[leaves[0]]] if leaves else []
    return f" Did you mean '{close[0]}'?" if close else ""


def _range_text(meta: dict) -> str:
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    return f"a number in [{meta['lo']}, {meta['hi']}]"


def check_value(key: str, value: Any, meta: dict) -> None:
    """Raise ConfigError if ``value`` is outside the field's range or choices (a tensor is checked elementwise)."""
    choices, lo, hi = meta.get("choices"), meta.get("lo"), meta.get("hi")
    if value is None and choices is None:
        return                         # an optional field left unset
    if isinstance(value, list) and not value and (lo is not None or hi is not None):
        raise ConfigError(f"Config key '{key}' is an empty list; give at least one value.")
    if choices is not None and value not in choices:
        raise ConfigError(f"Config key '{key}' has the value {value!r}, but it must be {_range_text(meta)}. "
                          f"Fix the YAML file or the '{key}=...' override.")
    if lo is None and hi is None:
        return
    try:
        vmin, vmax = float(min(value)), float(max(value))  # per-env tensors and sequences
    except TypeError:
        vmin = vmax = float(value)
    if vmin != vmin or vmax != vmax or (lo is not None and vmin < lo) or (hi is not None and vmax > hi):
        bad = vmin if (vmin != vmin or (lo is not None and vmin < lo)) else vmax
        raise ConfigError(f"Config key '{key}' has the value {bad!r}, outside the allowed range: it must be "
                          f"{_range_text(meta)}. Check the units in the field's doc (python -m marl_viv.train "
                          f"--help) and fix the YAML file or the '{key}=...' override.")


def validate(cfg: Any, prefix: str = "") -> None:
    """Check every range-annotated field of a config dataclass instance, recursively."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            validate(value, key + ".")
        elif f.metadata:
            check_value(key, value, f.metadata)


def _friendly(err: Exception, source: str, cls: type = None) -> ConfigError:
    """Turn an omegaconf exception into a one-paragraph ConfigError."""
    cls = cls or Cfg
    key = getattr(err, "full_key", None) or "?"
    msg = str(err).splitlines()[0]
    if "not in" in msg or "Key '" in msg and "not" in msg:
        return ConfigError(f"Unknown config key '{key}' in {source}.{suggest(key, cls)} "
                           f"Run 'python -m marl_viv.train --help' for the list of keys.")
    value = getattr(err, "value", None) if hasattr(err, "value") else None
    return ConfigError(f"Config key '{key}' in {source} has an invalid value"
                       f"{'' if value is None else f' {value!r}'}: {msg}. Give a value of the field's type "
                       f"(see 'python -m marl_viv.train --help').")


def load_config(files: Sequence[str | Path] = (), overrides: Sequence[str] = (), base: Any = None,
                schema_cls: type = None, config_dir: Path = CONFIG_DIR) -> Cfg:
    """Build a validated :class:`Cfg` from YAML files (merged in order) and ``key=value`` overrides.

    Args:
        files: YAML paths, or names of files in ``configs/`` (``"fully_actuated"`` -> ``configs/fully_actuated.yaml``).
        overrides: dotted ``key=value`` strings, applied last.
        base: an optional starting config (a Cfg or a plain nested dict) instead of the defaults.
        schema_cls: the config class (default Cfg; RigCfg for rigs/*.yaml); config_dir: where bare names live.

    Raises:
        ConfigError: unknown key (with the closest valid key), wrong type, out-of-range value, missing file.
    """
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    cls = schema_cls or Cfg
    schema = OmegaConf.structured(cls)
    try:
        if base is not None:
            schema = OmegaConf.merge(schema, OmegaConf.structured(base) if dataclasses.is_dataclass(base) else base)
    except OmegaConfBaseException as err:
        raise _friendly(err, "the base config", cls) from None
    import yaml

    for f in files:
        path = resolve_config_path(f, config_dir)
        try:
            schema = OmegaConf.merge(schema, OmegaConf.load(path))
        except OmegaConfBaseException as err:
            raise _friendly(err, str(path), cls) from None
        except yaml.YAMLError as err:
            raise ConfigError(f"{path} is not valid YAML ({' '.join(str(err).split())}). Fix the line it names; "
                              f"the shipped files in {config_dir} show the format.") from None
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"The override {item!r} is not of the form key=value (for example plant.u_reduced=7)."
                              f"{suggest(item, cls)}")
        key, value = item.split("=", 1)
        try:
            schema = OmegaConf.merge(schema, OmegaConf.from_dotlist([f"{key}={value}"]))
        except OmegaConfBaseException as err:
            raise _friendly(err, f"the override '{item}'", cls) from None
        except yaml.YAMLError:
            raise ConfigError(f"The override '{item}': the value {value!r} of '{key}' is not valid YAML. Allowed: a "
                              f"number, a word, true/false, or a closed list such as [64,64]; quote the whole "
                              f"argument in the shell if it has spaces or brackets.") from None
    cfg = OmegaConf.to_object(schema)
    validate(cfg)
    if isinstance(cfg, Cfg):
        check_randomise(cfg)
        check_imitation(cfg)
    return cfg


def law_path(spec: str) -> Path | None:
    """The JSON file of a ``train.imitate_law`` value (a path, or a name of curricula/laws/); None for 'search'."""
    if spec == "search":
        return None
    path = Path(spec)
    return path if path.suffix == ".json" and path.exists() else LAWS_DIR / f"{spec}.json"


def check_imitation(cfg: Cfg) -> None:
    """``train.imitate_law`` names a law that exists, and the algorithm is one that can imitate it (ppo)."""
    spec, data = cfg.train.imitate_law, cfg.train.imitate_dataset
    if spec is not None and data is not None:
        raise ConfigError(f"train.imitate_law = {spec!r} and train.imitate_dataset = {data!r}: the actor imitates one "
                          f"teacher. Set one of them to null.")
    if data is not None and cfg.train.algo != "ppo":
        raise ConfigError(f"train.imitate_dataset = {data!r} with train.algo = {cfg.train.algo!r}: behaviour cloning "
                          f"warm-starts the one joint actor of ppo. Use --algo ppo, or set train.imitate_dataset=null.")
    if spec is None:
        return
    if cfg.train.algo != "ppo":
        raise ConfigError(f"train.imitate_law = {spec!r} with train.algo = {cfg.train.algo!r}: behaviour cloning of a "
                          f"classical law warm-starts the one actor of ppo (the underactuated task). Use --algo ppo, "
                          f"or set train.imitate_law=null.")
    path = law_path(spec)
    if path is not None and path.exists():
        import json

        try:
            data = json.loads(path.read_text())
            law = data.get("best", data)
            ok = isinstance(law, dict) and {"family", "params"} <= set(law)
        except (OSError, ValueError, AttributeError):
            ok = False
        if not ok:
            raise ConfigError(f"train.imitate_law = {spec!r}: {path} is not a law of marl_viv.baseline (it needs "
                              f"'family', 'wave' and 'params', under 'best' or at the top). Give the output of "
                              f"'python -m marl_viv.baseline --config TASK --json' saved to a .json file.")
        check_clock(cfg, law, f"train.imitate_law = {spec!r}")
    if path is not None and not path.exists():
        avail = sorted(p.stem for p in LAWS_DIR.glob("*.json"))
        raise ConfigError(f"train.imitate_law = {spec!r} is neither a JSON file nor a law of curricula/laws/ "
                          f"(available: {', '.join(avail) or 'none'}), nor 'search'. Give one of those, or the "
                          f"output of 'python -m marl_viv.baseline --config TASK --json' saved as a .json file.")


CLOCK_TOLERANCE = 0.002     # obs.clock_hz vs the cloned law's frequency: at 0.6 Hz, 0.07 cycles of drift in 60 s


def check_clock(cfg: Cfg, law: dict, where: str) -> None:
    """With ``obs.clock_hz`` on, the law ``where`` names (marl_viv.baseline's form) is open-loop at that frequency
    (ConfigError otherwise): the clock exists to carry that law."""
    hz = cfg.obs.clock_hz
    if hz <= 0:
        return
    try:
        law_hz = float(law["params"]["freq_hz_0"]) if law.get("family") == "open_loop" else None
    except (KeyError, TypeError, ValueError):
        law_hz = None
    if law_hz is not None and abs(law_hz / hz - 1) <= CLOCK_TOLERANCE:
        return
    what = f"an open-loop law at {law_hz:.4g} Hz" if law_hz is not None else "not an open-loop law"
    fix = (f"set obs.clock_hz={law_hz:.4g}, or obs.clock_hz=0" if law_hz is not None
           else "clone an open-loop law, or set obs.clock_hz=0")
    raise ConfigError(f"obs.clock_hz = {hz:g} with {where}, {what}: the clock is there to carry an open-loop law, "
                      f"so it runs at that law's first frequency (within {CLOCK_TOLERANCE:.1%}). Allowed: 0 (off) "
                      f"or the law's frequency. Likely fix: {fix}.")


def check_randomise(cfg: Cfg) -> None:
    """Each ``env.randomise`` range is [low, high] with low <= high, and both ends give plant values the plant
    field allows (ConfigError naming the key, the range, the plant values and the allowed range)."""
    meta = {f.name: f.metadata for f in dataclasses.fields(PlantCfg)}
    for name in RANDOMISED_FIELDS:
        key, rng = f"env.randomise.{name}", getattr(cfg.env.randomise, name)
        if len(rng) != 2 or float(rng[0]) > float(rng[1]):
            raise ConfigError(f"Config key '{key}' is {rng!r}, but it must be a range [low, high] of two factors of "
                              f"the nominal plant value with low <= high (e.g. [0.9, 1.1]; [1, 1] holds it at "
                              f"nominal). Fix the YAML file or the '{key}=[low,high]' override.")
        nominal = float(getattr(cfg.plant, name))
        ends = [nominal * float(v) for v in rng]
        try:
            check_value(f"plant.{name}", ends, meta[name])
        except ConfigError:
            raise ConfigError(f"Config key '{key}' = {list(rng)} gives plant.{name} from {ends[0]:g} to {ends[1]:g} "
                              f"(nominal {nominal:g}), outside what the plant allows: {_range_text(meta[name])}. "
                              f"Narrow the range.") from None


def resolve_config_path(name: str | Path, config_dir: Path = CONFIG_DIR) -> Path:
    """A YAML path from a file path or a bare name of a file in ``configs/``; ConfigError lists the choices."""
    path = Path(name)
    if path.suffix in (".yaml", ".yml") and path.exists():
        return path
    cand = config_dir / f"{name}.yaml"
    if cand.exists():
        return cand
    avail = sorted(p.stem for p in config_dir.glob("*.yaml"))
    close = difflib.get_close_matches(str(name), avail, n=1)
    raise ConfigError(f"No config file {str(name)!r}: it is neither a YAML path nor a name in {config_dir.name}/. "
                      f"Available: {', '.join(avail) or '(none)'}.{f' Did you mean {close[0]!r}?' if close else ''}")


def to_yaml(cfg: Any) -> str:
    """The resolved config as YAML text (for run directories)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_yaml(OmegaConf.structured(cfg))


RIG_DIR = shipped_dir("rigs")


# Random twins (``--rig random:SEED``): factor ranges [low, high] of the nominal plant value, drawn log-uniformly
# (a rig nobody shaped for the model: damping several times off, a slower motor, a weaker wake coupling)
TWIN_PRIORS = {"fn_up_hz": (0.85, 1.15), "fn_down_hz": (0.85, 1.15), "zeta_up": (1 / 3, 3.0),
               "zeta_down": (1 / 3, 3.0), "motor_tau_s": (0.5, 2.5), "motor_max_rpm_up": (0.7, 1.1),
               "motor_max_rpm_down": (0.7, 1.1), "magnus_k": (0.5, 1.5), "rotation_forcing_cr": (0.5, 1.5),
               "sensor_noise_std": (1.0, 4.0), "u_reduced": (0.95, 1.05)}
RANDOM_TWIN = "random:"


def random_twin(seed: int) -> dict:
    """The plant overrides of random twin ``seed``: each field of TWIN_PRIORS drawn log-uniformly in its factor
    range times the nominal value, 4 significant digits; the same seed gives the same twin on any machine."""
    import numpy as np

    g, nominal = np.random.default_rng([seed, 7877]), PlantCfg()
    out = {}
    for name, (lo, hi) in TWIN_PRIORS.items():
        f = float(np.exp(g.uniform(np.log(lo), np.log(hi))))
        out[name] = float(f"{getattr(nominal, name) * f:.4g}")
    return out


def random_twin_seed(name: str | Path) -> int | None:
    """The seed of a ``random:SEED`` rig name (None for any other name); ConfigError for a malformed one."""
    text = str(name)
    if not text.startswith(RANDOM_TWIN):
        return None
    tail = text[len(RANDOM_TWIN):]
    if not tail.isdigit():
        raise ConfigError(f"Rig {text!r}: a random twin is named random:SEED with SEED a whole number >= 0 (e.g. "
                          f"random:3); it is the device emulator with plant parameters drawn from TWIN_PRIORS.")
    return int(tail)


def twin_yaml(seed: int) -> str:
    """The rig file of random twin ``seed``: rigs/emulator.yaml with the drawn ``plant:`` section."""
    nominal = PlantCfg()
    lines = [f"# Random twin {seed} (python -m marl_viv.rig twin --seed {seed}; --rig random:{seed} is the same rig):",
             "# the device emulator running a plant drawn from marl_viv.config.TWIN_PRIORS.",
             *[ln for ln in (RIG_DIR / "emulator.yaml").read_text().splitlines() if not ln.startswith("#")],
             "plant:"]
    for k, v in random_twin(seed).items():
        ref = getattr(nominal, k)
        lines.append(f"  {k + ':':22s}{v!r:10s}  # nominal {ref:g} (x{v / ref:.2f})")
    return "\n".join(lines) + "\n"


def load_rig_config(name: str | Path, overrides: Sequence[str] = ()) -> RigCfg:
    """A validated :class:`RigCfg` from ``rigs/<name>.yaml`` (or a YAML path, or ``random:SEED``: a random twin)
    and ``key=value`` overrides."""
    seed = random_twin_seed(name)
    if seed is not None:
        rig = load_config(files=["emulator"], overrides=overrides, schema_cls=RigCfg, config_dir=RIG_DIR)
        if rig.plant:
            raise ConfigError(f"Rig {str(name)!r} with plant overrides {sorted(rig.plant)}: a random twin's plant is "
                              f"its seed's draw. Write it to a file (python -m marl_viv.rig twin --seed {seed} --out "
                              f"FILE), edit that and pass --rig FILE.")
        rig.plant = random_twin(seed)
        twin_plant(PlantCfg(), rig)
        return rig
    rig = load_config(files=[name], overrides=overrides, schema_cls=RigCfg, config_dir=RIG_DIR)
    if rig.plant:
        if rig.port != "emulator":
            raise ConfigError(f"The rig {str(name)!r} sets plant: {sorted(rig.plant)}, but its port is {rig.port!r}: "
                              f"only the device emulator simulates a plant. Drop the plant: section, or use port: "
                              f"emulator for a twin.")
        twin_plant(PlantCfg(), rig)          # every key and value checked now, before anything runs
    return rig


def twin_plant(plant: PlantCfg, rig: RigCfg) -> PlantCfg:
    """``plant`` with the rig file's ``plant:`` overrides (a twin); ConfigError names a bad key or value."""
    if not rig.plant:
        return plant
    dotlist = [f"plant.{k}={v}" for k, v in rig.plant.items()]
    try:
        twin = load_config(overrides=dotlist).plant
    except ConfigError as err:
        raise ConfigError(f"The rig's plant: section (a twin): {err}") from None
    return dataclasses.replace(plant, **{k: getattr(twin, k) for k in rig.plant})
