"""``aft-handover perception segment|stream`` against a running service over a real router."""

from __future__ import annotations

import asyncio
import json

from cli.main import main as cli_main
from services.perception.service import PerceptionService
from services.perception.settings import PerceptionSettings
from shared.scene import save_scene
from tests.helpers import peer_settings, running
from tests.perception import scenes


async def test_segment_a_scene_file_then_the_streamed_frame(router_endpoint, tmp_path, capsys):
    path = save_scene(tmp_path / "mug.npz", scenes.scene(("mug",), 0))
    bus = ["--mode", "client", "--connect", router_endpoint]
    async with running(PerceptionService, peer_settings(router_endpoint), PerceptionSettings()):
        code = await asyncio.to_thread(cli_main, ["perception", "segment", str(path), "--object", "mug",
                                                  "--crops", str(tmp_path / "crops"), "--timeout", "30", *bus])
        out = json.loads(capsys.readouterr().out)
        assert code == 0, out
        assert out["frame_source"] == "request" and len(out["regions"]) == 6  # five slabs, the handle
        assert "on the side of the body" in out["regions"][-1]
        assert out["candidates"][0]["chosen"] and 0.05 < out["length_m"] < 0.2
        assert sorted(p.name for p in (tmp_path / "crops").iterdir()) == [f"region_{i}.png" for i in range(6)]

        code = await asyncio.to_thread(cli_main, ["perception", "stream", str(path), "--count", "10", "--hz", "10",
                                                  *bus])
        assert code == 0 and json.loads(capsys.readouterr().out)["published"] == 10
        code = await asyncio.to_thread(cli_main, ["perception", "segment", "--object", "mug", "--timeout", "30", *bus])
        out = json.loads(capsys.readouterr().out)
        assert code == 0 and out["frame_source"] == "stream", out

        code = await asyncio.to_thread(cli_main, ["perception", "segment", str(path), "--object", "mug",
                                                  "--segmenter", "nope", *bus])
        assert code == 1 and json.loads(capsys.readouterr().out)["error"] == "UNKNOWN_SEGMENTER"
