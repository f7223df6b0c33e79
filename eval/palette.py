"""One colour per controller, shared by the figures and the Rerun recordings (tab10 colours).

A privileged controller (``oracle``, which reads the true dead-zone) is a reference, not a
competitor: grey, and dashed in the figures (:data:`PRIVILEGED_LINESTYLE`).
"""

from __future__ import annotations

RGB = tuple[int, int, int]

PALETTE: dict[str, RGB] = {
    "hinf": (31, 119, 180),  # tab:blue
    "hinf-proj": (44, 160, 44),  # tab:green
    "case1": (214, 39, 40),  # tab:red
    "case1+v": (255, 127, 14),  # tab:orange
    "hinf+dzi": (148, 103, 189),  # tab:purple
    "residual": (140, 86, 75),  # tab:brown
    "oracle": (96, 96, 96),  # dark grey, drawn dashed: the privileged reference
}
PRIVILEGED_LINESTYLE = "--"
"""The figures' line style of a privileged controller (others are solid)."""
FALLBACK: tuple[RGB, ...] = ((23, 190, 207), (188, 189, 34), (227, 119, 194), (127, 127, 127))
"""For other controllers, by their position in the run: tab:cyan, olive, pink, gray."""


def color_of(controller: str, index: int = 0) -> RGB:
    """The display colour of ``controller``, the ``index``-th of its run, as 0-255 RGB."""
    return PALETTE.get(controller, FALLBACK[index % len(FALLBACK)])


def mpl_color(controller: str, index: int = 0) -> tuple[float, float, float]:
    """The same colour as a matplotlib RGB tuple in [0, 1]."""
    r, g, b = color_of(controller, index)
    return (r / 255, g / 255, b / 255)
