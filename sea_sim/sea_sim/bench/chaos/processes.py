"""Process handling: start the graph's processes (each in a session of its own, its
log to a file), stop them (SIGCONT first: a stopped process cannot act on SIGINT),
find what a run left behind, and keep runs apart (a ROS_DOMAIN_ID per run).

Every process started here is in ``LIVE`` until it is reaped, so an interrupted
bench stops them all.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import re
import signal
import subprocess
from pathlib import Path

from sea_control.processes import PARENT_PID_ENV, rt_environment, stop_processes

__all__ = ["LIVE", "RT", "RT_ROLES", "group_role", "use_rt", "above_the_loop", "popen",
           "kill_now", "stop", "stop_all", "busy_processes", "find_orphans", "kill_orphans", "cmdline", "udp_ports",
           "DomainAllocator", "ChannelAllocator", "Given", "clear_dead_ports"]

LIVE: list[subprocess.Popen] = []   # every process this bench started and not yet reaped

# --rt: each graph process's SCHED_FIFO priority and cores by its role, as bringup --rt
# gives them (sea_sim.sim.bringup.RT_PRIORITY, the critical path on a core of its own).
# The CAN driver is the plant's part of the critical path; the simulated SEA module
# stands for hardware with its own processor, so it runs beside, off that core.
RT_ROLES = {"plant": ("plant", True), "can_driver": ("plant", True),
            "controller": ("controller", True), "dob": ("dob", False),
            "reference": ("reference", False), "can_module": ("plant", False)}
RT: dict = {"on": False, "critical": None, "rest": None, "problems": []}


def group_role(nodes) -> str:
    """The --rt role of a process holding ``nodes``: its member of the highest
    priority (bringup --rt's rule for a group: that priority and, as the plant's or
    the controller's, the critical core)."""
    from sea_sim.sim.bringup import RT_PRIORITY
    return max(nodes, key=lambda n: RT_PRIORITY[RT_ROLES[n][0]])


def use_rt() -> list[str]:
    """Give every process started from now on with a ``role`` its --rt priority and
    cores; returns what could not be planned (one core only)."""
    from sea_sim.sim.bringup import rt_plan
    critical, rest, problems = rt_plan()
    RT.update(on=True, critical=critical, rest=rest, problems=list(problems))
    return problems


@contextlib.contextmanager
def above_the_loop():
    """With --rt (``use_rt``): the calling thread at a SCHED_FIFO priority one above
    the loop's highest for the block, then back to its own policy. For an injection
    that is timed: at normal priority, a tick of the loop (and the nodes it wakes) can
    run between the bench's clock read and its signal, and the fault would be charged
    the time the bench waited. Without --rt, or without the right to it, the block
    runs as it is."""
    if not RT["on"]:
        yield
        return
    from sea_sim.sim.bringup import RT_PRIORITY
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(RT_PRIORITY.values()) + 1))
    except OSError:
        yield
        return
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)


def popen(cmd, env, log: Path, role: str | None = None,
          off_critical: bool = False) -> subprocess.Popen:
    """Start ``cmd`` logging to ``log``; with --rt (``use_rt``) and a ``role`` of
    ``RT_ROLES``, asked for that role's SCHED_FIFO priority and cores (``off_critical``:
    the other cores whatever the role), which the process takes once its nodes exist
    (``sea_control.processes.realtime_from_env``; where not permitted it logs one
    warning line and runs on)."""
    if RT["on"] and role is not None:
        from sea_sim.sim.bringup import RT_PRIORITY
        node, critical = RT_ROLES[role]
        env = rt_environment(env, RT_PRIORITY[node],
                             RT["critical"] if critical and not off_critical else RT["rest"])
    # a node process ends with the bench (SIGTERM, sea_control.processes.die_with_parent)
    # should the bench itself end without stopping it (a hung case, chaos.bounded)
    env = {**env, PARENT_PID_ENV: str(os.getpid())}
    with open(log, "ab") as f:
        p = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True)
    LIVE.append(p)
    return p


def kill_now(procs) -> None:
    for p in procs:
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
            except ProcessLookupError:
                pass
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        if p in LIVE:
            LIVE.remove(p)


def stop(procs, grace_s: float = 5.0) -> list:
    procs = [p for p in procs if p is not None]
    for p in procs:  # a stopped process cannot act on SIGINT
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
    forced = stop_processes(procs, grace_s=grace_s)
    for p in procs:
        if p in LIVE:
            LIVE.remove(p)
    return forced


# a busy loop that ends with the process that started it (PR_SET_PDEATHSIG: a run's
# process killed past its limit, ``isolated``, leaves no core spinning)
BUSY_LOOP = ("import ctypes, os, signal, sys\n"
             "ctypes.CDLL(None).prctl(1, signal.SIGKILL)\n"
             "if os.getppid() != int(sys.argv[1]): sys.exit()\n"
             "while 1: pass")


