"""``python -m marl_viv.bench robustness RUN``: how far from its plant a trained policy still works.

Moves one plant parameter at a time away from the run's own plant (``DEPARTURES``: natural frequencies +-5 and
+-10 %, damping ratios x0.5 and x2, flow speed +-5 and +-10 %, motor lag x2 and x3, top speeds -10 and -20 %,
deadband 0.05 and 0.1, Magnus slope and rotation forcing +-20 and +-40 %, sensor noise x2 and x5; or
``--values plant.KEY=V1,V2``) and deploys the run's deterministic policy on each from 8 developed starts, 100 s,
scored by the run's reward weights (:func:`marl_viv.envs.rollout.validate`). Beside them it prints the worst and mean
score over the robustness set R (:data:`marl_viv.envs.rollout.ROBUST_SET`) for the policy and for the task's best
classical law (``--law FILE``, or searched by :mod:`marl_viv.baseline`) in the same run.
"""

from __future__ import annotations

import copy
from pathlib import Path

from marl_viv.classical import laws
from marl_viv.config import load_config
from marl_viv.envs.rollout import validate, validate_robust
from marl_viv.errors import ConfigError
from marl_viv.training.runner import load_run

# relative factors of the run's plant value, or ("abs", values) where the nominal value is 0
DEPARTURES = {"fn_up_hz": (0.9, 0.95, 1.05, 1.1), "fn_down_hz": (0.9, 0.95, 1.05, 1.1), "zeta_up": (0.5, 2.0),
              "zeta_down": (0.5, 2.0), "u_reduced": (0.9, 0.95, 1.05, 1.1), "motor_tau_s": (2.0, 3.0),
              "motor_max_rpm_up": (0.9, 0.8), "motor_max_rpm_down": (0.9, 0.8),
              "motor_deadband": ("abs", (0.05, 0.1)), "magnus_k": (0.6, 0.8, 1.2, 1.4),
              "rotation_forcing_cr": (0.6, 0.8, 1.2, 1.4), "sensor_noise_std": (2.0, 5.0)}
STEPS = 1000


