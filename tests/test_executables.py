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


def test_colcon_built_swimmer_runs(ros):
    install = ROOT / "ros2_ws" / "install"
    cmd = f"source '{install}/setup.bash' && exec '{install}/mml_sim/lib/mml_sim/swimmer'"
    p = subprocess.Popen(["bash", "-c", cmd], env=ros.env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        probe = ros.node("probe")
        diags = []
        probe.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
        # up and spinning: its first diagnostics (the name alone shows up
        # while the node is still being built, before it handles SIGINT)
        assert ros.spin_until(lambda: any(d.status[0].name == "mml: swimmer" for d in diags), 60)
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=20)
    finally:
        p.kill()
    assert p.returncode == 0
