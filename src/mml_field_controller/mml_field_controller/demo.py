"""The main demo: the whole rig, closed loop, as separate processes.

    mml-demo [--lockstep] [--sim-time 90] [--rtf 3] [--out out/] [--law corner|lookahead|mpc]
             [--waypoints x0 y0 ...] [--flow VX VY] [--space]

Starts the four executables the way ``ros2 run`` finds them
(<prefix>/lib/<pkg>/<exe> via the ament index): swimmer, field_generator
(steer mode), controller and recorder, and sends the controller its
waypoints (a 100 um square by default) with the scripting client.  The
swimmer starts paused and resumes once every node has subscribed to what it
needs and the controller has the path; it pauses itself at ``--sim-time`` (run_until_s), then the demo
stops them with SIGINT (the recorder closes its file), reads the recording
back and writes a PNG of the head path against the waypoints and a summary.

``--lockstep`` (or MML_LOCKSTEP=1) runs the rig in lockstep: as fast as the
loop goes (``--rtf`` is then the most allowed, default 1000), and the same
numbers on every run and every machine.

``--space``: the swimmer in space (the 3D chain; swimmer, generator and
controller in ``dims`` 3), waypoints x y z (default: the square climbing 20
um per leg and coming back down, :data:`CLIMB_UM`); the summary adds the
closest approach in space and the plot the height.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SQUARE_UM = [105, 0, 105, 100, 5, 100, 5, 0]
CLIMB_UM = [105, 0, 20, 105, 100, 40, 5, 100, 20, 5, 0, 10]     # --space
# where the swimmer starts (head free end, um): not on a waypoint, so that
# reaching the last one (5, 0) means coming back, not starting there
START_UM = (-20.0, 0.0)
TOLERANCE_M = 5e-6                 # the controller's arrival tolerance
# Lockstep runs ten times faster than real time, so each message per
# simulated second costs ten per wall second in every process (rclpy: a
# few hundred us each); these rates keep the loop's path as good as at
# 50 Hz (offline: every waypoint within 5 um, the same arrival times to
# 0.5 s) with half the messages.  Control latency: 160-200 ms.
# The generator's defaults (40 ms batches sent 160 ms ahead: four batches,
# so the swimmer never waits while the controller and the generator answer).
LOCKSTEP_SWIMMER = {"publish_rate_hz": 25.0, "marker_rate_hz": 10.0}
LOCKSTEP_GENERATOR = {"batch_s": 0.04, "lead_s": 0.16}
LOCKSTEP_CONTROLLER = {"feedback_timeout_s": 30.0}


def executable(pkg: str, exe: str) -> str:
    """Resolve an executable as ``ros2 run`` does (the ament index); without
    an index in the environment (``scripts/env.sh`` not sourced), the
    prefix this interpreter runs in, where setup installs the launchers."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        prefix = Path(get_package_prefix(pkg))
    except (PackageNotFoundError, KeyError, EnvironmentError):
        prefix = Path(sys.prefix)
    path = prefix / "lib" / pkg / exe
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f"{path} is missing or not executable")
    return str(path)


def start(pkg, exe, params: dict, log: Path, env) -> subprocess.Popen:
    """Start one executable with ROS parameters; its output goes to ``log``."""
    args = [executable(pkg, exe), "--ros-args"]
    for k, v in params.items():
        if isinstance(v, list):
            v = "[" + ",".join(repr(float(x)) for x in v) + "]"
        elif isinstance(v, bool):
            v = str(v).lower()
        args += ["-p", f"{k}:={v}"]
    with open(log, "w") as f:      # the child keeps its own descriptor
        return subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)


def _check_alive(procs) -> None:
    for name, p in procs.items():
        if p.poll() is not None:
            raise RuntimeError(f"{name} exited early with code {p.returncode}")


