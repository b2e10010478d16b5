"""The realtime profile of the bench and its nodes: a real-time scheduling policy, the cores, the
garbage collector and locked memory (docs/hil.md "Running against the real rig").

What :func:`apply` does to the calling thread (and, in a process's main thread, to the process):

- ``SCHED_FIFO`` at a documented priority: the clock master above the nodes
  (:data:`BENCH_PRIORITY` > :data:`RIG_PRIORITY` > :data:`CONTROLLER_PRIORITY`). Threads started
  afterwards inherit it, so the profile is applied before any zenoh session or rerun stream is
  opened; a thread that writes files lowers itself again (:func:`lower_this_thread`), a writer
  thread of the bench to nice :data:`WRITER_NICE` (see there);
- the interpreter's switch interval (:data:`SWITCH_INTERVAL_S`): how long a step's thread waits
  for the interpreter's lock (GIL) that a writer thread holds;
- optional CPU affinity (``--cpus``), inherited the same way;
- a guard: ``RLIMIT_RTTIME`` (:data:`RTTIME_SOFT_S`, :data:`RTTIME_HARD_S`), so that a real-time
  thread that computes without ever blocking is stopped by the kernel instead of starving the
  machine (a bug must not lock up a lab PC);
- the memory locked (``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)``) where the process may
  lock without a limit (root, ``CAP_IPC_LOCK`` or an unlimited ``RLIMIT_MEMLOCK``); elsewhere it
  is left unlocked and :class:`Applied` says why (a locked process over its limit would fail
  its next allocation);
- the garbage collector: :class:`GcPacer` freezes what start-up allocated, keeps the collector
  off inside a step and collects in the slack between steps.
- zenoh's runtime (:data:`ZENOH_RUNTIME`, its ``ZENOH_RUNTIME`` variable, unless the
  environment sets one): one receiving worker thread instead of two, so that a frame on its way
  wakes fewer threads. zenoh reads it when a process opens its first session: a node inherits it
  from the bench, and :func:`apply` comes before any session.

Without the privilege :func:`missing_privilege` is one line naming what is missing and how to
grant it; :func:`apply` raises it as a :class:`protocol.errors.ConfigError` (exit 2), never a
silent fallback.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import ctypes.util
import gc
import os
import resource
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from protocol.argparsing import bounded_int
from protocol.errors import ConfigError

#: SCHED_FIFO priorities (1..99): the bench's clock above the rig above the controller, all
#: below the kernel's own threaded interrupts (50 by default on PREEMPT_RT) only where that
#: matters: on a stock kernel nothing else of the lab PC runs real-time.
BENCH_PRIORITY = 60
RIG_PRIORITY = 55
CONTROLLER_PRIORITY = 50
ROLE_PRIORITY = {"bench": BENCH_PRIORITY, "rig": RIG_PRIORITY, "controller": CONTROLLER_PRIORITY}
#: RLIMIT_RTTIME: CPU time a real-time thread may use without one blocking call (SIGXCPU at the
#: soft limit, SIGKILL at the hard one). A step of the bench or a node is well under 10 ms.
RTTIME_SOFT_S = 1.0
RTTIME_HARD_S = 2.0
#: A writer thread of a real-time process (the recorder's CAN log and rerun stream) runs
#: SCHED_OTHER, so it never runs ahead of a step; at nice -20 an ordinary process of the machine
#: (a busy loop at nice 0) almost never preempts it, because a writer preempted while it holds
#: the GIL stalls the step's thread that wants the lock next: a 30-minute soak under two busy
#: loops had BenchSync 8-28 ms late 16 times, each at a flush of the rerun rows.
WRITER_NICE = -20
#: The interpreter's switch interval under the profile (default 5 ms): a thread that wants the
#: GIL asks its holder to drop it after this long, so a step waits at most about this for a
#: writer thread in the middle of its Python work.
SWITCH_INTERVAL_S = 0.0005
#: zenoh's runtime under the profile (RON, zenoh's ``ZENOH_RUNTIME``): one worker thread for the
#: receiving side (zenoh's default is two). Measured in ``benchmarks/realtime.py`` against the
#: default, alternated: the command latency's p50 and p99 a quarter of a millisecond shorter at a
#: load average of 2-4, within the spread at 4-5 (docs/benchmarks.md).
ZENOH_RUNTIME = "(rx: (worker_threads: 1))"
ZENOH_RUNTIME_ENV = "ZENOH_RUNTIME"
RT_RUNTIME_FILE = Path("/proc/sys/kernel/sched_rt_runtime_us")
CAP_SYS_NICE = 23
CAP_IPC_LOCK = 14
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4
GRANT = (
    "grant it: run as root, or `setcap cap_sys_nice+ep` on the interpreter, or LimitRTPRIO=99 "
    "in the systemd unit (or `rtprio 99` in /etc/security/limits.conf); docs/hil.md "
    '"Running against the real rig"'
)


@dataclass(frozen=True)
class RealtimeProfile:
    """What ``--rt`` asks of one process: its SCHED_FIFO ``priority`` and its ``cpus``
    (empty: every core it may use)."""

    priority: int = BENCH_PRIORITY
    cpus: tuple[int, ...] = ()
    lock_memory: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.priority, bool) or not isinstance(self.priority, int):
            raise ConfigError(f"--rt {self.priority!r}: expected a priority in [1, 99]")
        if not 1 <= self.priority <= 99:
            raise ConfigError(f"--rt {self.priority}: expected a priority in [1, 99]")
        check_cpus(self.cpus)

    def for_role(self, role: str) -> RealtimeProfile:
        """The same profile at the documented priority of ``role`` (bench, rig, controller)."""
        return RealtimeProfile(ROLE_PRIORITY[role], self.cpus, self.lock_memory)

    def node_args(self) -> list[str]:
        """The options that give a node process this profile (``--rt P [--cpus LIST]``)."""
        args = ["--rt", str(self.priority)]
        if self.cpus:
            args += ["--cpus", ",".join(str(c) for c in self.cpus)]
        return args


@dataclass(frozen=True)
class Applied:
    """What :func:`apply` put in force (for ``summary.json``)."""

    policy: str
    priority: int
    cpus: tuple[int, ...]
    memory_locked: bool
    memory_note: str = ""
    rttime_limit_s: float | None = None
    #: zenoh's runtime in this process's environment (``ZENOH_RUNTIME``)
    zenoh_runtime: str | None = None
    previous: tuple[int, int, tuple[int, ...]] = field(default=(0, 0, ()), repr=False)
    previous_rttime: tuple[int, int] | None = field(default=None, repr=False)
    switch_interval_s: float | None = None
    previous_switch_interval_s: float | None = field(default=None, repr=False)
    #: the profile set ``ZENOH_RUNTIME`` (it was not in the environment): undo removes it
    set_zenoh_runtime: bool = field(default=False, repr=False)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out.pop("previous")
        out.pop("previous_switch_interval_s")
        out.pop("previous_rttime")
        out.pop("set_zenoh_runtime")
        out["cpus"] = list(self.cpus)
        return out


# -- inputs -----------------------------------------------------------------------------------


def usable_cpus() -> tuple[int, ...]:
    """The cores this process may run on."""
    getter = getattr(os, "sched_getaffinity", None)
    return tuple(sorted(getter(0))) if getter else tuple(range(os.cpu_count() or 1))


def check_cpus(cpus: Sequence[int]) -> tuple[int, ...]:
    """``cpus`` if each is a core this process may use; else one ConfigError line."""
    usable = usable_cpus()
    for cpu in cpus:
        if isinstance(cpu, bool) or not isinstance(cpu, int) or cpu not in usable:
            raise ConfigError(
                f"--cpus {cpu!r} is not a core this process may use: {_ranges(usable)}"
            )
    if len(set(cpus)) != len(cpus):
        raise ConfigError(f"--cpus {list(cpus)}: a core is named twice")
    return tuple(cpus)


def parse_cpus(text: str) -> tuple[int, ...]:
    """``"0,1"``, ``"2-3"`` or ``"0,2-3"`` as cores; one ConfigError line on anything else."""
    out: list[int] = []
    for part in str(text).split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ConfigError(
                f"--cpus {text!r}: expected cores like 0,1 or 0-1 of {_ranges(usable_cpus())}"
            ) from None
        if last < first or last - first > 4096:
            raise ConfigError(f"--cpus {text!r}: {part.strip()!r} is not a range low-high")
        out += range(first, last + 1)
    return check_cpus(out)


def _ranges(cpus: Sequence[int]) -> str:
    return ",".join(str(c) for c in cpus) if len(cpus) < 8 else f"{cpus[0]}-{cpus[-1]}"


def add_arguments(parser: argparse.ArgumentParser, role: str) -> None:
    """A node's ``--rt PRIORITY`` and ``--cpus LIST`` (the bench passes them to its nodes)."""
    parser.add_argument(
        "--rt",
        type=bounded_int(1, 99),
        default=None,
        metavar="PRIORITY",
        help=f"run under SCHED_FIFO at PRIORITY (the bench gives the {role} "
        f"{ROLE_PRIORITY[role]}), memory locked, the collector only between steps; without "
        "the privilege: one line and exit 2 (docs/hil.md 'Running against the real rig')",
    )
    parser.add_argument(
        "--cpus",
        type=cpus_type,
        default=(),
        metavar="LIST",
        help="run on these cores only, e.g. 1 or 0-1 (default: every core)",
    )


