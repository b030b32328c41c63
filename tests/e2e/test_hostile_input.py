"""A running stack under hostile and careless input: msgpack bombs sent to every RPC key, and
``plan`` / ``handover`` with bad objects, tasks and scene files. Every request gets a coded error or
one line with rc 2, the bridge keeps answering ``health``, memory stays put, and no second stack
is started."""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import subprocess
import sys
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import psutil
import pytest

from cli.stack import open_client
from database.scenes import bundled_scene
from shared.bus import RemoteError
from shared.channels import BENCH_ECHO, CHANNELS, SERVICES, RpcChannel, health
from shared.errors import ErrorCode
from shared.messages import encode
from shared.scene import load_scene
from shared.settings import free_port
from shared.wire.common import Echo, HealthRequest
from tests.helpers import REPO
from tests.shared.test_decode_bounds import DEEP_BOMB, MAPS_BOMB, NESTED_BOMB

CLI = [sys.executable, "-m", "cli.main"]
#: The issue's figure for the bridge's health while bombs arrive is 100 ms. On the shared 2-core
#: development VM (load average 6-10 from other jobs) a plain health call's own latency swings to a
#: few hundred ms now and then, so the test asserts the median against 100 ms and the worst call
#: against 1 s: the failure it guards against is the loop blocked for seconds (5.2 s measured
#: before the bounds) and 1 s is still 5x under that.
HEALTH_MEDIAN_S = 0.1
HEALTH_WORST_S = 1.0
#: The issue's target for every service's RSS growth after the bombs (the bridge went 67 -> 283 MB).
#: RSS counts two kinds of pages (``/proc/PID/status``): RssAnon, the process's own heap, and
#: RssShmem, the 16 MiB shared-memory pool of each sender on the host, mapped once by the first large
#: messages from it (the offboard services keep zenoh's shared memory for its speed; the bridge maps
#: none, ``OnboardBusSettings``). Before one malloc arena per process (``set_payload_buffers``) the
#: offboard services kept +44 to +91 MB; the bridge stayed under +6 MB.
RSS_GROWTH_MB = 50
#: The ordinary messages sent first, twice two at once to each service's largest key: a sender sets
#: its pool up on its first large message (which goes by TCP, and the router copies it into its own
#: pool), and a message that finds the pool taken goes by TCP too, so ordinary traffic maps both the
#: client's and the router's pool. The bombs after it must map no more than this (plus the slack).
ORDINARY_BYTES = 15 << 20
SHMEM_SLACK_MB = 1.0
SECOND_ROUND_MB = 10


class DetachedStack:
    """What ``up --detach`` left running: its endpoint and its processes (from its state file)."""

    def __init__(self, endpoint: str, state: dict) -> None:
        self.endpoint = endpoint
        self.pids = {name: proc["pid"] for name, proc in state["processes"].items()}


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    """A stack started with ``up --detach`` (state and logs in a temporary AFT_STATE_DIR), stopped
    with ``down`` at the end; checks that ``down`` of another endpoint leaves it alone."""
    env = {**os.environ, "AFT_STATE_DIR": str(tmp_path_factory.mktemp("state"))}
    ep = f"tcp/127.0.0.1:{free_port()}"
    up = subprocess.run([*CLI, "up", "--detach", "--endpoint", ep, "--timeout", "240"], cwd=REPO, env=env,
                        capture_output=True, text=True, timeout=300)
    assert up.returncode == 0, up.stderr
    assert len(up.stdout.strip().splitlines()) == 2, up.stdout  # "up on ..." and "detached ...": no service output
    (state_path,) = Path(env["AFT_STATE_DIR"]).glob("stack-*.json")
    (keys_dir,) = {k.parent for k in Path(env["AFT_STATE_DIR"]).glob("keys/*/*-ed25519.key")}
    detached = DetachedStack(ep, json.loads(state_path.read_text()))
    try:
        other = subprocess.run([*CLI, "down", "--endpoint", f"tcp/127.0.0.1:{free_port()}"], cwd=REPO, env=env,
                               capture_output=True, text=True, timeout=60)
        assert other.returncode == 1 and all(psutil.pid_exists(p) for p in detached.pids.values())
        yield detached
    finally:
        down = subprocess.run([*CLI, "down", "--endpoint", ep], cwd=REPO, env=env, capture_output=True, text=True,
                              timeout=60)
        assert down.returncode == 0, down.stdout + down.stderr
        gone = psutil.wait_procs([psutil.Process(p) for p in detached.pids.values() if psutil.pid_exists(p)],
                                 timeout=30)[1]
        assert not gone, f"still running after down: {gone}"
        assert not keys_dir.exists(), f"down left the stack's keys behind: {list(keys_dir.iterdir())}"


def _memory_mb(stack: DetachedStack) -> dict[str, dict[str, float]]:
    """``{service: {"rss": VmRSS, "anon": RssAnon, "shmem": RssShmem}}`` in MB, from ``/proc/PID/status``."""
    fields = {"rss": "VmRSS", "anon": "RssAnon", "shmem": "RssShmem"}
    out = {}
    for name, pid in stack.pids.items():
        if name != "router":
            status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
            out[name] = {k: int(status[f].split()[0]) / 1024 for k, f in fields.items()}
    return out


