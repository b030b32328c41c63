"""``--rerun-connect``: a recording streamed to a live Rerun gRPC server (the SDK's own, standing in
for the viewer) flushes without error."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from shared.settings import free_port


def test_a_recording_streams_to_a_live_rerun_server(capfd):
    rr = pytest.importorskip("rerun")
    from cli.rerun_view import close_recording, heat_colours, open_recording

    port = free_port()
    server = subprocess.Popen([sys.executable, "-c", "import rerun as rr, time\nrr.init('viewer-stand-in')\n"
                               f"print(rr.serve_grpc(grpc_port={port}, server_memory_limit='64MB'), flush=True)\n"
                               "time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert server.stdout.readline().strip() == f"rerun+http://127.0.0.1:{port}/proxy"
        rec = open_recording(None, f"127.0.0.1:{port}")
        rec.log("world/object/cloud", rr.Points3D(np.zeros((4, 3)), colors=heat_colours(np.linspace(0, 1, 4))))
        close_recording(rec)
        assert "rerun:" not in capfd.readouterr().err
    finally:
        server.kill()
        server.wait(10)


def test_heat_runs_from_blue_through_white_to_red():
    from cli.rerun_view import heat_colours

    c = heat_colours(np.array([0.0, 0.5, 1.0, 2.0]))
    assert c.tolist() == [[59, 76, 192], [221, 221, 221], [180, 4, 38], [180, 4, 38]]