def _drain_recorder(node, recorded: dict, expect_odometry: int) -> None:
    """The swimmer has paused at the target: let the recorder take what is
    still on its way before it is stopped (its counts stop growing and
    match what the swimmer's diagnostics say it published)."""
    import rclpy
    key = "/mml/head/odom written"
    t_wait, last_n, still = time.monotonic(), -1, time.monotonic()
    while time.monotonic() - t_wait < 30.0:
        rclpy.spin_once(node, timeout_sec=0.1)
        n = int(recorded.get(key, -1))
        if n != last_n:
            last_n, still = n, time.monotonic()
        if last_n >= expect_odometry or time.monotonic() - still > 3.0:
            break


def wait_sim_time(target_s: float, timeout_s: float, procs, subscribed=(),
                  odometry_readers: int = 1, waypoints=None,
                  expect_odometry: int = 0) -> tuple[float, float]:
    """Resume the (paused) swimmer once every (topic, node) in ``subscribed``
    has that node subscribed (the recorder, so that the recording starts
    with the swimmer), the loop is connected (:meth:`.client.RigNavigator.
    wait_for_rig`, what ``mml-wait`` does; ``odometry_readers`` readers of
    the swimmer's odometry) and the controller has taken ``waypoints`` (sent
    with the scripting client); then listen to /clock until it reaches
    target, printing the client's feedback.  Returns (the last sim time, the
    wall seconds from the resume)."""
    import rclpy
    from rosgraph_msgs.msg import Clock

    from mml_msgs_py import names, qos
    from mml_msgs_py.codecs import time_to_ns
    rclpy.init()
    node = rclpy.create_node("mml_demo_watch")
    last = {"t": 0.0}
    node.create_subscription(Clock, names.CLOCK, lambda m: last.__setitem__(
        "t", time_to_ns(m.clock) * 1e-9), qos.CLOCK)
    recorded: dict = {}

    def on_diag(msg):
        for st in msg.status:
            if st.name == "mml: recorder":
                recorded.update({kv.key: kv.value for kv in st.values})
    from diagnostic_msgs.msg import DiagnosticArray
    node.create_subscription(DiagnosticArray, names.DIAGNOSTICS, on_diag, qos.DIAGNOSTICS)
    # the client's publisher exists before the wait, so the recorder has
    # subscribed to the path too when it goes out
    from .client import RigNavigator
    nav = RigNavigator(node=node, spin=lambda dt: rclpy.spin_once(node, timeout_sec=dt))
    t0 = time.monotonic()
    shown = -10.0
    try:
        def matched(topic, who):
            return any(i.node_name == who for i in node.get_subscriptions_info_by_topic(topic))
        # the recorder has subscribed (the recording starts with the swimmer) ...
        while not all(matched(t, who) for t, who in subscribed):
            rclpy.spin_once(node, timeout_sec=0.1)
            _check_alive(procs)
            if time.monotonic() - t0 > 60.0:
                raise TimeoutError(f"not all of {list(subscribed)} subscribed")
        # ... and the loop is connected, as mml-wait sees it
        nav.wait_for_rig(60.0, odometry_readers=odometry_readers)
        if waypoints is not None:
            nav.follow_waypoints([tuple(w) for w in waypoints], timeout_s=60.0)
        nav.resume(30.0)
        t_run = time.monotonic()
        while last["t"] < target_s - 1e-9:
            rclpy.spin_once(node, timeout_sec=0.1)
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"simulated time stuck at {last['t']:.1f} s")
            _check_alive(procs)
            if last["t"] - shown >= 10.0:
                shown = last["t"]
                f = nav.feedback()
                print(f"  simulated {last['t']:6.1f} / {target_s:.0f} s "
                      f"(wall {time.monotonic() - t0:5.1f} s): {f['state']}, waypoint "
                      f"{f['waypoint_index'] + 1}/{f['waypoints']}, "
                      f"{f['distance_m'] * 1e6:.1f} um to go", flush=True)
        print(f"  controller: {nav.result()} ({nav.feedback()['reached']} reached)", flush=True)
        _drain_recorder(node, recorded, expect_odometry)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return last["t"], time.monotonic() - t_run


