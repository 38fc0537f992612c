"""An agent's place in the operating system's scheduler: real-time priority, on request.

On a machine whose cores other work keeps busy, an agent that sleeps until its
next sample wakes when the scheduler gives it a core: milliseconds late under
load, a deadline missed. A real-time controller runs under a real-time policy
instead: with ``--realtime-priority N`` an agent runs under ``SCHED_FIFO`` at
priority N (1-99), so that it preempts ordinary work the moment its sample is
due, and runs until it sleeps again. The call comes after the scenario is built
and before the transport opens, so the transport's threads, made when it opens,
inherit the policy (their messages are as urgent as the sample) and the start's
seconds of imports and building do not. Linux keeps 5 % of each second for
ordinary work whatever real-time tasks do (``/proc/sys/kernel/sched_rt_runtime_us``),
and an agent sleeps between samples: it never spins.

>>> valid_priority("10")
10
"""

from __future__ import annotations

import os

from .errors import AgentError

LOWEST, HIGHEST = 1, 99  #: SCHED_FIFO's priorities on Linux


class SchedulingError(AgentError):
    """The real-time priority asked for cannot be had here (the message says why and what would grant it)."""


def valid_priority(text: str) -> int:
    """``text`` as a SCHED_FIFO priority.

    Raises:
        ValueError: not an integer from 1 to 99.
    """
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"expected an integer priority {LOWEST}-{HIGHEST}, got {text!r}") from None
    if not LOWEST <= value <= HIGHEST:
        raise ValueError(f"expected an integer priority {LOWEST}-{HIGHEST}, got {text!r}")
    return value


def use_realtime_priority(priority: int) -> None:
    """Run this thread (and the threads it starts from now on) under ``SCHED_FIFO`` at ``priority``.

    Raises:
        SchedulingError: the system has no SCHED_FIFO, or this process may not use it.
    """
    if not hasattr(os, "sched_setscheduler"):
        raise SchedulingError("--realtime-priority needs Linux's SCHED_FIFO, which this system lacks")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise SchedulingError(
            f"cannot run at real-time priority {priority}: not permitted (it needs root, CAP_SYS_NICE, or an "
            "rtprio limit for this user in /etc/security/limits.conf)"
        ) from None
    except OSError as error:
        raise SchedulingError(f"cannot run at real-time priority {priority}: {error.strerror}") from None


def current_policy() -> str:
    """This thread's policy, as ``"SCHED_FIFO 10"`` or ``"SCHED_OTHER"`` (a status says it)."""
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    policy = os.sched_getscheduler(0)
    if policy == os.SCHED_FIFO:
        return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
    names = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_BATCH", "SCHED_IDLE", "SCHED_RR") if hasattr(os, n)}
    return names.get(policy, str(policy))
