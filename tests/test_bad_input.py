"""Every user error is one line and exit 2, never a traceback (issue: fail
safe, *Exit 2 with one line*): a table of bad start-up values and files for
the nodes (real processes, as a user starts them), and of bad command
lines for the tools (their ``main``, in this process)."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

from mml_sim.model.params import table1
from test_executables import ros2_run_path

HERE = Path(__file__).resolve().parent


def _files(tmp: Path) -> dict:
    """The bad files of the table, by name."""
    f = {}
    f["deep"] = tmp / "deep.json"
    f["deep"].write_text("[" * 100_000 + "]" * 100_000)
    d = table1().to_dict()
    d["lengths"][0] = 10 ** 400
    f["bigint"] = tmp / "bigint.json"
    f["bigint"].write_text(json.dumps(d))
    d = table1().to_dict()
    d["lengths"] = [1e300] * len(d["lengths"])
    f["long"] = tmp / "long.json"
    f["long"].write_text(json.dumps(d))
    from mml_field_controller.coilsys import helmholtz
    base = helmholtz().to_dict()
    for name, key, value in (("wire0", "wire_diameter_m", 0.0), ("wind0", "winding_radius_m", 0.0),
                             ("radius", "radius_m", 1e300), ("turns", "turns", 10 ** 400)):
        c = json.loads(json.dumps(base))
        for coil in c["coils"]:
            coil.pop("resistance_ohm", None)
            coil.pop("inductance_h", None)
            coil["wire_diameter_m"] = 1e-3
            coil[key] = value
        f[name] = tmp / f"coil_{name}.json"
        f[name].write_text(json.dumps(c))
    mods = tmp / "mods"
    mods.mkdir()
    (mods / "raising_law.py").write_text("raise RuntimeError('broken at import')\n")
    (mods / "exiting_law.py").write_text("import sys\nsys.exit(4)\n")
    f["mods"] = mods
    return f


NODE_CASES = [
    ("swimmer", "real_time_facter:=5.0", ["unknown parameter", "did you mean 'real_time_factor'"]),
    ("swimmer", "params_file:={deep}", ["params_file", "nested too deeply"]),
    ("swimmer", "params_file:={bigint}", ["params_file", "lengths"]),
    ("swimmer", "params_file:={long}", ["params_file", "lengths", "must lie in"]),
    ("swimmer", "swimmers:=['b={deep}']", ["swimmers", "nested too deeply"]),
    ("field_generator", "coil_model:=/dev/zero", ["coil_model", "larger than"]),
    ("field_generator", "coil_model:={wire0}", ["coil_model", "wire_diameter_m"]),
    ("field_generator", "coil_model:={wind0}", ["coil_model", "winding_radius_m"]),
    ("field_generator", "coil_model:={radius}", ["coil_model", "radius_m"]),
    ("field_generator", "coil_model:={turns}", ["coil_model", "turns"]),
    ("field_generator", "ouput_rate_hz:=100.0", ["unknown parameter", "'output_rate_hz'"]),
    ("controller", "law:=python:raising_law.f", ["law", "RuntimeError", "broken at import"]),
    ("controller", "law:=python:exiting_law.f", ["law", "SystemExit"]),
    ("controller", "law:=python:law_examples.nothing_here", ["law", "no 'nothing_here'"]),
    ("recorder", "queue_dept:=10", ["unknown parameter", "'queue_depth'"]),
]


def test_bad_start_up_values_and_files_table(ros, tmp_path):
    """Every node started with each bad value: exit 2, one line naming the
    parameter and the reason, no traceback, within seconds (a device is
    never read whole).  The cases run side by side."""
    f = _files(tmp_path)
    env = dict(ros.env)
    env["PYTHONPATH"] = os.pathsep.join([str(f["mods"]), str(HERE), env.get("PYTHONPATH", "")])
    procs = []
    for exe, arg, words in NODE_CASES:
        pkg = "mml_sim" if exe in ("swimmer", "recorder") else "mml_field_controller"
        a = arg.format(**{k: v for k, v in f.items()})
        procs.append((exe, a, words, time.monotonic(), subprocess.Popen(
            [str(ros2_run_path(pkg, exe)), "--ros-args", "-p", a], env=env,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
    bad = []
    for exe, a, words, t0, p in procs:
        out, err = p.communicate(timeout=120)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        if not (p.returncode == 2 and "Traceback" not in err and len(lines) == 1
                and lines[0].startswith(f"{exe}: ") and all(w in lines[0] for w in words)):
            bad.append((exe, a, p.returncode, err[-600:]))
    assert not bad, bad


def _tool(capsys, main, argv):
    """(exit code, stderr lines) of a tool's main in this process."""
    code = main(argv)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    return code, err


