"""Every executable of interfaces.md, found the way ``ros2 run`` finds it
(ament index -> <prefix>/lib/<pkg>/<exe>), starts and joins the graph; the
colcon workspace provides the same layout."""

import os
import signal
import subprocess
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix
from diagnostic_msgs.msg import DiagnosticArray

ROOT = Path(__file__).resolve().parents[1]
EXECUTABLES = [("mml_sim", "swimmer", "swimmer"), ("mml_sim", "recorder", "recorder"),
               ("mml_field_controller", "field_generator", "field_generator"),
               ("mml_field_controller", "controller", "controller")]


def ros2_run_path(pkg, exe) -> Path:
    return Path(get_package_prefix(pkg)) / "lib" / pkg / exe


@pytest.mark.parametrize("pkg,exe,node", EXECUTABLES)
def test_ros2_run_resolves_and_starts(ros, tmp_path, pkg, exe, node):
    path = ros2_run_path(pkg, exe)
    assert os.access(path, os.X_OK), path
    args = [str(path), "--ros-args"]
    if exe == "recorder":
        args += ["-p", f"output:={tmp_path / 'r.mcap'}"]
    p = subprocess.Popen(args, env=ros.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    out = err = ""
    try:
        probe = ros.node("probe")
        up = []
        probe.create_subscription(DiagnosticArray, "/diagnostics", lambda m: up.extend(
            s.name for s in m.status), 10)
        # fully constructed and spinning: its first diagnostics (1 Hz) arrived
        assert ros.spin_until(lambda: any(s == f"mml: {node}" for s in up), 30), \
            p.poll() if p.poll() is not None else "no diagnostics"
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20)
    finally:
        p.kill()
    assert p.returncode == 0, err[-2000:]


def test_colcon_install_layout():
    install = ROOT / "ros2_ws" / "install"
    if os.environ.get("MML_SKIP_COLCON") == "1":
        pytest.fail("colcon build was skipped (MML_SKIP_COLCON=1): nothing to check")
    assert (install / "setup.bash").is_file(), "run scripts/setup.sh (it runs colcon build)"
    for pkg, exe, _ in EXECUTABLES:
        assert os.access(install / pkg / "lib" / pkg / exe, os.X_OK), (pkg, exe)
    for pkg in ("mml_msgs_py", "mml_sim", "mml_field_controller"):
        assert (install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).exists()


def test_colcon_built_swimmer_runs_whatever_python3_is_first(ros, tmp_path):
    """The colcon-installed launcher, with a python3 first on PATH that is
    not ours (as after sourcing another ROS environment), in a namespace."""
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "python3").write_text("#!/bin/sh\necho 'not the rig python' >&2\nexit 97\n")
    (fake / "python3").chmod(0o755)
    install = ROOT / "ros2_ws" / "install"
    cmd = (f"source '{install}/setup.bash' && export PATH='{fake}':$PATH && "
           f"exec '{install}/mml_sim/lib/mml_sim/swimmer' --ros-args -r __ns:=/rig7")
    p = subprocess.Popen(["bash", "-c", cmd], env=ros.env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        probe = ros.node("probe")
        diags = []
        probe.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
        # up and spinning: its first diagnostics (the name alone shows up
        # while the node is still being built, before it handles SIGINT)
        assert ros.spin_until(lambda: any(d.status[0].name == "mml: swimmer" for d in diags) or
                              p.poll() is not None, 60), "no diagnostics"
        assert p.poll() is None, p.communicate()[1][-2000:]
        st = next(d.status[0] for d in diags if d.status[0].name == "mml: swimmer")
        assert st.hardware_id == "/rig7/swimmer"
        topics = dict(probe.get_topic_names_and_types())
        assert "/rig7/mml/head/odom" in topics and "/mml/head/odom" not in topics
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=20)
    finally:
        p.kill()
    assert p.returncode == 0


