"""Exceptions raised by marl_viv.

Every user-facing error is one paragraph that names the key, the bad value, what is allowed and the likely fix
(the project's rule for user errors). They subclass builtins so that callers can catch them generically
(python-control's pattern).
Command-line entry points catch :class:`MarlVivError` and print its message without a traceback.
"""

from __future__ import annotations


class MarlVivError(Exception):
    """Base class of every error that marl_viv raises on purpose."""


class ConfigError(MarlVivError, ValueError):
    """A configuration key, value or file is invalid (unknown key, wrong type, out of range)."""


class ActionError(MarlVivError, ValueError):
    """An action has the wrong shape, a NaN, or a missing agent key."""


class RigError(MarlVivError, RuntimeError):
    """The physical rig or its link refused to work safely (wrong device, protocol, link down)."""


class LinkDown(RigError):
    """The serial link failed (I/O error, write timeout, disconnect): the rig loop reconnects."""


class RigLost(RigError):
    """Reconnecting failed for ``rig.reconnect_give_up_s``: a rig run checkpoints and exits 75."""

    exit_code = 75


class DiskError(RigError):
    """The step log cannot be written (ENOSPC, EIO): the rig was DISARMed first; a rig run exits 74."""

    exit_code = 74
