"""Test harness: a private rclpy Context per test, on a DDS domain of its own.

Every test that uses the ``ros`` fixture gets its own ``Context`` (initialised
with its own domain id, so tests never hear each other), a
``SingleThreadedExecutor`` on that context, and a clean teardown: nodes
destroyed, executor shut down, context shut down.  Traffic stays on
loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, forced here).
At the end of the session we check that the suite left no Fast DDS
shared-memory files behind.
"""

from __future__ import annotations

import glob
import itertools
import os
import time

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("MPLBACKEND", "Agg")

# test domains: 150..229, never used by the scripts or the demo by default
# (scripts/env.sh: 42); a run starts at a place of its own in the range
DOMAIN_LO, DOMAIN_N = 150, 80
_BASE = os.getpid()
_counter = itertools.count(1)
_SHM_BEFORE: set[str] = set()
# shared-memory files of participants a test killed on purpose (SIGKILL): the
# victim cannot remove them, and while a live participant (this process, a
# peer) still maps one it cannot be removed either; they are removed once
# nothing maps them, at the session's end at the latest
_KILLED_SHM: set[str] = set()


def next_domain_id() -> tuple[int, object]:
    """A domain id for one test, from DOMAIN_LO .. DOMAIN_LO + DOMAIN_N - 1,
    held with a lock file for as long as the test runs: two test runs on one
    machine (or a test run and a second one's demo) never share a domain.
    Returns (id, the open lock file: closing it frees the id)."""
    import fcntl
    import tempfile
    lock_dir = os.path.join(tempfile.gettempdir(), "mml-test-domains")
    os.makedirs(lock_dir, exist_ok=True)
    for _ in range(DOMAIN_N):
        dom = DOMAIN_LO + (_BASE + next(_counter)) % DOMAIN_N
        f = open(os.path.join(lock_dir, f"{dom}.lock"), "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()              # in use by another run: try the next one
            continue
        return dom, f
    raise RuntimeError(f"all test domains {DOMAIN_LO}..{DOMAIN_LO + DOMAIN_N - 1} are in use")


def _all_shm() -> set[str]:
    return set(glob.glob("/dev/shm/fastrtps_*")) | set(glob.glob("/dev/shm/sem.fastrtps_*"))


def pytest_sessionstart(session):
    _SHM_BEFORE.update(_all_shm())


# the test during which each new shared-memory file first appeared (for the
# report at the session's end)
_SHM_SEEN: dict[str, str] = {}


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    yield
    for f in _all_shm() - _SHM_BEFORE:
        _SHM_SEEN.setdefault(f, item.nodeid)


def _mapped_by_others() -> set[str]:
    """Fast DDS files some live process other than this one maps."""
    out: set[str] = set()
    me = os.getpid()
    for maps in glob.glob("/proc/[0-9]*/maps"):
        if maps == f"/proc/{me}/maps":
            continue
        out |= mapped_shm(int(maps.split("/")[2]))
    return out


def pytest_sessionfinish(session, exitstatus):
    # a child process that a test stopped may still be exiting (on a loaded
    # machine for seconds): give its files time to go before calling them left
    # Every context of this process is shut down by now, but Fast DDS keeps
    # the port segments it opened to send to a peer mapped for the life of the
    # process: a killed peer's port is still mapped here, by no owner.
    deadline = time.monotonic() + 15.0
    remove_orphaned_shm(_KILLED_SHM, ignore_self=True)
    left = _all_shm() - _SHM_BEFORE
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        remove_orphaned_shm(_KILLED_SHM, ignore_self=True)
        left = _all_shm() - _SHM_BEFORE
    if not left:
        return
    # What is left: a file a live process still maps is a participant that
    # outlived its test -- a leak, the run fails.  A file nothing maps is
    # one that a process killed without notice left (a child stopped by a
    # harness's timeout on a loaded machine, which Fast DDS itself clears
    # on the next start): it is removed and reported, with the test it
    # appeared in.
    alive = left & _mapped_by_others()
    orphans = left - alive
    removed = remove_orphaned_shm(orphans, ignore_self=True)
    if removed:
        print("\nremoved Fast DDS files that no live process maps (a killed process's): "
              + ", ".join(f"{f} ({_SHM_SEEN.get(f, '?')})" for f in sorted(removed)))
    if alive or set(orphans) - set(removed):
        stuck = sorted(alive | (set(orphans) - set(removed)))
        print("\nleftover Fast DDS shared-memory files, still in use: "
              + ", ".join(f"{f} ({_SHM_SEEN.get(f, '?')})" for f in stuck))
        session.exitstatus = 1


def shm_files() -> set[str]:
    return _all_shm()


def mapped_shm(pid: int) -> set[str]:
    """Fast DDS shared-memory files a process has mapped."""
    out = set()
    try:
        with open(f"/proc/{pid}/maps") as f:
            for line in f:
                if "/dev/shm/fastrtps_" in line:
                    out.add(line.split()[-1])
    except OSError:
        pass
    extra = {m + "_el" for m in out if os.path.exists(m + "_el")}
    for m in out:   # port segments come with a named semaphore
        name = os.path.basename(m)
        if name.startswith("fastrtps_port") and not name.endswith("_el"):
            extra.add(f"/dev/shm/sem.{name}_mutex")
    return out | extra


def killed_shm(pid: int | None = None, files=()) -> set[str]:
    """Note, before a test SIGKILLs ``pid``, the shared-memory files it maps
    (or ``files``, what a child that could not tidy up left): they are the
    victim's to remove, and it no longer can.  They are removed (by
    remove_orphaned_shm and at the session's end) once no live process maps
    them."""
    files = set(files) | (mapped_shm(pid) if pid is not None else set())
    _KILLED_SHM.update(files)
    return files


def remove_orphaned_shm(candidates, ignore_self: bool = False) -> list[str]:
    """Delete Fast DDS shared-memory files that no live process maps (what a
    SIGKILLed participant leaves behind).  With ``ignore_self`` this process's
    own mappings do not count (at the session's end, when none of its
    participants is alive).  Returns what was removed."""
    mapped = set()
    me = f"/proc/{os.getpid()}/maps"
    for maps in glob.glob("/proc/[0-9]*/maps"):
        if ignore_self and maps == me:
            continue
        try:
            with open(maps) as f:
                for line in f:
                    if "/dev/shm/fastrtps_" in line:
                        mapped.add(line.split()[-1])
        except OSError:
            continue
    removed = []
    for c in candidates:
        base = c[:-3] if c.endswith("_el") else c
        if "/sem." in c:
            base = c.replace("/sem.", "/").replace("_mutex", "")
        if base not in mapped and c not in mapped:
            try:
                os.unlink(c)
                removed.append(c)
            except FileNotFoundError:
                pass
    return removed


class RosHarness:
    """One test's ROS world: context, executor, the nodes it made."""

    def __init__(self):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.domain_id, self._domain_lock = next_domain_id()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []

    @property
    def env(self) -> dict:
        """Environment for a subprocess that must join this test's domain."""
        env = dict(os.environ)
        env["ROS_DOMAIN_ID"] = str(self.domain_id)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        return env

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name: str, **kwargs):
        from rclpy.node import Node
        return self.add(Node(name, context=self.context, **kwargs))

    def spin_until(self, predicate, timeout: float = 10.0, step: float = 0.005) -> bool:
        """Spin until ``predicate()`` is true or ``timeout`` s (wall) pass."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=step)
        return bool(predicate())

    def spin_for(self, seconds: float, step: float = 0.005) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=step)

    def close(self):
        import rclpy
        for n in self.nodes:
            try:
                self.executor.remove_node(n)
                n.destroy_node()
            except Exception:  # noqa: BLE001 - teardown must go on
                pass
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)
        self._domain_lock.close()          # the domain id is free again


@pytest.fixture
def ros():
    h = RosHarness()
    try:
        yield h
    finally:
        h.close()