def cpus_type(text: str) -> tuple[int, ...]:
    """An argparse type: :func:`parse_cpus`."""
    try:
        return parse_cpus(text)
    except ConfigError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix("--cpus ")) from None


def apply_for_node(args: argparse.Namespace) -> Applied | None:
    """A node process's start-up, before its bus opens: ``--rt`` (:func:`apply`, on the cores of
    ``--cpus``) or ``--cpus`` alone (the cores only). :raises ConfigError: the privilege is
    missing."""
    priority = getattr(args, "rt", None)
    cpus = tuple(getattr(args, "cpus", ()) or ())
    if priority is None:
        if cpus:
            os.sched_setaffinity(0, check_cpus(cpus))
        return None
    return apply(RealtimeProfile(priority, cpus))


# -- the privilege ------------------------------------------------------------------------------


def _capabilities() -> int:
    """The effective capability set of this process (0 where /proc does not say)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:"):
                return int(line.split()[1], 16)
    return 0


def _has_cap(bit: int) -> bool:
    return bool(_capabilities() >> bit & 1)


def rt_runtime_us() -> int | None:
    """The kernel's real-time budget per period (µs; -1 unlimited; None: not Linux)."""
    with contextlib.suppress(OSError, ValueError):
        return int(RT_RUNTIME_FILE.read_text().split()[0])
    return None


