"""Progress bars: drawn on a terminal, never with --json and never into a pipe.

Each command runs in its own process with stderr on a pseudo-terminal, as in a shell.
"""

from __future__ import annotations

import fcntl
import json
import os
import pty
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest


def run_on_a_terminal(*args: str, cwd: Path) -> tuple[int, str, str]:
    """(exit code, stdout, what reached the terminal on stderr) of ``contactlab ARGS``."""
    main, terminal = pty.openpty()
    # 24 rows of 100 columns: a new pty has none, and tqdm then draws an empty line.
    fcntl.ioctl(terminal, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    env = os.environ | {"PYTHONPATH": str(Path(__file__).parents[3])}
    proc = subprocess.Popen(
        [sys.executable, "-m", "api", *args],
        stdout=subprocess.PIPE,
        stderr=terminal,
        stdin=subprocess.DEVNULL,
        cwd=cwd,
        env=env,
    )
    os.close(terminal)
    seen = bytearray()
    while True:
        try:
            chunk = os.read(main, 65536)
        except OSError:  # EIO: the child closed its end
            break
        if not chunk:
            break
        seen += chunk
    stdout = proc.stdout.read().decode() if proc.stdout else ""
    code = proc.wait(timeout=300)
    os.close(main)
    return code, stdout, seen.decode(errors="replace")


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> tuple[Path, str, str]:
    """A 20 s log written by ``simulate`` on a terminal: (folder, stdout, terminal)."""
    root = tmp_path_factory.mktemp("progress")
    code, out, seen = run_on_a_terminal(
        "simulate", "run.bag", "--format", "rosbag1", "--duration", "20", cwd=root
    )
    assert code == 0, seen
    return root, out, seen


def test_simulate_draws_a_bar_of_messages_on_a_terminal(simulated) -> None:
    _, out, seen = simulated
    assert "simulating run.bag" in seen and "msg" in seen and "%|" in seen
    assert "%|" not in out  # the bar never reaches stdout


def test_ingest_and_dataset_build_draw_bars_and_json_draws_none(simulated) -> None:
    root, _, _ = simulated
    data = str(root / "data")
    code, out, seen = run_on_a_terminal("ingest", "run.bag", "--data-dir", data, cwd=root)
    assert code == 0 and "/franka_state_controller/franka_states" in seen and "msg" in seen
    assert "%|" in seen
    run_id = out.split("run ")[1].split()[0]
    code, out, _ = run_on_a_terminal(
        "label", "import", run_id, "run.bag.truth.json", "--data-dir", data, cwd=root
    )
    assert code == 0
    code, out, seen = run_on_a_terminal("dataset", "build", "p", "--data-dir", data, cwd=root)
    assert code == 0 and "building p" in seen and "%|" in seen

    code, out, seen = run_on_a_terminal(
        "simulate", "quiet.bag", "--format", "rosbag1", "--duration", "20", "--json", cwd=root
    )
    assert code == 0 and seen == ""
    assert json.loads(out)["messages"] > 0
    code, out, seen = run_on_a_terminal(
        "ingest", "quiet.bag", "--data-dir", data, "--json", cwd=root
    )
    assert code == 0 and seen == "" and json.loads(out)["windows"] > 0


def test_piped_stderr_gets_no_bar(simulated) -> None:
    root, _, _ = simulated
    env = os.environ | {"PYTHONPATH": str(Path(__file__).parents[3])}
    done = subprocess.run(
        [sys.executable, "-m", "api", "simulate", "piped.bag", "--format", "rosbag1"],
        capture_output=True,
        text=True,
        cwd=root,
        env=env,
        check=True,
    )
    assert done.stderr == "" and done.stdout.startswith("wrote piped.bag")
