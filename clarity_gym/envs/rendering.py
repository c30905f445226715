"""pygame drawing of a clarity map: heat-map of q, target-region outlines, robot, footprint and trail.

pygame is imported here only, when an env first renders; ``rgb_array`` draws on an off-screen surface
and needs no display.
"""

from __future__ import annotations

import numpy as np

_LUT = None


def colormap_lut() -> np.ndarray:
    """256 x 3 uint8 viridis lookup table (matplotlib's, built once)."""
    global _LUT
    if _LUT is None:
        from matplotlib import colormaps

        _LUT = (colormaps["viridis"](np.linspace(0, 1, 256))[:, :3] * 255).astype(np.uint8)
    return _LUT


def heatmap(values: np.ndarray, size: int) -> np.ndarray:
    """``values`` in [0, 1] indexed ``[ix, iy]`` to an ``(size, size, 3)`` image indexed ``[row, col]``
    with y pointing up (nearest-neighbour upsampling)."""
    nx, ny = values.shape
    idx = np.clip((values * 255).astype(np.int64), 0, 255)
    img = colormap_lut()[idx]  # (nx, ny, 3)
    rows = (np.arange(size) * ny // size)[::-1]  # row 0 is the top: largest y
    cols = np.arange(size) * nx // size
    return img[cols[None, :], rows[:, None]]


def target_edges(q_target: np.ndarray, size: int) -> np.ndarray:
    """Boolean ``(size, size)`` mask of pixels on a boundary between different target levels."""
    nx, ny = q_target.shape
    rows = (np.arange(size) * ny // size)[::-1]
    cols = np.arange(size) * nx // size
    t = q_target[cols[None, :], rows[:, None]]
    edge = np.zeros((size, size), bool)
    edge[:, 1:] |= t[:, 1:] != t[:, :-1]
    edge[1:, :] |= t[1:, :] != t[:-1, :]
    return edge


class PygameCanvas:
    """A ``size_x`` x ``size_y`` pygame surface per frame; in ``human`` mode also a window shown at ``fps``.

    pygame is imported on construction (the first render); ``rgb_array`` needs no display.
    """

    def __init__(self, size, mode: str, fps: int, caption: str = "clarity_gym"):
        import pygame

        self.pygame = pygame
        self.size_xy = (size, size) if isinstance(size, int) else tuple(size)
        self.mode = mode
        self.fps = fps
        self.window = None
        self.clock = None
        if mode == "human":
            pygame.display.init()
            self.window = pygame.display.set_mode(self.size_xy)
            pygame.display.set_caption(caption)
            self.clock = pygame.time.Clock()

    def present(self, surf) -> np.ndarray:
        """Show ``surf`` (``human``) and return it as an ``(H, W, 3)`` uint8 frame."""
        pg = self.pygame
        if self.window is not None:
            pg.event.pump()
            self.window.blit(surf, (0, 0))
            pg.display.flip()
            self.clock.tick(self.fps)
        return np.transpose(pg.surfarray.array3d(surf), (1, 0, 2))

    def close(self):
        if self.window is not None:
            self.pygame.display.quit()
            self.window = None


class CoverageViewer(PygameCanvas):
    """Heat-map of the clarity map with target outlines, robot, footprint and trail."""

    def __init__(self, size: int, mode: str, fps: int):
        super().__init__(size, mode, fps, "ClarityCoverage")
        self.size = size

    def draw(self, grid, q, q_target, x, radius, trail) -> np.ndarray:
        pg = self.pygame
        n = self.size
        img = heatmap(q, n)
        img[target_edges(q_target, n)] = (255, 255, 255)
        surf = pg.surfarray.make_surface(np.ascontiguousarray(img.transpose(1, 0, 2)))
        (x_lo, x_hi), (y_lo, y_hi) = grid.bounds

        def px(p):
            return (
                int(round((p[0] - x_lo) / (x_hi - x_lo) * (n - 1))),
                int(round((y_hi - p[1]) / (y_hi - y_lo) * (n - 1))),
            )

        if len(trail) > 1:
            pg.draw.lines(surf, (255, 140, 0), False, [px(p) for p in trail], 2)
        c = px(x[:2])
        r_px = max(1, int(round(radius / (x_hi - x_lo) * n)))
        pg.draw.circle(surf, (255, 60, 60), c, r_px, 1)
        pg.draw.circle(surf, (255, 60, 60), c, max(3, n // 80))
        if len(x) >= 3:  # heading
            tip = px(x[:2] + 0.06 * (x_hi - x_lo) * np.array([np.cos(x[2]), np.sin(x[2])]))
            pg.draw.line(surf, (255, 60, 60), c, tip, 2)
        return self.present(surf)
