"""The hold loop: while the learner updates, the rig keeps its 10 Hz loop with the safe action on its own thread.

Every held tick is logged (kind ``hold``) and never enters a training batch; the rig is never uncontrolled. An
error of the hold thread (a lost link, a failed log write) is raised in the trainer's thread when the hold ends.
"""

from __future__ import annotations

import threading
from typing import Callable


class HoldLoop:
    """A context manager that calls ``tick()`` under ``lock`` on a thread until it exits.

    Args:
        tick: one safe tick (the plant's step with the safe action); lock: the loop lock the agent's steps take too;
        enter / leave: called in the caller's thread before the thread starts and after it stopped (the plant
            switches its physical episode there).
    """

    def __init__(self, tick: Callable[[], object], lock, enter: Callable[[], None], leave: Callable[[], None]):
        self.tick, self.lock, self.enter, self.leave = tick, lock, enter, leave
        self._stop = threading.Event()
        self._errors: list[BaseException] = []
        self._thread = None

    def _loop(self) -> None:
        try:
            while not self._stop.is_set():
                with self.lock:
                    self.tick()
        except BaseException as err:   # surfaced to the trainer's thread in __exit__
            self._errors.append(err)

    def __enter__(self) -> "HoldLoop":
        if self._thread is not None:     # already holding (RigPlant.idle): the block adopts the running hold
            return self
        self.enter()
        self._thread = threading.Thread(target=self._loop, name="rig-hold", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> bool:
        self._stop.set()
        self._thread.join()
        self.leave()
        if self._errors:
            raise self._errors[0]
        return False


__all__ = ["HoldLoop"]
