"""Frames of the env for render_mode="rgb_array": the finger, its desired path and the target.

Drawn with matplotlib's Agg canvas (no window, no pyplot state), one figure per env. The axes,
grid, legend and desired path are drawn once per path and finger size and kept as a
background; each frame restores it and draws only the finger, the target and the time (blitting).
"""

from __future__ import annotations

import numpy as np

M_TO_MM = 1e3
FRAME_PX = 320  # square frames


class FingerRenderer:
    """One env's figure: draw(q, lengths, desired_path, target, time) -> (H, W, 3) uint8."""

    def __init__(self, size_px: int = FRAME_PX):
        # a heavy dependency, imported only where it is used
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        dpi = 80
        self.figure = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        ax = self.figure.add_axes((0.18, 0.12, 0.78, 0.82))
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.grid(True, alpha=0.3)
        self.axes = ax
        (self._path,) = ax.plot([], [], ":", color="0.5", lw=1.5, label="desired path")
        (self._finger,) = ax.plot([], [], "-o", color="tab:blue", lw=4, ms=5, label="finger", animated=True)
        (self._target,) = ax.plot([], [], "x", color="tab:red", ms=10, mew=2.5, label="target", animated=True)
        ax.legend(loc="lower left", fontsize=7)
        self._time = ax.text(0.03, 0.95, "", transform=ax.transAxes, fontsize=9, va="top", animated=True)
        self._background, self._drawn_for = None, None

    def draw(self, q, lengths, desired_path, target, time_s) -> np.ndarray:
        lengths = np.asarray(lengths, float)
        key = (id(desired_path), float(lengths.sum()))
        if key != self._drawn_for:  # a new path or finger size: redraw the background
            reach = float(lengths.sum()) * M_TO_MM
            self.axes.set_xlim(-1.1 * reach, 1.1 * reach)
            self.axes.set_ylim(-1.1 * reach, 1.1 * reach)
            self._path.set_data(desired_path[:, 0] * M_TO_MM, desired_path[:, 1] * M_TO_MM)
            self.canvas.draw()  # (animated artists are left out)
            self._background, self._drawn_for = self.canvas.copy_from_bbox(self.figure.bbox), key
        else:
            self.canvas.restore_region(self._background)
        phi = np.cumsum(q)
        joints = (
            np.concatenate(
                [[[0.0, 0.0]], np.cumsum(lengths[:, None] * np.stack([np.cos(phi), np.sin(phi)], 1), 0)]
            )
            * M_TO_MM
        )
        self._finger.set_data(joints[:, 0], joints[:, 1])
        self._target.set_data([target[0] * M_TO_MM], [target[1] * M_TO_MM])
        self._time.set_text(f"t = {time_s * 1e3:.0f} ms")
        for artist in (self._finger, self._target, self._time):
            self.axes.draw_artist(artist)
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
