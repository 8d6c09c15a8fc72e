"""The node processes we start (bring-up, benchmarks, tests): their limits, their
start with the stop signals held, their real-time scheduling, their middleware's
discovery profile, their stop.

Plain Python (no rclpy): the plant node may import ``check_duration`` from here.
"""
from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import struct
import subprocess
import time

__all__ = ["stop_processes", "TEARDOWN_HUNG_RETURNCODE", "STOP_SIGNALS",
           "check_duration", "max_duration_s", "MAX_DURATION_S", "MIN_PERIODS",
           "PLANT_BYTES_PER_SAMPLE", "stop_signals_held", "set_realtime",
           "middleware_above_executor", "realtime_from_env", "rt_environment", "RT_PRIORITY_ENV",
           "in_background", "realtime_again", "normal_priority",
           "RT_CPUS_ENV", "stat_cpu_ticks", "cpu_snapshot", "window_cpu",
           "thread_group_name", "PARENT_PID_ENV", "die_with_parent", "SLICE_ENV",
           "request_slice", "slice_from_env", "discovery_profile", "DDS_PROFILE_ENV",
           "DISCOVERY_PROFILE", "LOCAL_DELIVERY_PROFILE", "ignores_local_endpoints"]

# how a node process ends whose rclpy teardown hung: its watchdog's SIGALRM
# (sea_control.nodes.runner); the run's work was done and saved before
TEARDOWN_HUNG_RETURNCODE = -signal.SIGALRM

# the signals that stop a node or bring-up on purpose (Ctrl-C, kill, systemd)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

# -- how long a run may be ----------------------------------------------------------
MIN_PERIODS = 10          # shorter than this is no run (the plant needs samples to index)
MAX_DURATION_S = 3600.0   # documented cap: one hour (3.6 M samples at 1 kHz)
# what the plant preallocates per sample (plant_node: 4 x float64 trajectory,
# float64 latency, float64 publish time, 2 x bool), rounded up for the recorder
# and Python's overhead
PLANT_BYTES_PER_SAMPLE = 64
_MEMORY_SHARE = 0.25      # of MemAvailable the plant's arrays may take


def _mem_available_bytes() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def max_duration_s(sample_time_s: float) -> float:
    """The longest run [s]: ``MAX_DURATION_S``, less when the plant's per-sample
    arrays would not fit in a quarter of the available memory."""
    mem = _mem_available_bytes()
    if mem is None:
        return MAX_DURATION_S
    return min(MAX_DURATION_S, _MEMORY_SHARE * mem / PLANT_BYTES_PER_SAMPLE * sample_time_s)


def check_duration(duration_s, sample_time_s: float, name: str = "duration_s") -> int:
    """Raise ValueError (the message names ``name``) unless ``duration_s`` is a
    finite run of at least ``MIN_PERIODS`` sample periods and at most
    ``max_duration_s(sample_time_s)``; returns the number of samples."""
    try:
        d = float(duration_s)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number of seconds, got {duration_s!r}") from None
    if not math.isfinite(d) or d <= 0.0:
        raise ValueError(f"{name} must be > 0 s, got {duration_s!r}")
    if d < MIN_PERIODS * sample_time_s * (1 - 1e-9):
        raise ValueError(f"{name} {d:g} s is shorter than {MIN_PERIODS} sample periods "
                         f"({MIN_PERIODS * sample_time_s:g} s)")
    limit = max_duration_s(sample_time_s)
    if d > limit:
        why = "the cap" if limit >= MAX_DURATION_S else \
            f"what the plant's {PLANT_BYTES_PER_SAMPLE} B/sample arrays fit in memory"
        raise ValueError(f"{name} {d:g} s is longer than {limit:g} s ({why})")
    return int(round(d / sample_time_s))


# -- start ----------------------------------------------------------------------------
@contextlib.contextmanager
def stop_signals_held(signals=(signal.SIGINT,)):
    """Block ``signals`` (SIGINT) in this thread while children are started inside it.

    A child inherits the blocked mask across exec: a SIGINT sent while it is still
    importing (Python's default handler would print a KeyboardInterrupt traceback)
    stays pending until ``sea_control.nodes.runner`` has installed its handlers and
    unblocks it, then stops the node cleanly. (SIGTERM needs no holding: until the
    runner's handler is installed its default action ends the process silently.)
    Signals sent to this process meanwhile are delivered when the block ends.
    Only for children that unblock them (those whose main is runner.run_nodes).
    """
    old = signal.pthread_sigmask(signal.SIG_BLOCK, signals)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