def _try_fifo(priority: int) -> OSError | None:
    """Whether the kernel lets a thread of this process take SCHED_FIFO ``priority``: tried in a
    throw-away thread that sleeps at once (the other threads keep their policy)."""
    result: list[OSError | None] = [None]

    def trial() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as err:
            result[0] = err

    thread = threading.Thread(target=trial, name="rt-trial", daemon=True)
    thread.start()
    thread.join(5.0)
    return result[0]


def missing_privilege(priority: int = BENCH_PRIORITY) -> str | None:
    """One line naming what is missing for SCHED_FIFO ``priority`` and how to grant it; None
    when the kernel grants it (tried, not guessed)."""
    if not hasattr(os, "sched_setscheduler") or not sys.platform.startswith("linux"):
        return f"--rt: {sys.platform} offers no SCHED_FIFO to this bench (Linux only)"
    budget = rt_runtime_us()
    if budget == 0:
        return (
            f"--rt: the kernel's real-time budget is 0 ({RT_RUNTIME_FILE} = 0): no real-time "
            "thread may run; grant it: sysctl -w kernel.sched_rt_runtime_us=950000"
        )
    error = _try_fifo(priority)
    if error is None:
        return None
    rtprio = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    lacking = []
    if os.geteuid() != 0:
        lacking.append("not root")
    if not _has_cap(CAP_SYS_NICE):
        lacking.append("no CAP_SYS_NICE")
    if rtprio != resource.RLIM_INFINITY and rtprio < priority:
        lacking.append(f"RLIMIT_RTPRIO {rtprio} (below {priority})")
    if not lacking:  # permitted on paper: a cgroup's budget (cpu.rt_runtime_us) or a sandbox
        return (
            f"--rt: SCHED_FIFO priority {priority} refused by the kernel ({error.strerror}) "
            "although root/CAP_SYS_NICE: the cgroup's real-time budget (cpu.rt_runtime_us) "
            "is probably 0; grant the service a budget, or run it outside that cgroup"
        )
    return (
        f"--rt: not permitted to use SCHED_FIFO priority {priority}: {', '.join(lacking)}; {GRANT}"
    )


def check(priority: int = BENCH_PRIORITY) -> None:
    """:raises ConfigError: :func:`missing_privilege`'s line."""
    why = missing_privilege(priority)
    if why is not None:
        raise ConfigError(why)


# -- applying it --------------------------------------------------------------------------------


def _libc() -> Any:
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