def _mcap_with(tmp: Path, type_name: str, data: bytes) -> Path:
    """A foreign MCAP: one channel of ``type_name`` with one message ``data``."""
    from mml_sim.recording.writer import McapWriter
    p = tmp / f"foreign_{type_name.replace('/', '_')}.mcap"
    with open(p, "wb") as fh:
        w = McapWriter(fh, compression="none")
        w.add_schema(1, type_name, "ros2msg", b"float64 x\n")
        w.add_channel(1, 1, "/mml/field", "cdr", {})
        w.add_message(1, 0, 1, 1, data)
        w.finish()
    return p


def test_bad_command_lines_table(tmp_path, capsys):
    from mml_field_controller import client, coilsys, demo
    from mml_sim.recording import bag
    from mml_sim.studies import optimize, reproduce, sweep
    blocked = tmp_path / "a_file"
    blocked.write_text("x")
    unwritable = str(blocked / "out")           # a folder inside a file: never writable
    text = tmp_path / "notes.txt"
    text.write_text("hello\n" * 10)
    png = tmp_path / "x.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    eight = tmp_path / "eight.bin"
    eight.write_bytes(b"12345678")
    bad_cdr = _mcap_with(tmp_path, "geometry_msgs/msg/Vector3", b"\x00\x01\x00\x00\x01")
    no_type = _mcap_with(tmp_path, "no_such_pkg/msg/Nope", b"\x00\x01\x00\x00" + b"\0" * 24)
    cases = [
        (bag.main, ["info", str(text)], "not an MCAP"),
        (bag.main, ["info", str(png)], "not an MCAP"),
        (bag.main, ["info", str(eight)], "not an MCAP"),
        (bag.main, ["play", str(text)], "not an MCAP"),
        (bag.main, ["recover", str(png)], "not an MCAP"),
        (bag.main, ["export", str(bad_cdr), "/mml/field", "-o", str(tmp_path / "a.csv")],
         "not valid CDR"),
        (bag.main, ["export", str(no_type), "/mml/field", "-o", str(tmp_path / "b.csv")],
         "not installed"),
        (sweep.main, ["--freqs", "1e9"], "--freqs"),
        (sweep.main, ["--bx", "1e300"], "--bx"),
        (sweep.main, ["--rtol", "nan"], "--rtol"),
        (optimize.main, ["--out", unwritable], "--out"),
        (optimize.main, ["--report", unwritable + "/r.md"], "--report"),
        (coilsys.main, ["--out", unwritable], "--out"),
        (reproduce.main, ["--out", unwritable], "--out"),
        (demo.main, ["--sim-time", "-5"], "--sim-time"),
        (demo.main, ["--sim-time", "nan"], "--sim-time"),
        (demo.main, ["--out", unwritable], "--out"),
        (demo.main, ["--flow", "nan", "0"], "--flow"),
        (demo.main, ["--flow", "0", "5e3"], "--flow"),
        (client.wait_main, ["--timeout", "-1"], "--timeout"),
    ]
    bad = []
    for main, argv, word in cases:
        t0 = time.monotonic()
        code, err = _tool(capsys, main, argv)
        if not (code == 2 and len(err) == 1 and word in err[0] and time.monotonic() - t0 < 30):
            bad.append((main.__module__, argv, code, err))
    assert not bad, bad


def test_the_demo_finds_the_rig_without_the_ament_environment(tmp_path):
    """mml-demo run without scripts/env.sh (no AMENT_PREFIX_PATH): the
    executables are found where setup installed them."""
    env = {k: v for k, v in os.environ.items() if k != "AMENT_PREFIX_PATH"}
    r = subprocess.run([sys.executable, "-c",
                        "from mml_field_controller.demo import executable as e; "
                        "print(e('mml_sim', 'swimmer'))"], env=env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert os.access(r.stdout.strip(), os.X_OK)


def test_a_corrupt_chunk_is_never_laundered(tmp_path):
    """One flipped byte inside a chunk: ``recover`` leaves that chunk out and
    says so (it is not rewritten under a fresh CRC); the reader refuses it."""
    from mml_sim.recording import bagfile as mcap_io
    from mml_sim.recording.writer import McapWriter
    src = tmp_path / "ok.mcap"
    with open(src, "wb") as fh:
        w = McapWriter(fh, compression="none", chunk_size=1024)
        w.add_schema(1, "geometry_msgs/msg/Vector3", "ros2msg", b"float64 x\nfloat64 y\n"
                     b"float64 z\n")
        w.add_channel(1, 1, "/mml/field", "cdr", {})
        for k in range(400):
            w.add_message(1, k, k, k, b"\x00\x01\x00\x00" + struct.pack("<3d", k, 0.0, 0.0))
        w.finish()
    raw = bytearray(src.read_bytes())
    at = raw.find(struct.pack("<3d", 200.0, 0.0, 0.0))
    raw[at + 3] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(raw))
    r = mcap_io.recover(bad, tmp_path / "out.mcap")
    assert r.corrupt_chunks == 1 and 0 < r.messages < 400
    xs = [struct.unpack("<3d", m.data[4:])[0] for _, _, m in
          mcap_io.iter_messages(tmp_path / "out.mcap")]
    assert 200.0 not in xs and xs == sorted(xs)