def summarise(bag_path: Path, waypoints: np.ndarray, png: Path, wall_s: float, sim_s: float,
              run_wall_s: float | None = None, clock_mode: str = "wall"):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mml_sim.recording import bag, bagfile as mcap_io
    from mml_sim.model.averages import period_means
    od = bag.to_numpy(bag_path, "/mml/head/odom")
    x, y = od["pose.pose.position.x"], od["pose.pose.position.y"]
    z = od["pose.pose.position.z"]
    # simulated time (the stamps), not when the messages happened to be sent
    t = od["header.stamp.sec"] + od["header.stamp.nanosec"] * 1e-9
    order = np.argsort(t, kind="stable")
    t, x, y, z = t[order], x[order], y[order], z[order]
    xy = np.stack([x, y], 1)
    space = waypoints.shape[1] == 3
    # cycle-averaged path (time average over each 8 Hz period) and the
    # closest approach per waypoint (in space with the height)
    _, avg = period_means(t, xy, 0.125)
    t3, avg3 = period_means(t, np.stack([x, y, z], 1), 0.125)
    misses = [float(np.min(np.linalg.norm((avg3 if space else avg) - w, axis=1)))
              for w in waypoints]
    # how well the path was followed, from the recorded odometry alone (in
    # space: its x-y part, which the planar law steers)
    from .tracking import measure
    track = measure(t, xy, waypoints[:, :2], period=0.125, tolerance_m=TOLERANCE_M)
    if space:                           # x-y above, the height below
        fig, (ax, az) = plt.subplots(2, 1, figsize=(6.5, 8.2), height_ratios=[3, 1])
    else:
        fig, ax = plt.subplots(figsize=(6.5, 6))
    ax.plot(x * 1e6, y * 1e6, lw=0.5, color="0.6", label="head (/mml/head/odom)")
    ax.plot(avg[:, 0] * 1e6, avg[:, 1] * 1e6, lw=1.5, color="C0", label="cycle average")
    ax.plot(waypoints[:, 0] * 1e6, waypoints[:, 1] * 1e6, "s", ms=9, mfc="none", mec="C3",
            label="waypoints")
    for i, w in enumerate(waypoints):
        ax.annotate(f"{i + 1}", w[:2] * 1e6, textcoords="offset points", xytext=(6, 6),
                    color="C3")
    ax.set(xlabel="x (um)", ylabel="y (um)", aspect="equal",
           title=f"mml rig, closed loop ({clock_mode}): {sim_s:.0f} s simulated in "
                 f"{run_wall_s or wall_s:.0f} s")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=3, fontsize=8)
    if space:
        az.plot(t, z * 1e6, lw=0.5, color="0.6")
        az.plot(t3, avg3[:, 2] * 1e6, lw=1.5, color="C0")
        for i, w in enumerate(waypoints):
            az.axhline(w[2] * 1e6, lw=0.4, ls=":", color="C3")
            az.annotate(f"{i + 1}", (t[-1], w[2] * 1e6), textcoords="offset points",
                        xytext=(3, 0), color="C3", fontsize=7)
        az.set(xlabel="t (s)", ylabel="z (um)")
    fig.tight_layout()
    fig.savefig(png, dpi=130)
    plt.close(fig)
    info = mcap_io.info(bag_path)
    dist = float(np.sum(np.hypot(*np.diff(avg, axis=0).T))) if len(avg) > 1 else 0.0
    run = run_wall_s if run_wall_s else wall_s
    return {"recording": str(bag_path), "plot": str(png), "clock_mode": clock_mode,
            "simulated_s": sim_s, "wall_s": wall_s, "run_wall_s": run,
            "real_time_factor": sim_s / run, "real_time_factor_with_startup": sim_s / wall_s,
            "messages": info.messages, "topics": {k: v["count"] for k, v in info.topics.items()},
            "closest_approach_um": [round(m * 1e6, 2) for m in misses],
            "in_space": bool(space),
            "tracking": track.as_dict(),
            "path_length_um": round(dist * 1e6, 1),
            "mean_speed_um_s": round(dist / max(sim_s, 1e-9) * 1e6, 2)}


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mml-demo", description="the whole rig, closed loop")
    ap.add_argument("--sim-time", type=float, default=90.0, help="simulated seconds")
    ap.add_argument("--lockstep", action="store_true",
                    default=os.environ.get("MML_LOCKSTEP", "") not in ("", "0"),
                    help="lockstep clock: deterministic, as fast as the loop goes "
                         "(also MML_LOCKSTEP=1)")
    ap.add_argument("--rtf", type=float, default=None,
                    help="real-time factor of the swimmer (wall: 3; lockstep: the most allowed, "
                         "1000)")
    ap.add_argument("--out", default="out", help="folder for the MCAP, PNG and summary")
    ap.add_argument("--waypoints", type=float, nargs="*", default=None,
                    help="x0 y0 x1 y1 ... in micrometres (default: a 100 um square); with "
                         "--space x0 y0 z0 x1 ...")
    ap.add_argument("--space", action="store_true",
                    help="the swimmer in space (dims 3): waypoints with z (default: a square "
                         "that climbs 20 um per leg and comes down)")
    ap.add_argument("--law", default="corner",
                    help="the controller's guidance law (corner, lookahead, mpc, "
                         "python:module.function)")
    ap.add_argument("--flow", type=float, nargs=2, default=None, metavar=("VX", "VY"),
                    help="a uniform background flow in the swimmer's medium (um/s; the "
                         "swimmer's flow_m_s)")
    ap.add_argument("--wait-for", action="append", default=[], metavar="NODE",
                    help="also wait until NODE subscribes to /mml/head/odom before the swimmer "
                         "starts (e.g. a viewer); repeatable")
    return ap