@pytest.mark.slow
async def test_bombs_to_every_rpc_key_get_codes_while_the_bridge_keeps_answering(stack):
    keys = [ch for ch in CHANNELS if isinstance(ch, RpcChannel) and ch is not BENCH_ECHO]
    assert {ch.service for ch in keys} == set(SERVICES)
    async with await open_client(stack.endpoint) as bus:
        mem = [_memory_mb(stack)]
        latencies: list[float] = []
        stop = asyncio.Event()

        async def probe() -> None:
            while not stop.is_set():
                t0 = time.perf_counter()
                await bus.call(health("robot-bridge"), HealthRequest(), timeout_s=10.0)
                latencies.append(time.perf_counter() - t0)
                await asyncio.sleep(0.02)

        prober = asyncio.create_task(probe())
        codes: dict[str, str] = {}
        n_ordinary = 0
        t0 = time.perf_counter()
        try:
            # ordinary traffic first: the pools it maps of the senders are no growth the bombs cause
            ordinary = encode(Echo(data=os.urandom(ORDINARY_BYTES)))
            largest = [max((c for c in keys if c.service == s), key=lambda c: c.max_request_bytes) for s in SERVICES]
            for ch in [*largest, *largest]:
                replies = await asyncio.gather(*(bus.request_raw(ch.key(bus.robot), ordinary, 30.0) for _ in range(2)),
                                               return_exceptions=True)
                n_ordinary += len(replies)
                assert all(isinstance(r, RemoteError) and r.code == ErrorCode.SCHEMA_MISMATCH for r in replies), replies
            await asyncio.sleep(1.0)
            mem.append(_memory_mb(stack))
            for round_ in range(2):  # the second round shows whether memory keeps growing per message
                for ch in keys:
                    for name, bomb in (("maps", MAPS_BOMB), ("nested", NESTED_BOMB), ("deep", DEEP_BOMB)):
                        with pytest.raises(RemoteError) as err:
                            await bus.request_raw(ch.key(bus.robot), bomb, 30.0)
                        codes[f"{ch.service}/{ch.method} {name} {round_}"] = err.value.code
                await asyncio.sleep(1.0)
                mem.append(_memory_mb(stack))
        finally:
            stop.set()
            await prober
        elapsed = time.perf_counter() - t0
    start, after_ordinary, after_one, after_two = mem

    def grown(a: dict, b: dict, kind: str) -> dict[str, float]:
        return {n: round(b[n][kind] - a[n][kind], 1) for n in a}

    growth = grown(start, after_two, "rss")
    median, worst = statistics.median(latencies), max(latencies)
    print(f"\n{n_ordinary} ordinary messages, then {len(codes)} bombs, in {elapsed:.1f} s: "
          f"{sorted(set(codes.values()))}; bridge health {len(latencies)} calls, median {median * 1000:.1f} ms, "
          f"max {worst * 1000:.1f} ms; "
          f"load {psutil.getloadavg()}\nMB from the start (the ordinary messages, then the bombs):")
    for n in start:
        print(f"  {n:14} RSS {start[n]['rss']:6.1f} {growth[n]:+6.1f} | " + " | ".join(
            f"{kind} {grown(start, after_ordinary, kind)[n]:+6.1f}, {grown(after_ordinary, after_two, kind)[n]:+6.1f}"
            for kind in ("anon", "shmem")) + f" | second round {grown(after_one, after_two, 'rss')[n]:+5.1f}")
    assert set(codes.values()) <= {ErrorCode.PAYLOAD_TOO_LARGE, ErrorCode.BAD_MESSAGE}, codes
    assert len(codes) == 2 * 3 * len(keys)
    assert median < HEALTH_MEDIAN_S and worst < HEALTH_WORST_S
    assert all(g < RSS_GROWTH_MB for g in growth.values()), growth  # shared pages included
    bombs_shmem = grown(after_ordinary, after_two, "shmem")
    assert all(g < SHMEM_SLACK_MB for g in bombs_shmem.values()), bombs_shmem
    # no growth per message: 48 more bombs of up to 33.5 MB add allocator noise, not their size
    second_round = grown(after_one, after_two, "rss")
    assert all(g < SECOND_ROUND_MB for g in second_round.values()), second_round


# ---- plan and handover with a stack already up --------------------------------------------------------