# -- a node process does not outlive the bring-up that started it -------------------
# Bring-up starts each node process in a session of its own (a Ctrl-C on the
# terminal reaches bring-up, which stops the nodes in order). A SIGKILLed bring-up
# cannot stop them, and a simulated plant or a driver left running holds the
# actuator's topics for the next run. Bring-up names itself in this variable; the
# child asks the kernel for SIGTERM when that parent dies (prctl PR_SET_PDEATHSIG),
# which the runner turns into the clean stop a SIGTERM always is (zero torque).
PARENT_PID_ENV = "SEA_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def die_with_parent(environ=None) -> bool:
    """SIGTERM to this process when the process named by ``$SEA_PARENT_PID`` dies.

    Returns True when armed. A parent already gone (it died before this ran) is the
    same event: SIGTERM now. Without the variable (``ros2 run``, a launch file: the
    launcher stops its own) or off Linux nothing is done."""
    environ = os.environ if environ is None else environ
    text = environ.get(PARENT_PID_ENV, "")
    if not text.isdigit():
        return False
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if os.getppid() != int(text):   # the parent died before the request was made
        os.kill(os.getpid(), signal.SIGTERM)
    return True


# -- a short scheduler slice, without privileges -------------------------------------
# Linux's EEVDF scheduler (6.6 on; a slice per task since 6.12) lets a normal task ask
# for a shorter slice (sched_setattr's sched_runtime for SCHED_OTHER, 0.1 to 100 ms,
# no privilege needed): its virtual deadlines come sooner, so when it wakes it
# preempts a busy task whose longer slice has not run out. A 1 kHz loop beside busy
# processes asks for what its period's work takes. Threads created afterwards (the
# middleware's) inherit it.
SLICE_ENV = "SEA_SCHED_SLICE_US"
_SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}
_SCHED_ATTR = struct.Struct("IIQiIQQQII")   # struct sched_attr, SCHED_ATTR_SIZE_VER1


def request_slice(slice_us: float, tid: int = 0) -> str | None:
    """Ask for a scheduler slice of ``slice_us`` for thread ``tid`` (0: the calling
    one), keeping SCHED_OTHER and nice 0; None when granted, else why not."""
    number = _SYS_SCHED_SETATTR.get(os.uname().machine)
    if number is None:
        return f"sched_setattr: unknown on {os.uname().machine}"
    import ctypes
    attr = ctypes.create_string_buffer(
        _SCHED_ATTR.pack(_SCHED_ATTR.size, 0, 0, 0, 0, int(slice_us * 1e3), 0, 0, 0, 0))
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(number, tid, attr, 0) != 0:
        return f"sched_setattr: {os.strerror(ctypes.get_errno())}"
    return None


def slice_from_env(environ=None) -> str | None:
    """``$SEA_SCHED_SLICE_US`` (a number of microseconds, 100 to 100000) asked for
    every thread of this process; None when unset or granted, else one line saying
    why not."""
    environ = os.environ if environ is None else environ
    text = environ.get(SLICE_ENV, "")
    if not text:
        return None
    try:
        slice_us = float(text)
        if not 100 <= slice_us <= 100_000:
            raise ValueError
    except ValueError:
        return f"${SLICE_ENV} {text!r}: a number of microseconds from 100 to 100000"
    for tid in _threads(os.getpid()) or [0]:   # those already there; later ones inherit it
        if (why := request_slice(slice_us, tid)) is not None:
            return f"${SLICE_ENV}: not set ({why})"
    return None


# -- the middleware's discovery --------------------------------------------------------
# Fast DDS 2.x (ROS 2 Jazzy) reads its default XML profile from this variable
DDS_PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"
DISCOVERY_PROFILE = "fastdds_discovery.xml"   # in config/
# the same, but the process's DDS readers do not match its own writers (a group of
# nodes that hand their messages over themselves: sea_control.nodes.intra)
LOCAL_DELIVERY_PROFILE = "fastdds_local_delivery.xml"   # in config/
_IGNORE_LOCAL = "fastdds.ignore_local_endpoints"