def _may_lock_all() -> str | None:
    """None when this process may lock all its memory without a limit; else why not."""
    if os.geteuid() == 0 or _has_cap(CAP_IPC_LOCK):
        return None
    soft = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
    if soft == resource.RLIM_INFINITY:
        return None
    return (
        f"memory not locked: RLIMIT_MEMLOCK is {soft} bytes (LimitMEMLOCK=infinity or "
        "CAP_IPC_LOCK to lock it)"
    )


def _lock_memory() -> tuple[bool, str]:
    why = _may_lock_all()
    if why is not None:
        return False, why
    libc = _libc()
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) == 0:
        return True, ""
    err = ctypes.get_errno()
    return False, f"memory not locked: mlockall failed ({os.strerror(err)})"


def apply(profile: RealtimeProfile) -> Applied:
    """Put ``profile`` in force for the calling thread (and, from the main thread, lock the
    process's memory and set its RLIMIT_RTTIME guard). Threads started afterwards inherit the
    policy and the cores.

    :raises ConfigError: the privilege is missing (:func:`missing_privilege`).
    """
    check(profile.priority)
    previous = (
        os.sched_getscheduler(0),
        os.sched_getparam(0).sched_priority,
        usable_cpus(),
    )
    main = threading.current_thread() is threading.main_thread()
    rttime: float | None = None
    old_rttime = None
    switch: tuple[float | None, float | None] = (None, None)
    if main:
        switch = (SWITCH_INTERVAL_S, sys.getswitchinterval())
        old_rttime = resource.getrlimit(resource.RLIMIT_RTTIME)
        resource.setrlimit(
            resource.RLIMIT_RTTIME, (int(RTTIME_SOFT_S * 1e6), int(RTTIME_HARD_S * 1e6))
        )
        rttime = RTTIME_HARD_S
    if profile.cpus:
        os.sched_setaffinity(0, profile.cpus)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(profile.priority))
    except OSError as err:  # between check() and here: as good as missing
        raise ConfigError(
            f"--rt: SCHED_FIFO priority {profile.priority} refused ({err.strerror}); {GRANT}"
        ) from None
    if switch[0] is not None:
        sys.setswitchinterval(switch[0])
    set_runtime = ZENOH_RUNTIME_ENV not in os.environ  # the environment's own one is kept
    runtime = os.environ.setdefault(ZENOH_RUNTIME_ENV, ZENOH_RUNTIME)
    locked, note = (False, "not asked")
    if profile.lock_memory and main:
        locked, note = _lock_memory()
    elif profile.lock_memory:
        note = "locked, if at all, by the process's main thread"
    return Applied(
        "SCHED_FIFO",
        profile.priority,
        usable_cpus(),
        locked,
        note,
        rttime,
        zenoh_runtime=runtime,
        previous=previous,
        previous_rttime=old_rttime,
        switch_interval_s=switch[0],
        previous_switch_interval_s=switch[1],
        set_zenoh_runtime=set_runtime,
    )


def undo(applied: Applied) -> None:
    """The calling thread back to what it was before :func:`apply` (memory unlocked)."""
    policy, priority, cpus = applied.previous
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    with contextlib.suppress(OSError):
        os.sched_setaffinity(0, cpus)
    if applied.memory_locked:
        _libc().munlockall()
    if applied.previous_rttime is not None:
        with contextlib.suppress(OSError, ValueError):
            resource.setrlimit(resource.RLIMIT_RTTIME, applied.previous_rttime)
    if applied.previous_switch_interval_s is not None:
        sys.setswitchinterval(applied.previous_switch_interval_s)
    if applied.set_zenoh_runtime:  # zenoh keeps the runtime it made; the environment is restored
        os.environ.pop(ZENOH_RUNTIME_ENV, None)


@contextlib.contextmanager
def applied(profile: RealtimeProfile | None) -> Iterator[Applied | None]:
    """:func:`apply` for the block, :func:`undo` after it (a bench inside a longer process)."""
    if profile is None:
        yield None
        return
    done = apply(profile)
    try:
        yield done
    finally:
        undo(done)


def lower_this_thread(*, writer: bool = False) -> None:
    """The calling thread back to SCHED_OTHER (a thread of a real-time process that writes
    files: its I/O must never compete with the steps); with ``writer``, at nice
    :data:`WRITER_NICE` (the thread that holds the GIL between the steps' own work)."""
    if not hasattr(os, "sched_getscheduler"):
        return
    with contextlib.suppress(OSError):
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            if writer:
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WRITER_NICE)


_POLICY_NAMES = {
    getattr(os, name): name
    for name in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
    if hasattr(os, name)
}


