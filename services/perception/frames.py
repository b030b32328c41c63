"""Validation of an RGB-D frame and its back-projection into a camera-frame cloud."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from services.perception.errors import PerceptionError
from shared.errors import ErrorCode
from shared.scene import SceneError, check_intrinsics, check_rigid, depth_to_points, valid_depth_mask
from shared.wire.common import Frame

#: Fewer valid depth pixels than this and there is nothing to segment.
MIN_VALID_PIXELS = 200
#: Depth beyond this (metres) is treated as no return.
MAX_DEPTH_M = 10.0


@dataclass(frozen=True)
class FrameView:
    """A validated frame and the cloud of its valid depth pixels.

    ``valid`` (H, W) bool: finite depth in (0, MAX_DEPTH_M]; ``pixel_index`` (N,) int64 flat index
    ``row * W + col`` of each valid pixel; ``points_camera`` (N, 3) float32 their back-projection;
    ``mask`` is the frame's own object mask, if any.
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_camera: np.ndarray
    mask: np.ndarray | None
    valid: np.ndarray
    pixel_index: np.ndarray
    points_camera: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape  # type: ignore[return-value]

    def colours(self, rows: np.ndarray) -> np.ndarray:
        """(M,) rows of the cloud -> (M, 3) float32 RGB in [0, 1]."""
        return self.rgb.reshape(-1, 3)[self.pixel_index[rows]].astype(np.float32) / np.float32(255)

    @property
    def camera_position_world(self) -> np.ndarray:
        return self.T_world_camera[:3, 3].copy()


def _invalid(message: str, **details: object) -> PerceptionError:
    return PerceptionError(ErrorCode.INVALID_FRAME, message, **details)


def check_geometry(frame: Frame) -> None:
    """Raise ``INVALID_FRAME`` for inconsistent sizes, intrinsics or camera pose."""
    h, w = frame.depth.shape
    if h < 8 or w < 8:
        raise _invalid(f"depth image of {h}x{w} pixels is too small")
    if frame.rgb.shape[:2] != (h, w):
        raise _invalid(f"rgb is {frame.rgb.shape[1]}x{frame.rgb.shape[0]} but depth is {w}x{h}",
                       rgb_shape=list(frame.rgb.shape), depth_shape=[h, w])
    if frame.mask is not None and frame.mask.shape != (h, w):
        raise _invalid(f"mask is {frame.mask.shape[1]}x{frame.mask.shape[0]} but depth is {w}x{h}",
                       mask_shape=list(frame.mask.shape), depth_shape=[h, w])
    try:
        check_intrinsics(frame.K, (h, w))
        check_rigid(frame.T_world_camera)
    except SceneError as exc:
        raise _invalid(str(exc), K=frame.K.tolist(), T_world_camera=frame.T_world_camera.tolist()) from None


def view_frame(frame: Frame) -> FrameView:
    """Validate ``frame`` and back-project its valid depth; raises :class:`PerceptionError`."""
    check_geometry(frame)
    depth = frame.depth
    valid = valid_depth_mask(depth)
    valid &= np.where(valid, depth, 0) <= MAX_DEPTH_M
    n_valid = int(valid.sum())
    if n_valid < MIN_VALID_PIXELS:
        raise PerceptionError(ErrorCode.NO_VALID_DEPTH,
                              f"only {n_valid} of {depth.size} depth pixels are valid (finite, > 0)",
                              n_valid=n_valid, n_pixels=int(depth.size))
    pixel_index = np.flatnonzero(valid)  # row-major, the order of depth_to_points
    points = depth_to_points(depth, frame.K, valid).astype(np.float32)
    return FrameView(rgb=frame.rgb, depth=depth, K=frame.K, T_world_camera=frame.T_world_camera,
                     mask=frame.mask, valid=valid, pixel_index=pixel_index, points_camera=points)


def fill_depth_holes(mask: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``mask`` (H, W) bool plus the pixels without depth (``~valid``) it encloses: a sensor gives
    no return inside many objects (a mug's dark inside) though they are the object's pixels."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return mask.copy()
    box = np.s_[ys.min():ys.max() + 1, xs.min():xs.max() + 1]  # holes lie inside the mask's box
    filled = mask.copy()
    filled[box] |= ndimage.binary_fill_holes(mask[box]) & ~valid[box]
    return filled
