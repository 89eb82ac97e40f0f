"""``python -m marl_viv.bench robustness RUN``: how far from its plant a trained policy still works.

A policy trained on the surrogate meets a rig that differs from it. Before spending channel time, this bench moves
one plant parameter at a time away from the run's own plant (its config's ``plant`` section) and deploys the run's
deterministic policy on each such surrogate from 8 developed uncontrolled starts at once, 1000 steps (100 s), as
the population validator of the trainers does (:func:`marl_viv.evaluate.validate`): Delta of each cylinder over the
last 40 s against that plant's own uncontrolled RMS, and the score of the run's reward weights.

The default departures (``DEPARTURES``) are those a re-assembled or different channel plausibly shows: natural
frequencies +-5 and +-10 %, damping ratios halved and doubled, the flow speed +-5 and +-10 %, a motor lag of 2 and 3
times, top speeds -10 and -20 %, a deadband of 0.05 and 0.1, Magnus slope and rotation forcing +-20 and +-40 %, and
2 and 5 times the sensor noise. ``--values plant.KEY=V1,V2`` replaces them by absolute values (each checked by the
typed config). Where a departure costs the policy little, a policy pre-trained on the nominal surrogate transfers
to such a rig as it is, and identifying the rig first cannot shorten its rig stage.
"""

from __future__ import annotations

import copy
from pathlib import Path

from marl_viv.errors import ConfigError

# relative factors of the run's plant value, or ("abs", values) where the nominal value is 0
DEPARTURES = {"fn_up_hz": (0.9, 0.95, 1.05, 1.1), "fn_down_hz": (0.9, 0.95, 1.05, 1.1), "zeta_up": (0.5, 2.0),
              "zeta_down": (0.5, 2.0), "u_reduced": (0.9, 0.95, 1.05, 1.1), "motor_tau_s": (2.0, 3.0),
              "motor_max_rpm_up": (0.9, 0.8), "motor_max_rpm_down": (0.9, 0.8),
              "motor_deadband": ("abs", (0.05, 0.1)), "magnus_k": (0.6, 0.8, 1.2, 1.4),
              "rotation_forcing_cr": (0.6, 0.8, 1.2, 1.4), "sensor_noise_std": (2.0, 5.0)}
STEPS = 1000


def departures(plant, values: list[str]) -> list[tuple[str, float]]:
    """(key, value) pairs to deploy on: ``values`` (``plant.KEY=V1,V2``, absolute) or DEPARTURES of ``plant``."""
    from marl_viv.config import load_config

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


def run(run_dir: Path, values: list[str], log=print) -> dict:
    """Deploy ``run_dir``'s policy on its own plant and on each departure; the bench's JSON."""
    from marl_viv.evaluate import validate
    from marl_viv.runner import load_run

    cfg, tr = load_run(Path(run_dir))
    act = tr.core_policy()
    todo = departures(cfg.plant, values)      # before any deployment: a bad --values loses nothing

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
    return {"run": str(run_dir), "steps": STEPS, "starts": 8, "nominal": nominal, "departures": rows,
            "worst": {"param": worst["param"], "value": worst["value"], "score": worst["score"],
                      "score_change": worst["score_change"]}}