def discovery_profile(environ=None, local_delivery: bool = False) -> str | None:
    """Make ``config/fastdds_discovery.xml`` (participant announcements every 0.1 s)
    this process's Fast DDS default profile, unless ``$FASTRTPS_DEFAULT_PROFILES_FILE``
    already names one (the user's profile wins; a profile given in its place should
    say the same announcement period, as config/fastdds_one_host.xml does).
    ``local_delivery``: ``config/fastdds_local_delivery.xml`` instead, the same with
    the process's own endpoints unmatched, for a process whose nodes hand their
    control messages to each other (``sea_control.nodes.intra``).

    Called before rclpy.init (``runner``; Fast DDS reads the variable when the
    process's first participant is made). Returns the profile in force, None when
    the file cannot be found (Fast DDS's defaults then: a restart followed and an
    intruder reported up to 3 s late, docs/real-time.md "Discovery")."""
    environ = os.environ if environ is None else environ
    if environ.get(DDS_PROFILE_ENV):
        return environ[DDS_PROFILE_ENV]
    from sea_control.params import ConfigError, config_dir
    try:
        path = config_dir() / (LOCAL_DELIVERY_PROFILE if local_delivery else DISCOVERY_PROFILE)
    except ConfigError:
        return None
    if not path.is_file():
        return None
    environ[DDS_PROFILE_ENV] = str(path)
    return str(path)


def ignores_local_endpoints(profile: str | None) -> bool:
    """Whether the default participant profile of the Fast DDS XML file ``profile``
    sets ``fastdds.ignore_local_endpoints`` true (a process's readers then do not
    match its own writers). False for None, a file that cannot be read or parsed,
    or one without a default participant profile."""
    if not profile:
        return False
    import xml.etree.ElementTree as ET
    try:
        root = ET.parse(profile).getroot()
    except (OSError, ET.ParseError):
        return False
    for participant in root.iter():
        if participant.tag.rpartition("}")[2] != "participant" or \
                participant.get("is_default_profile", "").lower() != "true":
            continue
        for prop in participant.iter():
            if prop.tag.rpartition("}")[2] != "property":
                continue
            fields = {c.tag.rpartition("}")[2]: (c.text or "").strip() for c in prop}
            if fields.get("name") == _IGNORE_LOCAL:
                return fields.get("value", "").lower() == "true"
    return False


def _threads(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return [pid]


def set_realtime(pid: int, priority: int | None = None, cpus=None) -> None:
    """SCHED_FIFO at ``priority`` and/or CPU affinity ``cpus`` for every thread of
    ``pid`` (0: this process); threads it creates later inherit both.
    Raises OSError (PermissionError when not permitted)."""
    pid = pid or os.getpid()
    for tid in _threads(pid):
        try:
            if priority is not None:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            if cpus is not None:
                os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:  # a thread that ended meanwhile
            if tid == pid:
                raise


RT_PRIORITY_ENV = "SEA_RT_PRIORITY"
RT_CPUS_ENV = "SEA_RT_CPUS"


def rt_environment(environ, priority: int | None, cpus=None) -> dict:
    """``environ`` with the scheduling a node process takes once its nodes exist
    (``realtime_from_env``): SCHED_FIFO ``priority`` and/or the CPUs ``cpus``."""
    out = dict(environ)
    if priority is not None:
        out[RT_PRIORITY_ENV] = str(int(priority))
    if cpus:
        out[RT_CPUS_ENV] = ",".join(str(c) for c in sorted(cpus))
    return out


def realtime_from_env(environ=None) -> str | None:
    """``$SEA_RT_PRIORITY`` (SCHED_FIFO 1..99) and ``$SEA_RT_CPUS`` (CPU numbers, comma
    separated) for every thread of this process, taken by the process itself once
    its nodes exist (``runner``; a process of a controller alone once it drives,
    ``realtime_again``): its imports and configure, seconds of CPU at start,
    run at normal priority, where they cannot starve the host's kernel threads
    (the network's softirq work among them). None when unset or granted, else one
    line saying why not (the process runs on as it is)."""
    environ = os.environ if environ is None else environ
    text, cpus_text = environ.get(RT_PRIORITY_ENV, ""), environ.get(RT_CPUS_ENV, "")
    if not text and not cpus_text:
        return None
    try:
        priority = int(text) if text else None
        if priority is not None and not 1 <= priority <= 99:
            raise ValueError
    except ValueError:
        return f"${RT_PRIORITY_ENV} {text!r}: a SCHED_FIFO priority from 1 to 99"
    try:
        cpus = _asked_cpus(cpus_text) or None
    except ValueError:
        return f"${RT_CPUS_ENV} {cpus_text!r}: CPU numbers separated by commas"
    try:
        set_realtime(0, priority, cpus)
    except OSError as err:
        return f"${RT_PRIORITY_ENV}/${RT_CPUS_ENV}: not set ({err.strerror or err})"
    return None


def middleware_above_executor() -> int | None:
    """In a process whose main thread (the executor) runs SCHED_FIFO at p, put every
    other thread (the middleware's: Fast DDS receive, event, watchdog and
    asynchronous writer threads) at p + 1; returns p + 1, or None when the process
    is not real time.

    At one priority on one core, SCHED_FIFO never preempts: a message from another
    process waited until the executor thread blocked, and a process that had fallen
    behind (so never blocked) stopped hearing the reference for seconds
    (docs/real-time.md). The middleware's threads do little and must not wait. The
    asynchronous writer thread stays with them although it carries no 1 kHz data:
    it holds the writers' locks the executor's publishes take, and below the
    executor it could be preempted holding one while the executor waits for it. Its
    own hazard, a busy loop (ros2/rmw_fastrtps#666), is bounded where the processes
    stop (``stop_processes``)."""
    pid = os.getpid()
    try:
        if os.sched_getscheduler(pid) != os.SCHED_FIFO:
            return None
        above = min(os.sched_getparam(pid).sched_priority + 1,
                    os.sched_get_priority_max(os.SCHED_FIFO))
    except OSError:
        return None
    for tid in _threads(pid):
        if tid != pid:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(above))
            except OSError:  # ended meanwhile, or not permitted: it stays as it was
                pass
    return above