def busy_processes(n: int = 2) -> list:
    """``n`` processes spinning ``while 1: pass`` (cpu_contention), each killed when
    this process ends."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SEA_CHAOS")}
    out = []
    for _ in range(n):
        p = subprocess.Popen(["python3", "-c", BUSY_LOOP, str(os.getpid())], env=env,
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             start_new_session=True)
        LIVE.append(p)
        out.append(p)
    return out


def find_orphans(marker: str, domain_id: int | None = None) -> list[int]:
    """Pids (not this process) whose environment carries ``SEA_CHAOS_RUN=marker``, or
    a fault bench's marker (any run's) and ``ROS_DOMAIN_ID=domain_id``, or whose
    command line mentions ``marker``. A process on the run's domain that no bench
    started (a test, a user's own graph on a domain the run took) is not the run's."""
    me, found = os.getpid(), []
    ours = f"SEA_CHAOS_RUN={marker}".encode()
    on_domain = f"ROS_DOMAIN_ID={domain_id}".encode() if domain_id is not None else None
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == me:
            continue
        try:
            env = Path(f"/proc/{entry}/environ").read_bytes().split(b"\0")
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes()
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if stat[0] == "Z":
            continue
        if ours in env or marker.encode() in cmd or (
                on_domain in env and any(v.startswith(b"SEA_CHAOS_RUN=") for v in env)):
            found.append(int(entry))
    return found


def udp_ports() -> set[int]:
    ports = set()
    for f in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            for line in Path(f).read_text().splitlines()[1:]:
                ports.add(int(line.split()[1].rsplit(":", 1)[1], 16))
        except (OSError, IndexError, ValueError):
            pass
    return ports


class DomainAllocator:
    """ROS_DOMAIN_IDs in 1..101, each used once per bench run, skipping a domain
    whose Fast DDS ports (7400 + 250 d ... + 250) someone holds now."""

    def __init__(self):
        self._next = (os.getpid() * 7 + 50) % 101

    def __call__(self) -> int:
        for _ in range(101):
            d = self._next % 101 + 1
            self._next += 1
            base = 7400 + 250 * d
            if not any(base <= p < base + 250 for p in udp_ports()):
                return d
        raise RuntimeError("no free ROS_DOMAIN_ID in 1..101")


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:80]
    except OSError:
        return str(pid)


def stop_all(grace_s: float = 3.0) -> None:
    """Stop every process this bench started and has not reaped (SIGINT, then SIGKILL)."""
    stop(list(LIVE), grace_s=grace_s)
    kill_now(list(LIVE))


def kill_orphans(pids) -> None:
    """SIGKILL what a run left behind: never leave it."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


_PORT_FILE = re.compile(r"^(?:sem\.)?fastrtps_port(\d+)(?:_el|_sl|_mutex)?$")


def _locked(path: Path) -> bool:
    """Whether a live process holds ``path``'s lock (Fast DDS's port lock files)."""
    try:
        with open(path, "ab") as f:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(f, fcntl.LOCK_UN)
        return False
    except OSError:
        return True


def clear_dead_ports(domain: int, shm: Path = Path("/dev/shm")) -> list[int]:
    """Remove the Fast DDS shared-memory ports of ROS_DOMAIN_ID ``domain`` (port
    numbers 7400 + 250 d ... + 250: the files fastrtps_port<n>, its _el/_sl lock
    files and its sem.…_mutex) that no live process holds; returns their numbers.

    Why: the bench SIGKILLs nodes, and a process killed with a port open leaves it
    behind, its mutex possibly held for ever; a later participant given that port
    number opens the dead one (Fast DDS's own clean-up, ``fastdds shm clean``, skips
    a port whose lock file is gone). Called for a domain the bench has just
    allocated, whose UDP ports no process holds; a port whose lock a process holds
    is left."""
    base = 7400 + 250 * int(domain)
    ports: dict[int, list[Path]] = {}
    try:
        names = os.listdir(shm)
    except OSError:
        return []
    for name in names:
        m = _PORT_FILE.match(name)
        if m and base <= int(m.group(1)) < base + 250:
            ports.setdefault(int(m.group(1)), []).append(shm / name)
    cleared = []
    for port, files in sorted(ports.items()):
        if any(f.name.endswith(("_el", "_sl")) and _locked(f) for f in files):
            continue
        for f in files:
            with contextlib.suppress(OSError):
                f.unlink()
        cleared.append(port)
    return cleared


class Given:
    """An allocator that gives, in turn, the values the bench allocated already for
    the runs of a process of their own (``isolated``)."""

    def __init__(self, values):
        self.values = list(values)

    def __call__(self):
        if not self.values:
            raise RuntimeError("more runs than values allocated for them")
        return self.values.pop(0)


class ChannelAllocator:
    """A udp_multicast bus of its own per CAN-path run: a group 239.74.x.y and a UDP
    port, both derived from a port in 43200..44199 that no socket holds now (two
    runs, or two benches, on one group and port would hear each other's frames)."""

    FIRST, COUNT = 43200, 1000

    def __init__(self):
        self._next = (os.getpid() * 13) % self.COUNT

    def __call__(self) -> tuple[str, int]:
        for _ in range(self.COUNT):
            port = self.FIRST + self._next % self.COUNT
            self._next += 1
            if port not in udp_ports():
                return f"239.74.{164 + port // 256 % 64}.{port % 256}", port
        raise RuntimeError("no free udp_multicast port in 43200..44199")
