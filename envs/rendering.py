"""A numpy-only rasteriser for ``render_mode="rgb_array"``: the arm, its tip trail, the target."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

SIZE = 400  # image side [px]
EXTENT = 0.45  # half-width of the viewed square [m]
BACKGROUND = (250, 250, 250)
LINK_COLORS = ((40, 90, 170), (70, 150, 220))
TRAIL_COLOR = (150, 150, 150)
TARGET_COLOR = (220, 60, 40)
JOINT_COLOR = (30, 30, 30)


def _to_px(xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Map plane coordinates [m] to pixel (col, row); y points up."""
    scale = SIZE / (2 * EXTENT)
    return np.stack([(xy[..., 0] + EXTENT) * scale, (EXTENT - xy[..., 1]) * scale], -1)


def _disk(
    img: NDArray[np.uint8], center: NDArray[np.float64], radius: float, color: tuple[int, int, int]
) -> None:
    c, r = center
    r0, r1 = int(max(r - radius, 0)), int(min(r + radius + 1, SIZE))
    c0, c1 = int(max(c - radius, 0)), int(min(c + radius + 1, SIZE))
    if r0 >= r1 or c0 >= c1:
        return
    rows, cols = np.ogrid[r0:r1, c0:c1]
    mask = (rows - r) ** 2 + (cols - c) ** 2 <= radius**2
    img[r0:r1, c0:c1][mask] = color


def _segment(
    img: NDArray[np.uint8],
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    width: float,
    color: tuple[int, int, int],
) -> None:
    n = int(np.hypot(*(b - a)) / max(width / 2, 1.0)) + 2
    for p in np.linspace(a, b, n):
        _disk(img, p, width / 2, color)


def render_arm(
    theta: NDArray[np.float64],
    lengths: NDArray[np.float64],
    reference_tip: NDArray[np.float64],
    trail: Sequence[tuple[float, float]] = (),
) -> NDArray[np.uint8]:
    """Draw the arm at joint angles ``theta`` [rad] as a (SIZE, SIZE, 3) uint8 image."""
    img = np.empty((SIZE, SIZE, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    img[SIZE // 2, :] = (225, 225, 225)  # the y = 0 line the reference tip moves on
    img[:, SIZE // 2] = (225, 225, 225)
    for x, y in trail[::2]:
        _disk(img, _to_px(np.array([x, y])), 1.0, TRAIL_COLOR)
    l1, l2 = lengths
    elbow = np.array([l1 * np.cos(theta[0]), l1 * np.sin(theta[0])])
    tip = elbow + l2 * np.array([np.cos(theta[0] + theta[1]), np.sin(theta[0] + theta[1])])
    base_px, elbow_px, tip_px = _to_px(np.zeros(2)), _to_px(elbow), _to_px(tip)
    _segment(img, base_px, elbow_px, 12.0, LINK_COLORS[0])
    _segment(img, elbow_px, tip_px, 9.0, LINK_COLORS[1])
    for p in (base_px, elbow_px):
        _disk(img, p, 6.0, JOINT_COLOR)
    _disk(img, _to_px(np.asarray(reference_tip)), 5.0, TARGET_COLOR)
    return img


def render_first_arm(
    render_mode: str | None, started: bool, sim: Any, trail: Sequence[tuple[float, float]]
) -> NDArray[np.uint8] | None:
    """``Env.render()`` of an env over arm 0 of an :class:`dzarm.envs.batch.ArmBatch` ``sim``."""
    if render_mode is None:
        gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
        return None
    if not started:
        raise RuntimeError("call reset() before render()")
    return render_arm(sim.state[0, :2], sim.plant.lengths[0], sim.ref_tip[0], trail)