def _check_args(a) -> str | None:
    """The reason the arguments or the installation cannot run, or None."""
    from mml_msgs_py.files import check_range, writable_dir
    try:
        check_range("--sim-time", a.sim_time, 0.1, 1e5)
        if a.rtf is not None:
            check_range("--rtf", a.rtf, 0.01, 1000.0)
        writable_dir(a.out)
        if a.flow is not None:
            for v in a.flow:
                check_range("--flow", v, -1e3, 1e3)
            if a.space:
                raise ValueError("--flow: not with --space (the swimmer in space has no flow)")
        for pkg, exe in (("mml_sim", "swimmer"), ("mml_sim", "recorder"),
                         ("mml_field_controller", "field_generator"),
                         ("mml_field_controller", "controller")):
            executable(pkg, exe)
    except (ValueError, FileNotFoundError) as exc:
        return str(exc)
    return None


def _start_rig(a, mode: str, rtf: float, bag_path: Path, out: Path, env: dict,
               procs: dict) -> None:
    """The four processes into ``procs`` as they start (the caller stops
    what started if one fails), the swimmer last and paused: the recording
    and the loop start with it."""
    sim = {"use_sim_time": True}
    # (lockstep: the frames and the stamped heading repeat what /clock,
    # /mml/head/odom and /mml/heading hold; left out, they save the
    # recorder a third of its work; its log time is /clock's: the file's
    # timeline is the rig's simulated time)
    pattern = r"^/mml/(?!frame$|heading/stamped$).*|^/clock$|^/diagnostics$" if a.lockstep \
        else r"^/mml/.*|^/clock$|^/diagnostics$"
    procs["recorder"] = start("mml_sim", "recorder", {
        "output": str(bag_path), "pattern": pattern, "use_sim_time": True},
        out / "recorder.log", env)
    # (lockstep: a delayed DDS message must not trip the controller's
    # wall-clock safety mid-run; a stopped swimmer stops the loop anyway;
    # no waypoints yet: the demo sends them with the scripting client)
    space = {"dims": 3} if a.space else {}
    procs["controller"] = start("mml_field_controller", "controller", {
        "law": a.law, **space, **(LOCKSTEP_CONTROLLER if a.lockstep else sim)},
        out / "controller.log", env)
    procs["field_generator"] = start("mml_field_controller", "field_generator", {
        "mode": "steer", "clock_mode": mode, **space,
        **(LOCKSTEP_GENERATOR if a.lockstep else sim)},
        out / "field_generator.log", env)
    procs["swimmer"] = start("mml_sim", "swimmer", {
        "clock_mode": mode, "real_time_factor": rtf, "start_paused": True, **space,
        "initial_x_m": START_UM[0] * 1e-6, "initial_y_m": START_UM[1] * 1e-6,
        "run_until_s": a.sim_time,
        **({"flow_m_s": [v * 1e-6 for v in a.flow]} if a.flow else {}),
        **(LOCKSTEP_SWIMMER if a.lockstep else {"publish_rate_hz": 50.0})},
        out / "swimmer.log", env)


