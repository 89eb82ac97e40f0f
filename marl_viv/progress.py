"""What long work says while it runs: first-run builds, training progress per stage, study trials.

- :func:`announce`: one line on stderr (a build, what and why, and roughly how long), so stdout stays clean for
  ``--json`` output; silent with ``--quiet`` (:func:`set_quiet`, or ``MARL_VIV_QUIET=1``).
- :class:`StageProgress`: a tqdm bar per training stage with the paper's figures in its postfix (reward, Delta_u,
  Delta_d, the upstream motor's dominant frequency) and an ETA when stdout is a terminal; plain lines (every
  iteration in short stages, about every 5 % of long ones, and always the last) when it is not; one summary line
  when the stage ends. ``--quiet`` keeps only the summary lines.
"""

from __future__ import annotations

import os
import sys
import time

_QUIET = [os.environ.get("MARL_VIV_QUIET", "") not in ("", "0")]


def set_quiet(quiet: bool) -> None:
    """Silence announcements and progress lines (summary lines stay)."""
    _QUIET[0] = bool(quiet)
    os.environ["MARL_VIV_QUIET"] = "1" if quiet else "0"      # subprocesses (study trials, workers) follow


def quiet() -> bool:
    """True when progress output is silenced."""
    return _QUIET[0]


def announce(message: str) -> None:
    """One line on stderr, unless quiet."""
    if not _QUIET[0]:
        print(f"marl_viv: {message}", file=sys.stderr, flush=True)


def figures(log: dict) -> str:
    """The paper's diagnostics of the last finished episodes, as a short text."""
    def pct(key):
        v = log.get(key)
        return "  n/a" if v is None else f"{100 * v:5.1f}"
    freq = log.get("VIV/freq_hz_upstream")
    return (f"reward {log.get('VIV/reward', float('nan')):8.2f}  Delta_u {pct('VIV/delta_upstream')}%  "
            f"Delta_d {pct('VIV/delta_downstream')}%  f_u {'n/a' if freq is None else f'{freq:.2f}'} Hz")


class StageProgress:
    """Progress of one stage of ``total`` units (iterations, or episodes per env).

    Args:
        name: the bar's label; total: units in the stage; start: units already done (a resumed stage).
        unit: "it" or "episode"; stream: where it writes (default stdout).
    """

    def __init__(self, name: str, total: int, start: int = 0, unit: str = "it", stream=None):
        self.name, self.total, self.unit = name, max(int(total), 1), unit
        self.stream = stream or sys.stdout
        self.done, self.start, self.t0 = start, start, time.time()
        self.every = max(1, self.total // 20)
        self.last_line = None
        self.bar = None
        if not _QUIET[0] and getattr(self.stream, "isatty", lambda: False)():
            import shutil

            from tqdm import tqdm

            # a fresh pseudo-terminal may report 0 x 0, where tqdm would hide its bar (position >= rows)
            size = shutil.get_terminal_size()
            self.bar = tqdm(total=self.total, initial=start, desc=name, unit=unit, file=self.stream,
                            ncols=size.columns or 120, nrows=size.lines or 24, leave=True)

    def update(self, done: int, log: dict, line: str) -> None:
        """``done`` units finished; ``log``: the trainer's last log (VIV/... means); ``line``: the plain text line.

        A terminal gets the bar (figures in the postfix); otherwise ``line`` is printed for the first units, every
        ~5 % of the stage and at its end, once per unit.
        """
        step, self.done = done - self.done, done
        if self.bar is not None:
            self.bar.update(step)
            self.bar.set_postfix_str(figures(log), refresh=False)
            return
        due = done - self.start <= 2 or done % self.every == 0 or done >= self.total
        if _QUIET[0] or not due or done == self.last_line:
            return
        self.last_line = done
        print(line, file=self.stream, flush=True)

    def close(self, log: dict, what: str = "") -> None:
        """End the stage with one summary line (also when quiet)."""
        if self.bar is not None:
            self.bar.close()
        print(f"{self.name}: {self.done} {self.unit}s in {time.time() - self.t0:.0f} s; {figures(log)}"
              + (f"; {what}" if what else ""), file=self.stream, flush=True)
