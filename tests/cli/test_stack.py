"""``aft-handover up | status | router | channels | bench bus`` as a user runs them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

from shared.channels import SERVICES
from shared.settings import free_port
from tests.helpers import HAMMER_ONLY_TRANSFER, REPO

CLI = [sys.executable, "-m", "cli.main"]


def run_cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def test_up_then_status_shows_all_five_alive_and_ctrl_c_stops_them(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    # the commands are under test, not the library: the default one loads in the shared stack (tests/conftest.py)
    env = {**os.environ, "AFT_STATE_DIR": str(tmp_path), **HAMMER_ONLY_TRANSFER}
    up = subprocess.Popen([*CLI, "up", "--endpoint", ep], cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        line = ""
        while time.monotonic() < deadline and "local stack up" not in line:
            line = up.stdout.readline() if up.stdout else ""
            assert line or up.poll() is None, "up exited early"
        status = run_cli("status", "--endpoint", ep, "--json")
        assert status.returncode == 0, status.stderr
        report = json.loads(status.stdout)
        assert sorted(report) == sorted(SERVICES)
        assert all(v["alive"] and v["health"] == "ok" for v in report.values()), report
    finally:
        up.send_signal(signal.SIGINT)
        assert up.wait(60) == 0
    after = run_cli("status", "--endpoint", ep, "--json", "--timeout", "0.5")
    assert after.returncode != 0


def test_router_command_routes_between_clients():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([*CLI, "router", "--listen", ep], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert "router listening" in (router.stdout.readline() if router.stdout else "")
        status = run_cli("status", "--endpoint", ep, "--json", "--timeout", "0.5")
        assert status.returncode == 3  # reachable, nobody alive
        assert not any(v["alive"] for v in json.loads(status.stdout).values())
    finally:
        router.terminate()
        assert router.wait(20) == 0


def test_channels_lists_every_health_key():
    out = run_cli("channels", "--robot", "r9")
    assert out.returncode == 0
    for service in SERVICES:
        assert f"aft/r9/{service}/rpc/health" in out.stdout


def test_bench_bus_prints_both_paths_and_their_ratio():
    out = run_cli("bench", "bus", "--json", "-n", "40", timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert [row["bytes"] for row in report["payloads"]] == [1024, 240 * 1024]
    for row in report["payloads"]:
        assert 0 < row["zenoh_ms"]["p50"] <= row["zenoh_ms"]["p99"]
        assert 0 < row["rpc_ms"]["p50"] <= row["rpc_ms"]["p99"]
        assert abs(row["ratio_p50"] - row["rpc_ms"]["p50"] / row["zenoh_ms"]["p50"]) < 0.01


def test_plan_with_a_bad_scene_file_is_one_line_rc_2_and_starts_nothing(tmp_path):
    not_a_scene = tmp_path / "passwd.npz"
    not_a_scene.write_text("root:x:0:0:root:/root:/bin/bash\n")
    for command in ("plan", "handover"):
        proc = run_cli(command, "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--scene", str(not_a_scene),
                       "--object", "mug", "--task", "drink")
        assert proc.returncode == 2, proc.stderr
        (line,) = proc.stderr.strip().splitlines()
        assert line.startswith(f"{command}: bad scene file: ") and "not a readable .npz" in line
        assert "starting a local stack" not in proc.stderr


def test_removing_a_stacks_keys_leaves_other_files_alone(tmp_path, monkeypatch):
    from cli.certs import make_signing_keys
    from cli.stack import remove_stack_keys, stack_keys_dir

    monkeypatch.setenv("AFT_STATE_DIR", str(tmp_path))
    ep = "tcp/127.0.0.1:7447"
    keys = stack_keys_dir(ep)
    made = make_signing_keys(keys)
    remove_stack_keys(ep)
    assert not keys.exists() and not any(p.exists() for p in made.values())
    make_signing_keys(keys)
    mine = keys / "operator-ed25519.key"  # a user's key put beside them
    mine.write_text("mine")
    remove_stack_keys(ep)
    assert sorted(p.name for p in keys.iterdir()) == ["operator-ed25519.key"]