def _stop_rig(procs: dict) -> None:
    for name in ("swimmer", "field_generator", "controller", "recorder"):
        p = procs.get(name)
        if p is not None and p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in procs.values():
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)


def _print_summary(s: dict) -> None:
    print("\nsummary")
    for k, v in s.items():
        print(f"  {k:22s} {v}")
    tr = s["tracking"]
    print(f"\n  every waypoint reached in order (within {TOLERANCE_M * 1e6:g} um): "
          f"{'yes' if tr['reached_in_order'] else 'no'}; cross-track RMS "
          f"{tr['cross_track_rms_um']} um, max {tr['cross_track_max_um']} um; "
          f"final error {tr['final_error_um']} um")


def main(argv=None):
    ap = _parser()
    a = ap.parse_args(argv)
    k = 3 if a.space else 2
    wp_um = a.waypoints if a.waypoints else (CLIMB_UM if a.space else SQUARE_UM)
    if len(wp_um) % k or not all(np.isfinite(wp_um)):
        ap.error("--waypoints needs finite x y z triples (--space)" if a.space else
                 "--waypoints needs finite x y pairs")
    why = _check_args(a)
    if why is not None:
        print(f"mml-demo: {why}", file=sys.stderr)
        return 2
    waypoints = np.reshape(np.array(wp_um, dtype=float) * 1e-6, (-1, k))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    bag_path = out / f"demo_{time.strftime('%Y%m%d_%H%M%S')}.mcap"
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    mode = "lockstep" if a.lockstep else "wall"
    rtf = a.rtf if a.rtf is not None else (1000.0 if a.lockstep else 3.0)
    print(f"mml demo ({mode}): {len(waypoints)} waypoints, {a.sim_time:.0f} s simulated at "
          f"real-time factor {'<= ' if a.lockstep else ''}{rtf:g} "
          f"(ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')})", flush=True)
    procs = {}
    t0 = time.monotonic()
    run_wall = None
    try:
        _start_rig(a, mode, rtf, bag_path, out, env, procs)
        need = [("/mml/head/odom", "recorder"), ("/mml/segments", "recorder"),
                ("/clock", "recorder"), ("/mml/waypoints", "recorder")]
        need += [("/mml/head/odom", who) for who in a.wait_for]
        if not a.lockstep:
            need += [("/mml/heading", "field_generator")]
        rate = LOCKSTEP_SWIMMER["publish_rate_hz"] if a.lockstep else 50.0
        sim_s, run_wall = wait_sim_time(a.sim_time, timeout_s=90 + 5 * a.sim_time / min(rtf, 10.0),
                                        procs=procs, subscribed=need,
                                        # the recorder, the controller, any --wait-for
                                        odometry_readers=2 + len(a.wait_for),
                                        waypoints=waypoints,
                                        expect_odometry=int(round(a.sim_time * rate)) + 1)
    finally:
        _stop_rig(procs)
    wall = time.monotonic() - t0
    s = summarise(bag_path, waypoints, out / "demo_path.png", wall, sim_s, run_wall, mode)
    (out / "demo_summary.json").write_text(json.dumps(s, indent=2))
    _print_summary(s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