def _bad_scenes(tmp: Path, good: Path) -> dict[str, Path]:
    """Five malformed scene files and two too large for a frame, each named by what is wrong."""
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    out: dict[str, Path] = {}

    def write(name: str, **changes) -> None:
        out[name] = tmp / f"{name}.npz"
        np.savez_compressed(out[name], **{k: v for k, v in {**arrays, **changes}.items() if v is not None})

    out["not a zip"] = tmp / "passwd.npz"
    out["not a zip"].write_text("root:x:0:0:root:/root:/bin/bash\n")
    write("string pose", T_world_camera=np.full((4, 4), "abc"))
    write("meta not an object", meta_json=np.array("1"))
    out["renamed npy"] = tmp / "depth.npz"
    np.save(tmp / "depth.npy", arrays["depth"])
    (tmp / "depth.npy").rename(out["renamed npy"])
    write("missing K", K=None)
    # 2400 x 2400: 40 MB of rgb + depth, over the 32 MiB a segment request may carry
    write("frame over the bus limit", rgb=np.zeros((2400, 2400, 3), np.uint8),
          depth=np.full((2400, 2400), 0.5, np.float32), mask=None, instance_ids=None, part_ids=None)
    # a 20000 x 20000 depth (1.6 GB) whose header alone says so: refused without reading the data
    out["20000x20000 depth"] = tmp / "huge.npz"
    with zipfile.ZipFile(out["20000x20000 depth"], "w") as zf:
        for key in ("rgb", "K"):
            with zf.open(f"{key}.npy", "w") as f:
                np.lib.format.write_array(f, arrays[key])
        with zf.open("depth.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False,
                                                    "shape": (20000, 20000)})
    return out


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], cwd=REPO, capture_output=True, text=True, timeout=300)


@pytest.mark.slow
async def test_plan_and_handover_failures_are_one_line_rc_2_and_start_no_second_stack(stack, tmp_path):
    scene_path, target, task = bundled_scene("hammer_table")
    tiny = tmp_path / "one_pixel.npz"
    np.savez_compressed(tiny, rgb=np.zeros((1, 1, 3), np.uint8), depth=np.ones((1, 1), np.float32),
                        K=np.array([[1.0, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1]]))
    ep = ["--endpoint", stack.endpoint]
    # an object the reasoner does not know is no longer a failure: it is planned by shape (issue 15)
    unknown = _run("plan", *ep, "--scene", str(scene_path), "--object", "flux capacitor", "--task", "travel in time")
    assert unknown.returncode in (0, 3) and "by shape" in unknown.stdout, unknown.stderr
    assert "starting a local stack" not in unknown.stderr
    runs: dict[str, list[str]] = {
        "empty task": ["plan", *ep, "--scene", str(scene_path), "--object", target, "--task", ""],
        "100 KB task": ["plan", *ep, "--scene", str(scene_path), "--object", target, "--task", "x" * 100_000],
        "one-pixel scene": ["plan", *ep, "--scene", str(tiny), "--object", target, "--task", task],
        "handover empty task": ["handover", *ep, "--scene", str(scene_path), "--object", target, "--task", ""],
    }
    bad = _bad_scenes(tmp_path, scene_path)
    for name, path in bad.items():
        runs[name] = ["plan", *ep, "--scene", str(path), "--object", target, "--task", task]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(4) as pool:
        done = dict(zip(runs, pool.map(lambda a: _run(*a), runs.values()), strict=True))
    print(f"\n{len(done)} runs in {time.perf_counter() - t0:.1f} s")
    for name, proc in done.items():
        # besides the stage-by-stage progress ("[   1.2 s] perception: ..."), one line: the failure
        lines = [line for line in proc.stderr.strip().splitlines() if not line.startswith("[")]
        print(f"  {name}: rc {proc.returncode}: {lines}")
        assert proc.returncode == 2, (name, proc.stderr)
        assert len(lines) == 1 and not proc.stdout.strip(), (name, proc.stderr)
        assert proc.stderr.strip().splitlines()[-1] == lines[0]
        assert "starting a local stack" not in proc.stderr
    assert "pixels" in done["20000x20000 depth"].stderr and "MiB" in done["frame over the bus limit"].stderr
    assert "meta_json" in done["meta not an object"].stderr and "T_world_camera" in done["string pose"].stderr
    async with await open_client(stack.endpoint) as bus:
        alive = await bus.alive(timeout_s=2.0)
    assert sorted(s for s, _ in alive) == sorted(SERVICES), alive  # one instance of each: one stack


def test_a_huge_depth_is_refused_from_its_header_in_milliseconds(tmp_path):
    scene_path, _, _ = bundled_scene("hammer_table")
    huge = _bad_scenes(tmp_path, scene_path)["20000x20000 depth"]
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="20000x20000"):
        load_scene(huge)
    seconds = time.perf_counter() - t0
    print(f"refused in {seconds * 1000:.1f} ms")
    assert seconds < 5.0  # 13 s and 1.6 GB before the header check; milliseconds now


def test_status_with_nothing_running_is_one_line_and_json_stays_json():
    ep = f"tcp/127.0.0.1:{free_port()}"
    plain = _run("status", "--endpoint", ep, "--timeout", "0.5")
    assert plain.returncode == 3 and len(plain.stdout.strip().splitlines()) == 1, plain
    as_json = _run("status", "--endpoint", ep, "--timeout", "0.5", "--json")
    report = json.loads(as_json.stdout)
    assert sorted(report) == sorted(SERVICES) and not any(v["alive"] for v in report.values())