def departures(plant, values: list[str]) -> list[tuple[str, float]]:
    """(key, value) pairs to deploy on: ``values`` (``plant.KEY=V1,V2``, absolute) or DEPARTURES of ``plant``."""
    if not values:
        out = []
        for key, spec in DEPARTURES.items():
            nominal = getattr(plant, key)
            vals = spec[1] if spec[0] == "abs" else [nominal * f for f in spec]
            out += [(key, round(float(v), 6)) for v in vals]
        return out
    out = []
    for item in values:
        key, _, text = item.partition("=")
        if not key.startswith("plant.") or not text:
            raise ConfigError(f"--values {item!r}: give plant.KEY=V1,V2,... (absolute values of one plant key, e.g. "
                              f"plant.fn_up_hz=1.28,1.42).")
        try:
            vals = [float(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise ConfigError(f"--values {item!r}: {text!r} is not a comma-separated list of numbers. Give e.g. "
                              f"{key}=1.28,1.42.") from None
        for v in vals:        # the typed config checks the key (with "Did you mean") and each value's range
            load_config(overrides=[f"{key}={v}"])
        out += [(key[len("plant."):], v) for v in vals]
    return out


def best_law(cfg, law_file: str | None, log=print) -> dict:
    """The task's best classical law: from ``law_file`` (the JSON of ``python -m marl_viv.baseline --json`` or a
    bench's ``baseline-<task>.json``: its ``best``), else searched on ``cfg`` by :mod:`marl_viv.baseline` (quick)."""
    import json

    if law_file is None:
        log("searching the task's best classical law (marl_viv.baseline, quick budget) ...")
        return laws.best_laws(cfg, "quick", log=lambda *a: None)[0]
    path = Path(law_file)
    try:
        found = json.loads(path.read_text()).get("best")
    except (OSError, ValueError, AttributeError) as err:
        raise ConfigError(f"--law {law_file!r} cannot be read as JSON ({type(err).__name__}: {err}). Give the "
                          f"output of 'python -m marl_viv.baseline --config TASK --json' saved to a file, or a "
                          f"bench's baseline-<task>.json; or leave --law out to search the law.") from None
    laws.check_law(cfg, found, f"--law {law_file!r}")      # checked now, before any deployment
    return found


def robust_figures(cfg, act, law: dict) -> dict:
    """The robust score over R of ``act`` and of ``law`` (:func:`marl_viv.envs.rollout.validate_robust`), same run."""
    fam, theta = laws.law_of(law)
    pol, ref = validate_robust(cfg, act, STEPS), validate_robust(cfg, laws.law_policy(fam, theta), STEPS)
    return {"robust_worst": pol["worst"], "robust_mean": pol["mean"], "robust_worst_condition": pol["worst_condition"],
            "baseline_robust_worst": ref["worst"], "baseline_robust_mean": ref["mean"],
            "baseline_robust_worst_condition": ref["worst_condition"], "baseline_law": law.get("law"),
            "robust_rows": [{**p, **{"baseline_" + k: q[k] for k in ("score", "delta_u", "delta_d")}}
                            for p, q in zip(pol["rows"], ref["rows"])]}


def run(run_dir: Path, values: list[str], log=print, law_file: str | None = None) -> dict:
    """Deploy ``run_dir``'s policy on its own plant and on each departure, and over R beside the best law."""
    cfg, tr = load_run(Path(run_dir))
    act = tr.core_policy()
    todo = departures(cfg.plant, values)      # before any deployment: a bad --values or --law loses nothing
    law = best_law(cfg, law_file, log) if law_file is not None else None

    def one(c) -> dict:
        r = validate(c, act, STEPS)
        return {"delta_u": round(r["delta_u"], 4), "delta_d": round(r["delta_d"], 4), "score": round(r["score"], 2)}

    nominal = one(cfg)
    log(f"the run's own plant: Delta {100 * nominal['delta_u']:.1f} / {100 * nominal['delta_d']:.1f} %, score "
        f"{nominal['score']:.1f}")
    rows = []
    for key, v in todo:
        c = copy.deepcopy(cfg)
        setattr(c.plant, key, v)
        base = getattr(cfg.plant, key)
        row = {"param": key, "value": v, "nominal": base, "rel": round(v / base - 1, 4) if base else None, **one(c)}
        row["score_change"] = round(row["score"] - nominal["score"], 2)
        rows.append(row)
        rel = f"{100 * row['rel']:+.0f} %" if base else f"{v:g} (nominal {base:g})"
        log(f"{key:20s} {v:10.5g} ({rel}): Delta {100 * row['delta_u']:.1f} / {100 * row['delta_d']:.1f} %, score "
            f"{row['score']:.1f} ({row['score_change']:+.1f})")
    worst = min(rows, key=lambda r: r["score"])
    law = law or best_law(cfg, None, log)
    rob = robust_figures(cfg, act, law)
    log(f"robustness set R ({len(rob['robust_rows'])} conditions), score of the policy | of the best law "
        f"({rob['baseline_law']}):")
    for r in rob["robust_rows"]:
        log(f"  {r['condition']:22s} {r['score']:7.1f} | {r['baseline_score']:7.1f}")
    log(f"over R: policy worst {rob['robust_worst']:.1f} ({rob['robust_worst_condition']}), mean "
        f"{rob['robust_mean']:.1f}; best law worst {rob['baseline_robust_worst']:.1f} "
        f"({rob['baseline_robust_worst_condition']}), mean {rob['baseline_robust_mean']:.1f}")
    return {"run": str(run_dir), "steps": STEPS, "starts": 8, "nominal": nominal, "departures": rows,
            "worst": {"param": worst["param"], "value": worst["value"], "score": worst["score"],
                      "score_change": worst["score_change"]}, **rob}