def _asked_cpus(text: str) -> set[int]:
    """The CPUs of a ``$SEA_RT_CPUS`` value ('1', '2,3'; empty: none). ValueError
    for one that is not a list of numbers."""
    return {int(c) for c in text.split(",")} if text else set()


def in_background(environ=None) -> bool:
    """A process that asked for real-time scheduling (``$SEA_RT_PRIORITY``,
    ``$SEA_RT_CPUS``) and has, for a while, no part in the loop (a controller standing
    by for another): every thread at normal priority (SCHED_OTHER), off the CPUs it
    asked for when other CPUs are online, so that the loop's processes, on those
    CPUs, do not share them with its work. ``realtime_again`` undoes it. True when
    changed; False when the process asked for nothing or it was not permitted."""
    environ = os.environ if environ is None else environ
    if not environ.get(RT_PRIORITY_ENV) and not environ.get(RT_CPUS_ENV):
        return False
    try:
        rt_cpus = _asked_cpus(environ.get(RT_CPUS_ENV, ""))
    except ValueError:   # realtime_from_env says so; nothing to move off
        rt_cpus = set()
    others = (_online_cpus() or set(range(os.cpu_count() or 1))) - rt_cpus
    return normal_priority(os.getpid(), others or None) > 0


def normal_priority(pid: int, cpus=None) -> int:
    """Every thread of ``pid`` at SCHED_OTHER (and on ``cpus``, when given); returns
    how many were changed (a thread that ended meanwhile, or one not permitted, is
    left out)."""
    changed = 0
    for tid in _threads(pid):
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            if cpus:
                os.sched_setaffinity(tid, cpus)
            changed += 1
        except OSError:
            pass
    return changed


def _online_cpus() -> set[int]:
    """The CPUs online (/sys/devices/system/cpu/online: '0-1', '0,2-3')."""
    cpus: set[int] = set()
    text = _read("/sys/devices/system/cpu/online") or ""
    for part in text.strip().split(","):
        if part:
            lo, _, hi = part.partition("-")
            cpus.update(range(int(lo), int(hi or lo) + 1))
    return cpus


def realtime_again(environ=None) -> str | None:
    """The real-time scheduling the process asked for, as the node runner gives it
    once its nodes exist (``realtime_from_env``, then ``middleware_above_executor``):
    after ``in_background``. None when granted or not asked for, else why not."""
    why = realtime_from_env(environ)
    middleware_above_executor()
    return why


# -- CPU time from /proc ---------------------------------------------------------------
def stat_cpu_ticks(text: str) -> int:
    """utime + stime [clock ticks] of one /proc/<pid>/stat or /proc/<pid>/task/<tid>/stat
    line (fields 14 and 15; counted after the last ')', the command name may hold
    spaces and parentheses). ValueError for a line that is not one."""
    try:
        fields = text.rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])
    except (IndexError, ValueError):
        raise ValueError(f"not a /proc stat line: {text[:80]!r}") from None


def _read(path: str) -> str | None:
    try:
        with open(path) as f:
            return f.read()
    except OSError:  # the process or thread ended
        return None


def thread_group_name(comm: str) -> str:
    """A thread's name with the numbers that differ between processes and runs (ports,
    counters after a '.', '-' or '_') as 'N': Fast DDS's 'dds.rx.7412' -> 'dds.rx.N'."""
    return re.sub(r"(?<=[.\-_])\d+", "N", comm.strip())


