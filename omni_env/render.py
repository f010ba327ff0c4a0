"""pygame renderer for the envs (``render_mode="human"`` or ``"rgb_array"``), headless-safe.

Draws the blocks and the wall lines of the map, the route (waypoints reached in grey, the next one
ringed), the true and the estimated trails, the IR beams from the true pose (green: a valid
reading, drawn to its measured length; red: invalid, drawn to the range maximum), the robot body
and heading at the true pose, the estimated pose and its 2-sigma position covariance ellipse.

pygame is imported only inside this module's functions (never at package import), and a missing
pygame raises ``gymnasium.error.DependencyNotInstalled``. ``rgb_array`` draws on an off-screen
surface and needs no display; ``human`` opens a window (with ``SDL_VIDEODRIVER=dummy`` it runs
headless, as in the tests).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled

from .world import World

__all__ = ["RENDER_SIZE", "RenderState", "Renderer", "covariance_ellipse"]

RENDER_SIZE = (600, 600)  # (width, height) [px] of every frame; rgb_array frames are (H, W, 3)

_BG = (250, 250, 250)
_BLOCK = (150, 150, 150)
_LINE = (40, 40, 40)
_ROUTE = (230, 160, 0)
_DONE = (190, 190, 190)
_TRUE = (20, 140, 40)
_EST = (30, 80, 220)
_VALID = (40, 200, 80)
_INVALID = (230, 50, 50)
_ROBOT = (60, 60, 60)
_COLLIDE = (220, 0, 0)


@dataclass
class RenderState:
    """What one frame shows. Poses are (x, y, theta) [m, m, rad] in the world frame."""

    true_pose: np.ndarray
    est_pose: np.ndarray
    cov: np.ndarray  # (3, 3)
    ir_measured: np.ndarray  # (6,) [m], NaN = invalid
    route: np.ndarray  # (n, 2) [m]
    waypoint_index: int
    collision: bool = False
    true_trail: list[np.ndarray] = field(default_factory=list)
    est_trail: list[np.ndarray] = field(default_factory=list)


def covariance_ellipse(
    center: np.ndarray, cov_xy: np.ndarray, n_sigma: float = 2.0, n: int = 48
) -> np.ndarray:
    """(n, 2) points of the ``n_sigma`` ellipse of a 2-D Gaussian [m]: semi-axes
    ``n_sigma * sqrt(eigenvalues)`` along the eigenvectors of ``cov_xy``."""
    cov_xy = 0.5 * (np.asarray(cov_xy, dtype=np.float64) + np.asarray(cov_xy).T)
    vals, vecs = np.linalg.eigh(cov_xy)
    radii = n_sigma * np.sqrt(np.maximum(vals, 0.0))
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    circle = np.stack([np.cos(t), np.sin(t)], -1) * radii
    return np.asarray(center, dtype=np.float64)[:2] + circle @ vecs.T


def _import_pygame() -> Any:
    try:
        import pygame
    except ImportError as e:  # pragma: no cover - pygame is a dependency
        raise DependencyNotInstalled(
            'pygame is not installed; install it with `pip install "pygame>=2.5"`'
        ) from e
    return pygame


class Renderer:
    """Draws ``RenderState`` frames of a world; one per env, created on the first render call."""

    def __init__(
        self, render_mode: str, fps: int = 25, size: tuple[int, int] = RENDER_SIZE
    ) -> None:
        if render_mode not in ("human", "rgb_array"):
            raise ValueError(f"render_mode must be 'human' or 'rgb_array', got {render_mode!r}")
        self.pygame = _import_pygame()
        self.mode = render_mode
        self.fps = fps
        self.size = size
        self.window = None
        self.clock = None
        self._world_key: int | None = None
        self._background = None
        self._scale = 1.0
        self._origin = (0.0, 0.0)

    # -- coordinate mapping -------------------------------------------------------------------
    def _fit(self, world: World) -> None:
        xmin, ymin, xmax, ymax = world.bounds
        if xmax <= xmin or ymax <= ymin:
            xmin, ymin, xmax, ymax = -1.0, -1.0, 1.0, 1.0
        margin = 0.05 * max(xmax - xmin, ymax - ymin)
        xmin, xmax, ymin, ymax = xmin - margin, xmax + margin, ymin - margin, ymax + margin
        w, h = self.size
        self._scale = min(w / (xmax - xmin), h / (ymax - ymin))
        # centre the world in the frame (letterbox)
        self._origin = (
            xmin - (w / self._scale - (xmax - xmin)) / 2,
            ymin - (h / self._scale - (ymax - ymin)) / 2,
        )

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        """World [m] (..., 2) -> pixel coordinates (..., 2), y pointing down."""
        xy = np.asarray(xy, dtype=np.float64)
        px = (xy[..., 0] - self._origin[0]) * self._scale
        py = self.size[1] - (xy[..., 1] - self._origin[1]) * self._scale
        return np.stack([px, py], -1)

    def _static(self, world: World) -> Any:
        """The background (blocks and map lines), cached per world."""
        if self._world_key == id(world) and self._background is not None:
            return self._background
        pg = self.pygame
        self._fit(world)
        surf = pg.Surface(self.size)
        surf.fill(_BG)
        for xmin, ymin, xmax, ymax in world.block_array():
            (x0, y1), (x1, y0) = self.to_px(np.array([[xmin, ymin], [xmax, ymax]]))
            pg.draw.rect(surf, _BLOCK, pg.Rect(x0, y0, max(x1 - x0, 1), max(y1 - y0, 1)))
        for a, b in self.to_px(world.walls.segments()):
            pg.draw.line(surf, _LINE, a, b, 1)
        self._world_key, self._background = id(world), surf
        return surf

    # -- drawing ------------------------------------------------------------------------------
    def draw(self, world: World, state: RenderState) -> np.ndarray | None:
        """Draw one frame; returns an (H, W, 3) uint8 array in ``rgb_array`` mode, else None."""
        pg = self.pygame
        canvas = self._static(world).copy()
        robot = world.robot
        route = np.asarray(state.route, dtype=np.float64).reshape(-1, 2)
        if len(route):
            pts = self.to_px(route)
            if len(pts) > 1:
                pg.draw.lines(canvas, _ROUTE, False, pts, 1)
            for i, p in enumerate(pts):
                color = _DONE if i < state.waypoint_index else _ROUTE
                pg.draw.circle(canvas, color, p, 4)
                if i == state.waypoint_index:
                    pg.draw.circle(canvas, _ROUTE, p, 8, 2)
        # the true trail wide underneath, the estimate thin on top: both stay visible when the
        # estimate is within a pixel of the truth (one pixel is a few millimetres)
        for trail, color, width in ((state.true_trail, _TRUE, 5), (state.est_trail, _EST, 2)):
            if len(trail) > 1:
                pg.draw.lines(canvas, color, False, self.to_px(np.asarray(trail)[:, :2]), width)

        x, y, th = np.asarray(state.true_pose, dtype=np.float64)
        c, s = np.cos(th), np.sin(th)
        mounts = robot.sensor_array()
        d_max = np.array([sen.d_max for sen in robot.sensors])
        for (mx, my, ma), d, dm in zip(mounts, np.asarray(state.ir_measured), d_max):
            ox, oy = x + c * mx - s * my, y + s * mx + c * my
            valid = np.isfinite(d)
            length = d if valid else dm
            end = (ox + length * np.cos(th + ma), oy + length * np.sin(th + ma))
            a, b = self.to_px(np.array([[ox, oy], end]))
            pg.draw.line(canvas, _VALID if valid else _INVALID, a, b, 1)

        centre = self.to_px(np.array([x, y]))
        radius = max(robot.body_radius * self._scale, 2)
        pg.draw.circle(canvas, _COLLIDE if state.collision else _ROBOT, centre, radius, 2)
        nose = self.to_px(np.array([x + robot.body_radius * c, y + robot.body_radius * s]))
        pg.draw.line(canvas, _ROBOT, centre, nose, 2)

        ex, ey, eth = np.asarray(state.est_pose, dtype=np.float64)
        ell = covariance_ellipse((ex, ey), np.asarray(state.cov)[:2, :2])
        pg.draw.polygon(canvas, _EST, self.to_px(ell), 1)
        ec = self.to_px(np.array([ex, ey]))
        pg.draw.circle(canvas, _EST, ec, 3)
        tip = self.to_px(np.array([ex + 0.6 * robot.body_radius * np.cos(eth),
                                   ey + 0.6 * robot.body_radius * np.sin(eth)]))
        pg.draw.line(canvas, _EST, ec, tip, 2)

        if self.mode == "human":
            if self.window is None:
                pg.display.init()
                pg.display.set_caption("omni-nav")
                self.window = pg.display.set_mode(self.size)
                self.clock = pg.time.Clock()
            self.window.blit(canvas, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(self.fps)
            return None
        return np.transpose(np.array(pg.surfarray.pixels3d(canvas)), (1, 0, 2)).copy()

    def close(self) -> None:
        if self.window is not None:
            self.pygame.display.quit()
            self.window = None
