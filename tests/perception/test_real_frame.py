"""The RealSense mug frame of ``../shared/data/real_frames`` (the paper's own example): the planner's
human area covers the mug's handle and the grasp stays off it.

The handle mask is ``fixtures/graspgpt_mug_1_handle.json``, drawn by hand for this test: the RGB
image cropped to x 420-520, y 190-290, enlarged six times under a 10-pixel grid, the handle's
outline and the table seen through its loop traced point by point (image pixels, x right, y down).
The frame ships no labels, so this is the only ground truth; it is rough to a pixel or two.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from cli.evaluation.real import HANDLE_FIXTURE, area_on_mask, iou, load_handle_mask, realsense_case, run_case

pytestmark = pytest.mark.data


def test_the_hand_drawn_handle_mask_lies_beside_the_mug():
    mask = load_handle_mask((480, 640), HANDLE_FIXTURE)
    rows, cols = np.nonzero(mask)
    assert 600 < mask.sum() < 2000  # a handle of about 5 x 4 cm, 0.48 m away: a thousand pixels
    assert cols.min() >= 449 and cols.max() <= 502 and rows.min() >= 212 and rows.max() <= 256
    assert not mask[240, 475]  # the table seen through the loop is not handle


def test_human_area_covers_the_handle_and_the_grasp_stays_off_it(shared_data):
    case = realsense_case(shared_data)

    async def plan() -> dict:
        from cli.evaluation.toh import in_process_stack

        async with in_process_stack(False) as (buses, _):
            return await run_case(buses, case)

    row = asyncio.run(plan())
    assert "error" not in row, row
    assert row["part_in_mask"] > 0.9, row  # depth holes and the table plane do not cut the handle off
    assert row["iou"] >= 0.5, row
    assert row["grasp_on_part_points"] == 0, row
    assert row["labels"][-1] == "handle" and row["labels"].count("handle") == 1, row


def test_area_on_mask_spreads_point_flags_to_their_pixels():
    mask = np.zeros((4, 6), bool)
    mask[1:3, 1:5] = True
    pixels = np.array([1 * 6 + 1, 2 * 6 + 4])  # two cloud points, left and right
    out = area_on_mask(mask, pixels, np.array([True, False]))
    assert out[1:3, 1:3].all() and not out[1:3, 3:5].any() and not out[~mask].any()
    assert iou(out, mask) == pytest.approx(0.5)