@pytest.mark.parametrize("pkg,exe,node", EXECUTABLES)
def test_help_lists_every_parameter(tmp_path, pkg, exe, node):
    import importlib
    module = {"swimmer": "mml_sim.swimmer_node", "recorder": "mml_sim.recording.recorder",
              "field_generator": "mml_field_controller.field_generator_node",
              "controller": "mml_field_controller.controller_node"}[exe]
    r = subprocess.run([str(ros2_run_path(pkg, exe)), "--help"], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for name in importlib.import_module(module).SPECS:
        assert f"  {name} (default" in r.stdout
    assert list(tmp_path.iterdir()) == []          # the recorder did not start recording


@pytest.mark.parametrize("exe,arg,words", [
    ("swimmer", "real_time_factor:=0.0", ["real_time_factor", "range"]),
    ("swimmer", "preset:=foo", ["preset", "'foo' is not one of"]),
    ("swimmer", "params_file:=/dev/zero", ["params_file", "larger than"]),
    ("swimmer", "params_file:=/no/such/file.json", ["params_file", "cannot read"]),
    ("swimmer", "real_time_factor:=fast", ["real_time_factor", "expecting type"]),
    ("field_generator", "mode:=spin", ["mode", "not one of"]),
    ("controller", "waypoints:=[1.0,0.0]", ["waypoints", "outside its radius"]),
    ("controller", "waypoints:=[1.0e-5]", ["waypoints", "even number"]),
    ("recorder", "pattern:=(", ["pattern", "regular expression"]),
])
def test_bad_start_up_values_give_one_line_and_exit_2(ros, exe, arg, words):
    pkg = "mml_sim" if exe in ("swimmer", "recorder") else "mml_field_controller"
    r = subprocess.run([str(ros2_run_path(pkg, exe)), "--ros-args", "-p", arg],
                       capture_output=True, text=True, timeout=60, env=ros.env)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"{exe}: "), lines
    assert all(w in lines[0] for w in words), lines[0]


def test_empty_waypoints_at_start_up_mean_none(ros):
    """``-p waypoints:=[]`` starts an idle controller (rclpy cannot type an
    empty list; it used to be a traceback)."""
    p = subprocess.Popen([str(ros2_run_path("mml_field_controller", "controller")), "--ros-args",
                          "-p", "waypoints:=[]"], env=ros.env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        probe = ros.node("probe")
        states = []
        probe.create_subscription(DiagnosticArray, "/diagnostics", lambda m: states.extend(
            s.message for s in m.status if s.name == "mml: controller"), 10)
        assert ros.spin_until(lambda: bool(states) or p.poll() is not None, 30)
        assert states and states[0] == "idle", p.communicate()[1] if p.poll() is not None else ""
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=20)
    finally:
        p.kill()
    assert p.returncode == 0


def test_the_tests_run_the_sources_themselves():
    """The venv imports src/ (editable installs): an edit is what the next
    test run tests, and setup leaves no build/ copy of the sources in src/."""
    import mml_field_controller
    import mml_msgs_py
    import mml_sim
    for m in (mml_msgs_py, mml_sim, mml_field_controller):
        assert Path(m.__file__).resolve().is_relative_to(ROOT / "src"), m.__file__
    assert not list((ROOT / "src").glob("*/build")), "a build/ copy is left in src/"


@pytest.mark.parametrize("pkg,exe", [("mml_sim", "sweep"), ("mml_sim", "reproduce"),
                                     ("mml_sim", "bag"), ("mml_sim", "optimize"),
                                     ("mml_field_controller", "coils")])
def test_the_tools_run_from_ros2_run_and_colcon(pkg, exe):
    """The offline tools have ``ros2 run <pkg> <tool>`` launchers too, in
    the ament prefix and in the colcon workspace, and answer --help."""
    for path in (ros2_run_path(pkg, exe),
                 ROOT / "ros2_ws" / "install" / pkg / "lib" / pkg / exe):
        assert os.access(path, os.X_OK), path
        r = subprocess.run([str(path), "--help"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and "usage" in r.stdout.lower(), (path, r.stderr)
