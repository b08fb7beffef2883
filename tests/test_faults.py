"""The rig fails safe: a fault table (docs/interfaces.md, *Safety*).

For each clock mode (wall, lockstep) and coil model (ideal, helmholtz), a
steering rig -- swimmer, field generator, controller -- runs with each node
on an executor of its own in its own thread (one process each, as far as
ROS can tell), and each node in turn is stopped (its executor no longer
runs: SIGSTOP), hung (a law that never returns), fed mis-stamped messages,
and killed (destroyed) and started again.  Measured from the topics alone,
as a user would: after each fault the field (mml/field in wall mode, the
sample batches in lockstep) and, with coils, the currents
(mml/coils/currents) and the field they make (mml/field/produced) are zero
within the watchdogs' timeout plus a scheduling margin, the generator says
ERROR on mml/field/status and /diagnostics, and the field comes back when
the node does.  A second test does the same with real processes and
signals (SIGKILL, SIGSTOP / SIGCONT)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Vector3, Vector3Stamped
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState, MagneticField, TimeReference
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

import law_examples
from conftest import killed_shm
from lockstep_helpers import params
from mml_field_controller.controller_node import ControllerNode
from mml_field_controller.field_generator_node import FieldGeneratorNode
from mml_msgs_py import names, qos
from mml_msgs_py.codecs import ns_to_time
from mml_msgs_py.status import read_status
from mml_sim.swimmer_node import SwimmerNode

TIMEOUT = 0.4       # every watchdog of the rig here (s of wall time)
MARGIN = 1.6        # what the measurement allows on top: scheduling on a loaded machine
FAR = [4.0e-3, 0.0]  # a waypoint never reached: the field stays on while all is well


class NodeThread:
    """One node on an executor of its own, in a thread of its own."""

    def __init__(self, ros, node):
        self.node = node
        self.ex = SingleThreadedExecutor(context=ros.context)
        self.ex.add_node(node)
        self.run = threading.Event()
        self.run.set()
        self.alive = True
        self.th = threading.Thread(target=self._spin, daemon=True)
        self.th.start()

    def _spin(self):
        while self.alive:
            if not self.run.wait(0.02):
                continue
            try:
                self.ex.spin_once(timeout_sec=0.01)
            except Exception:  # noqa: BLE001 - the context went down at teardown
                if self.alive:
                    raise

    def stop(self):                       # SIGSTOP
        self.run.clear()

    def cont(self):                       # SIGCONT
        self.run.set()

    def kill(self):                       # SIGKILL (its endpoints go)
        self.alive = False
        self.run.set()
        self.th.join(5)
        self.ex.remove_node(self.node)
        self.node.destroy_node()
        self.ex.shutdown()


class Probe:
    """What a user sees on the topics, with the wall time it arrived."""

    def __init__(self, ros, lockstep: bool):
        self.lockstep = lockstep
        n = ros.node("probe")
        self.node = n
        self.field, self.batches, self.currents, self.produced, self.gen = [], [], [], [], []
        self.swimmer = []
        now = time.monotonic
        n.create_subscription(Vector3, names.FIELD,
                              lambda m: self.field.append((now(), math.hypot(m.x, m.y))),
                              qos.FIELD_IN)
        n.create_subscription(JointTrajectory, names.FIELD_SAMPLES, lambda m: self.batches.append(
            (now(), max(math.hypot(p.positions[0], p.positions[1]) for p in m.points))),
            qos.LOCKSTEP_IN)
        n.create_subscription(JointState, names.COIL_CURRENTS, lambda m: self.currents.append(
            (now(), max(abs(e) for e in m.effort))), qos.STATE)
        n.create_subscription(MagneticField, names.FIELD_PRODUCED, lambda m: self.produced.append(
            (now(), math.hypot(m.magnetic_field.x, m.magnetic_field.y))), qos.STATE)
        n.create_subscription(DiagnosticStatus, names.GENERATOR_STATUS,
                              lambda m: self.gen.append((now(), read_status(m))), qos.LATCHED)
        n.create_subscription(DiagnosticStatus, names.SWIMMER_STATUS,
                              lambda m: self.swimmer.append((now(), read_status(m))),
                              qos.LATCHED)
        self.heading = n.create_publisher(Vector3Stamped, names.HEADING_STAMPED, qos.LOCKSTEP)
        self.samples = n.create_publisher(JointTrajectory, names.FIELD_SAMPLES, qos.LOCKSTEP)
        self.frame = n.create_publisher(TimeReference, names.FRAME, qos.LOCKSTEP)

    @staticmethod
    def _last(log, since=-math.inf):
        got = [v for t, v in log if t >= since]
        return got[-1] if got else None

    def field_now(self, since=-math.inf):
        return self._last(self.batches if self.lockstep else self.field, since)

    def zero(self, coils: bool) -> bool:
        """The field out of the generator is zero, and so are the currents
        and the field they make."""
        f = self.field_now()
        if f is None or f > 1e-9:
            return False
        if coils:
            i, b = self._last(self.currents), self._last(self.produced)
            return i is not None and i < 1e-3 and b is not None and b < 1e-6
        return True

    def describe(self) -> str:
        last = {k: self._last(getattr(self, k)) for k in ("field", "batches", "currents",
                                                          "produced")}
        g = self._last(self.gen)
        return f"last seen {last}; generator {g and (g['level'], g.get('faults'), g['message'])}"

    def on(self, since: float) -> bool:
        """A field (over 1 mT) has come since ``since``, and the generator says no ERROR."""
        f = self.field_now(since)
        g = self._last(self.gen, since)
        return f is not None and f > 1e-3 and g is not None and g["level"] < 2

    def gen_error_since(self, since: float) -> bool:
        return any(v["level"] == 2 and v.get("faults") for t, v in self.gen if t >= since)


def _rig(ros, lockstep: bool, coils: str):
    mode = "lockstep" if lockstep else "wall"
    # (four nodes in one process: rates kept low, so that the process is
    # not saturated and what is measured is the rig's reaction)
    sw_p = {"clock_mode": mode, "field_timeout_s": TIMEOUT, "publish_rate_hz": 25.0,
            "marker_rate_hz": 0.0, "real_time_factor": 2.0 if lockstep else 1.0}
    gen_p = {"mode": "steer", "clock_mode": mode, "coil_model": coils,
             "clock_timeout_s": TIMEOUT, "heading_timeout_s": TIMEOUT, "ack_timeout_s": 2.0,
             "output_rate_hz": 100.0}
    ctl_p = {"waypoints": FAR, "law": "python:law_examples.steady",
             "feedback_timeout_s": TIMEOUT}
    make = {
        "swimmer": lambda: SwimmerNode(context=ros.context, parameter_overrides=params(sw_p)),
        "generator": lambda: FieldGeneratorNode(context=ros.context,
                                                parameter_overrides=params(gen_p)),
        "controller": lambda: ControllerNode(context=ros.context,
                                             parameter_overrides=params(ctl_p)),
    }
    return make


def _fault(ros, probe, coils, inject, recover, what):
    """Inject a fault; the field (and currents) zero within TIMEOUT + MARGIN,
    the generator ERROR; recover; the field back."""
    t0 = time.monotonic()
    inject()
    assert ros.spin_until(lambda: probe.zero(coils), TIMEOUT + MARGIN), \
        (f"{what}: the field (or the currents) not zero {TIMEOUT + MARGIN} s after the fault: "
         f"{probe.describe()}")
    took = time.monotonic() - t0
    assert ros.spin_until(lambda: probe.gen_error_since(t0), TIMEOUT + MARGIN), \
        f"{what}: the generator did not say ERROR ({[v for t, v in probe.gen if t >= t0][-1:]})"
    ros.spin_for(0.3)
    assert probe.zero(coils), f"{what}: the field came back on by itself"
    t1 = time.monotonic()
    recover()
    assert ros.spin_until(lambda: probe.on(t1), 20), f"{what}: the field did not come back"
    return took


@pytest.mark.parametrize("lockstep,coils", [(False, "ideal"), (False, "helmholtz"),
                                            (True, "ideal"), (True, "helmholtz")],
                         ids=["wall-ideal", "wall-helmholtz", "lockstep-ideal",
                              "lockstep-helmholtz"])
def test_every_fault_turns_the_field_off_and_back(ros, lockstep, coils):
    make = _rig(ros, lockstep, coils)
    probe = Probe(ros, lockstep)
    nodes = {k: NodeThread(ros, f()) for k, f in make.items()}
    with_coils = coils != "ideal"
    gen = nodes["generator"].node
    try:
        # on, and every watchdog armed (each is armed by the first message
        # of its input: the generator has heard the swimmer and the controller)
        assert ros.spin_until(lambda: probe.on(0.0) and gen.core.swimmer.seen and
                              gen.core.controller.seen, 30), "the rig never came on"
        took = {}
        for who in ("swimmer", "controller"):
            took[f"stop {who}"] = _fault(ros, probe, with_coils, nodes[who].stop,
                                         nodes[who].cont, f"stop {who}")
        took["hang the law"] = _fault(ros, probe, with_coils, law_examples.HANG.set,
                                      law_examples.HANG.clear, "hang the law")
        # mis-stamped messages are refused, counted, and change nothing
        before = dict(gen.core.refused)
        h = Vector3Stamped()
        h.header.stamp = ns_to_time((2**31 - 1) * 10**9)
        h.vector.x = 1.0
        probe.heading.publish(h)
        if lockstep:
            fr = TimeReference(source="odometry")
            fr.header.stamp = ns_to_time((2**31 - 1) * 10**9)
            probe.frame.publish(fr)
        batch = JointTrajectory(joint_names=list(names.FIELD_JOINTS))
        batch.header.stamp = ns_to_time((2**31 - 1) * 10**9)
        batch.points = [JointTrajectoryPoint(positions=[0.03, 0.0, 0.0]),
                        JointTrajectoryPoint(positions=[0.03, 0.0, 0.0])]
        batch.points[1].time_from_start.nanosec = 10_000_000
        sw = nodes["swimmer"].node
        rejected = sw.rig.stats["rejected_batches"]
        probe.samples.publish(batch)
        want = {"future"} | ({"future_frame"} if lockstep else set())
        assert ros.spin_until(lambda: all(gen.core.refused.get(k, 0) > before.get(k, 0)
                                          for k in want)
                              and sw.rig.stats["rejected_batches"] > rejected, 10)
        t_mis = time.monotonic()
        ros.spin_for(1.0)
        assert probe.on(t_mis) and not sw.rig.broken, "a mis-stamped message changed the run"
        # killed and started again
        for who in ("controller", "swimmer"):
            def kill(w=who):
                nodes[w].kill()

            def restart(w=who):
                nodes[w] = NodeThread(ros, make[w]())
                # (armed again only by the new node's first status)
                peer = {"swimmer": gen.core.swimmer, "controller": gen.core.controller}[w]
                assert ros.spin_until(lambda: peer.dog.armed and not peer.gone, 20)
            took[f"kill {who}"] = _fault(ros, probe, with_coils, kill, restart, f"kill {who}")
        # the generator killed: the swimmer holds zero field (wall), or stands
        # (lockstep: no samples), and says so
        t0 = time.monotonic()
        nodes["generator"].kill()

        def swimmer_safe():
            s = probe._last(probe.swimmer, t0)
            if s is None:
                return False
            if lockstep:
                return s["level"] == 2 and s["state"] == "waiting"
            return s["level"] == 2 and float(s["field_x_t"]) == 0.0 \
                and float(s["field_y_t"]) == 0.0
        assert ros.spin_until(swimmer_safe, TIMEOUT + MARGIN + 1.0), \
            "the swimmer did not go safe without its generator"
        took["kill generator"] = time.monotonic() - t0
        t1 = time.monotonic()
        nodes["generator"] = NodeThread(ros, make["generator"]())
        assert ros.spin_until(lambda: probe.on(t1), 20), "the field did not come back"
        print(f"\n{'lockstep' if lockstep else 'wall'} / {coils}: field zero after "
              + ", ".join(f"{k} {v:.2f} s" for k, v in took.items()))
    finally:
        law_examples.HANG.clear()
        for nt in nodes.values():
            if nt.alive:
                nt.kill()


# ------------------------------------------------------- real processes
def _start(exe, args, env):
    return subprocess.Popen([os.path.join(os.path.dirname(sys.executable), exe), "--ros-args",
                             *sum((["-p", f"{k}:={v}"] for k, v in args.items()), [])],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)


@pytest.mark.parametrize("lockstep,coils,victim,sig", [
    (False, "helmholtz", "swimmer", signal.SIGKILL),
    (True, "ideal", "controller", signal.SIGSTOP),
], ids=["wall-helmholtz-SIGKILL-swimmer", "lockstep-ideal-SIGSTOP-controller"])
def test_signals_to_real_processes(ros, lockstep, coils, victim, sig):
    mode = "lockstep" if lockstep else "wall"
    env = ros.env
    procs = {
        "swimmer": _start("mml-swimmer", {"clock_mode": mode, "field_timeout_s": TIMEOUT,
                                          "publish_rate_hz": 50.0, "marker_rate_hz": 0.0,
                                          "real_time_factor": 3.0 if lockstep else 1.0}, env),
        "generator": _start("mml-field-generator", {
            "mode": "steer", "clock_mode": mode, "coil_model": coils,
            "clock_timeout_s": TIMEOUT, "heading_timeout_s": TIMEOUT}, env),
        "controller": _start("mml-controller", {
            "waypoints": "[4.0e-3,0.0]", "feedback_timeout_s": TIMEOUT}, env),
    }
    probe = Probe(ros, lockstep)
    try:
        heard = lambda: (probe._last(probe.gen) or {}).get("swimmer_heard") == "true" and \
            probe._last(probe.gen).get("controller_heard") == "true"       # noqa: E731
        assert ros.spin_until(lambda: probe.on(0.0) and heard(), 60), "the rig never came on"
        t0 = time.monotonic()
        if sig == signal.SIGKILL:
            # held still while its shared-memory files are noted, so that it
            # cannot open one more between the note and the kill (a file
            # left that way failed a CI run's leak check once)
            os.kill(procs[victim].pid, signal.SIGSTOP)
            killed_shm(procs[victim].pid)
        os.kill(procs[victim].pid, sig)
        assert ros.spin_until(lambda: probe.zero(coils != "ideal"), TIMEOUT + MARGIN + 1.0), \
            f"{sig.name} {victim}: the field not zero: {probe.describe()}"
        took = time.monotonic() - t0
        assert ros.spin_until(lambda: probe.gen_error_since(t0), MARGIN)
        print(f"\n{mode} / {coils}: {sig.name} of the {victim}: field and currents zero after "
              f"{took:.2f} s")
        t1 = time.monotonic()
        if sig == signal.SIGSTOP:
            os.kill(procs[victim].pid, signal.SIGCONT)
        else:
            procs[victim].wait(10)
            procs[victim] = _start("mml-swimmer", {
                "clock_mode": mode, "field_timeout_s": TIMEOUT, "publish_rate_hz": 50.0,
                "marker_rate_hz": 0.0}, env)
        assert ros.spin_until(lambda: probe.on(t1), 60), "the field did not come back"
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGCONT)
                os.killpg(p.pid, signal.SIGINT)
        slow = []
        for name, p in procs.items():
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                slow.append(name)
                killed_shm(p.pid)
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
        assert not slow, f"{slow} did not stop on SIGINT within 15 s"