def in_force(tid: int = 0) -> dict[str, Any]:
    """The policy, priority and cores of thread/process ``tid`` (0: the calling thread), as the
    kernel reports them (``policy`` None where it cannot say, e.g. the process has ended)."""
    try:
        policy = os.sched_getscheduler(tid)
        priority = os.sched_getparam(tid).sched_priority
        cpus = sorted(os.sched_getaffinity(tid))
    except (OSError, AttributeError):
        return {"policy": None, "priority": None, "cpus": None}
    return {
        "policy": _POLICY_NAMES.get(policy, str(policy)),
        "priority": priority,
        "cpus": cpus,
    }


def thread_policies(pid: int) -> dict[str, int]:
    """How many threads of process ``pid`` run under each policy (``"SCHED_FIFO 55": 9``): the
    proof that a process's zenoh and rerun threads inherited (or left) its policy."""
    counts: dict[str, int] = {}
    with contextlib.suppress(OSError):
        for name in os.listdir(f"/proc/{pid}/task"):
            now = in_force(int(name))
            if now["policy"] is None:
                continue
            key = f"{now['policy']} {now['priority']}"
            counts[key] = counts.get(key, 0) + 1
    return dict(sorted(counts.items()))


def thread_names(pid: int) -> dict[str, int]:
    """How many threads of process ``pid`` bear each name, less its number (``"rx": 1`` for
    zenoh's ``rx-0``): the proof of what zenoh's runtime ran with."""
    counts: dict[str, int] = {}
    with contextlib.suppress(OSError):
        for name in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(OSError):
                comm = Path(f"/proc/{pid}/task/{name}/comm").read_text().strip()
                base = comm.rsplit("-", 1)[0] if comm.rsplit("-", 1)[-1].isdigit() else comm
                counts[base] = counts.get(base, 0) + 1
    return dict(sorted(counts.items()))


# -- the garbage collector ----------------------------------------------------------------------

#: Slack a step must have left to collect in it (a young collection takes well under 1 ms).
GC_SLACK_S = 0.005
#: Every this many collections of a generation, the next older one is collected instead.
GC_OLDER_EVERY = 10
#: A node that never idles (lockstep at full speed) still collects every this many frames.
GC_FRAMES_MAX = 2000


class GcPacer:
    """No collection inside a step; the young generations collected in the slack between.

    :meth:`start` freezes every object start-up made (``gc.freeze``: never scanned again) and
    turns the automatic collector off; :meth:`slack` collects when at least
    :data:`GC_SLACK_S` are left before the next deadline (generation 0, every
    :data:`GC_OLDER_EVERY` th time generation 1, every :data:`GC_OLDER_EVERY` ² th time 2);
    :meth:`frame` counts the frames handled and collects once :data:`GC_FRAMES_MAX` passed
    without a slack (a node that never idles); :meth:`stop` turns the collector back on.
    ``collections`` counts what ran, ``skipped`` the steps that had no slack."""

    def __init__(self) -> None:
        self.collections = [0, 0, 0]
        self.skipped = 0
        self.longest_s = 0.0
        self._count = 0
        self._frames = 0
        self._was_enabled = gc.isenabled()

    def start(self) -> None:
        gc.collect()
        gc.freeze()
        gc.disable()

    def slack(self, left_s: float) -> None:
        if left_s < GC_SLACK_S:
            self.skipped += 1
            return
        self._count += 1
        self._frames = 0
        generation = 0
        if self._count % (GC_OLDER_EVERY * GC_OLDER_EVERY) == 0:
            generation = 2
        elif self._count % GC_OLDER_EVERY == 0:
            generation = 1
        started = time.perf_counter()
        gc.collect(generation)
        self.longest_s = max(self.longest_s, time.perf_counter() - started)
        self.collections[generation] += 1

    def frame(self) -> None:
        self._frames += 1
        if self._frames >= GC_FRAMES_MAX:
            self.slack(GC_SLACK_S)

    def stop(self) -> None:
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()

    def as_dict(self) -> dict[str, Any]:
        return {
            "collections": list(self.collections),
            "skipped_no_slack": self.skipped,
            "longest_ms": round(self.longest_s * 1e3, 3),
        }


def pacer_for(applied_profile: Applied | None) -> GcPacer | None:
    """A node's :class:`GcPacer` under ``--rt`` in its own process (the collector is the
    process's: a node in a thread of the bench leaves it to the bench)."""
    if applied_profile is None or threading.current_thread() is not threading.main_thread():
        return None
    return GcPacer()