def cpu_snapshot(pids: dict, proc: str = "/proc", clock=time.monotonic) -> dict:
    """One reading of the CPU time of processes ``pids`` {label: pid} and of each of
    their threads: {"t": clock(), "processes": {label: {"pid", "cpu_s", "threads"
    {tid: [comm, cpu_s]}}}} (a process gone: absent). The process's own figure also
    holds the threads that have ended."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for label, pid in pids.items():
        text = _read(f"{proc}/{pid}/stat")
        if text is None:
            continue
        threads = {}
        try:
            tids = sorted(int(t) for t in os.listdir(f"{proc}/{pid}/task"))
        except OSError:
            tids = []
        for tid in tids:
            stat = _read(f"{proc}/{pid}/task/{tid}/stat")
            comm = _read(f"{proc}/{pid}/task/{tid}/comm")
            if stat is None:
                continue
            threads[tid] = [(comm or "?").strip(), stat_cpu_ticks(stat) / tick]
        out[label] = {"pid": pid, "cpu_s": stat_cpu_ticks(text) / tick, "threads": threads}
    return {"t": clock(), "processes": out}


def window_cpu(start: dict, end: dict) -> dict:
    """The CPU time [s] between two ``cpu_snapshot`` readings: {"seconds",
    "processes" {label: {"pid", "cpu_s", "main_thread_s", "other_threads_s",
    "threads_s" {name: s}, "other_threads_each_s" [s, largest first]}}}. The main
    thread is the one whose id is the process's;
    ``other_threads_s`` is the process's time less the main thread's (so it holds
    threads that ended inside the window too); ``threads_s`` the threads alive at
    the end, by ``thread_group_name`` (one started inside the window from 0), and
    what ended meanwhile as "(ended)" (where the middleware does not name its threads
    they carry the process's name); ``other_threads_each_s`` each of those alive at
    the end. A process in only one reading is left out."""
    out = {}
    for label, e in end["processes"].items():
        s = start["processes"].get(label)
        if s is None or s["pid"] != e["pid"]:
            continue
        pid = e["pid"]
        total = e["cpu_s"] - s["cpu_s"]

        def delta(tid):
            before = s["threads"].get(tid)
            return e["threads"][tid][1] - (before[1] if before else 0.0)
        main = delta(pid) if pid in e["threads"] else 0.0
        named, each = {}, []
        for tid, (comm, _cpu) in e["threads"].items():
            if tid != pid:
                name = thread_group_name(comm)
                named[name] = named.get(name, 0.0) + delta(tid)
                each.append(delta(tid))
        ended = total - main - sum(named.values())
        if abs(ended) > 1e-9:
            named["(ended)"] = ended
        out[label] = {"pid": pid, "cpu_s": total, "main_thread_s": main,
                      "other_threads_s": total - main, "threads_s": named,
                      "other_threads_each_s": sorted(each, reverse=True)}
    return {"seconds": end["t"] - start["t"], "processes": out}


# -- stop ----------------------------------------------------------------------------
def stop_processes(procs, grace_s: float = 10.0, sig: int = signal.SIGINT) -> list:
    """``sig`` (SIGINT) to every live process, then wait for each; one still alive
    after ``grace_s`` gets SIGABRT (a node's faulthandler prints where it hung), then
    SIGKILL. Returns the processes that had to be forced.

    bringup sends SIGTERM: a node still importing ends at once and silently (exit
    -15), a running one stops cleanly (exit 0) like on SIGINT."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(sig)
    forced = []
    for p in procs:
        try:
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            forced.append(p)
            p.send_signal(signal.SIGABRT)
            try:
                p.wait(timeout=2)
            except subprocess.TimeoutExpired:
                p.kill()
                _killed_wait(p)
    return forced


KILLED_WAIT_S = 5.0   # for a SIGKILLed process to be gone before it is taken out of real time


def _killed_wait(p: subprocess.Popen) -> None:
    """Wait for a SIGKILLed process. Its threads must each run to exit: a real-time
    thread of it spinning on their core (Fast DDS's asynchronous writer thread can,
    ros2/rmw_fastrtps#666) keeps the others from ever running, so after
    KILLED_WAIT_S every thread still there is put at SCHED_OTHER, and then it ends."""
    try:
        p.wait(timeout=KILLED_WAIT_S)
        return
    except subprocess.TimeoutExpired:
        pass
    normal_priority(p.pid)
    p.wait()
