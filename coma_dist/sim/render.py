"""Replays of one battle and their GIF drawing, kept out of the engine.

The engine only keeps arrays; a :class:`Replay` copies the per-step unit arrays of
one battle of a batch (positions, health, shield, alive, who hit whom) plus the
static tables needed to draw them, so a replay can be saved, inspected in tests
or drawn long after the simulator has moved on. Drawing uses Pillow, which is in
the optional ``viz`` extra, so it is imported only when a GIF is written.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # the engine imports nothing from here, and we only need its type
    from coma_dist.sim.engine import BatchedSim

Policy = Callable[["BatchedSim"], np.ndarray]

# colours (RGB)
_BLOCKED = (58, 58, 64)
_WALKABLE = (214, 208, 190)
_GRID_LINE = (200, 194, 176)
_TEAM = ((40, 90, 220), (210, 45, 45))  # allies blue, enemies red
_SHOT = ((70, 150, 255), (255, 110, 40))  # shot lines, per shooter team
_HEAL = (30, 190, 60)
_FLYING_RING = (255, 215, 0)
_HP_BAR = (40, 200, 70)
_HP_BACK = (60, 20, 20)
_SHIELD_BAR = (60, 200, 255)
_CAPTION_BG = (24, 24, 28)
_CAPTION_FG = (240, 240, 240)
_CAPTION_H = 40  # two caption lines
_MIN_VIEW = 12.0  # map units: the smallest cropped window side


class PillowMissingError(ImportError):
    """Pillow is not installed; GIF replays need the optional ``viz`` extra."""


def _pillow() -> tuple[Any, Any, Any]:
    """Import Pillow on first use, with an error that says how to install it."""
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ImportError as exc:
        raise PillowMissingError(
            "writing replay GIFs needs Pillow, which is not installed; "
            "install the viz extra: pip install 'coma-dist[viz]' (or: pip install pillow)"
        ) from exc
    return Image, ImageDraw, ImageFont


@dataclass
class Replay:
    """Per-step copies of one battle's unit arrays. Frame 0 is the state after reset.

    Arrays with a leading T axis have one row per frame (n_steps + 1 rows); ``reward[t]`` is
    the reward of the step that produced frame t (0 for frame 0) and ``shots[t, i]`` the unit
    that unit i hit or healed during that step (-1 for none).
    """

    map_name: str
    unit_names: tuple[str, ...]  # [U]
    team: np.ndarray  # [U] int8, 0 ally, 1 enemy
    radius: np.ndarray  # [U] float32
    flying: np.ndarray  # [U] bool
    healer: np.ndarray  # [U] bool
    health_max: np.ndarray  # [U] float32
    shield_max: np.ndarray  # [U] float32
    map_size: tuple[float, float]  # (width, height)
    pathable: np.ndarray  # [H, W] bool, pathable[y, x]
    positions: np.ndarray  # [T, U, 2] float32
    health: np.ndarray  # [T, U] float32
    shield: np.ndarray  # [T, U] float32
    alive: np.ndarray  # [T, U] bool
    shots: np.ndarray  # [T, U] int32
    reward: np.ndarray  # [T] float32
    outcome: str  # 'won', 'lost', 'draw', 'time limit' or 'unfinished'

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def episode_return(self) -> float:
        return float(self.reward.sum())

    def view(self, scale: int = 24, crop: bool = True) -> _View:
        """The drawn window: the whole map, or (crop) the area the units use, plus a margin.

        SMAC battles use a small part of a 32 x 32 map; cropping lets units be drawn large.
        """
        if not crop:
            return _View(0, 0, int(self.map_size[0]), int(self.map_size[1]), scale)
        margin = 2.0 + float(self.radius.max(initial=0.0))
        lo = self.positions.reshape(-1, 2).min(0) - margin
        hi = self.positions.reshape(-1, 2).max(0) + margin
        size = np.asarray(self.map_size, dtype=np.float64)
        span = np.maximum(hi - lo, _MIN_VIEW)  # grow small boxes around their centre
        centre = (lo + hi) / 2
        lo = np.clip(np.floor(centre - span / 2), 0, None)
        hi = np.minimum(np.ceil(centre + span / 2), size)
        return _View(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]), scale)

    def image_size(self, scale: int = 24, crop: bool = True) -> tuple[int, int]:
        """(width, height) in pixels of every frame: the view plus a caption band below it."""
        width, height = self.view(scale, crop).size
        return width, height + _CAPTION_H

    def save_gif(
        self, path: str | Path, scale: int = 24, fps: float = 4.0, crop: bool = True, hold_last_s: float = 1.5
    ) -> Path:
        """Draw every frame and write an animated GIF (one GIF frame per replay frame).

        ``scale`` is pixels per map unit; ``crop`` draws only the area the units use.
        """
        image_mod, draw_mod, font_mod = _pillow()
        font = _font(font_mod, 13)
        view = self.view(scale, crop)
        background = self._background(image_mod, draw_mod, view)
        frames = [self._draw_frame(t, background, draw_mod, font, view) for t in range(self.n_frames)]
        step_ms = max(20, int(round(1000.0 / fps)))
        durations = [step_ms] * len(frames)
        durations[-1] = max(step_ms, int(hold_last_s * 1000))
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        # optimize=False and disposal=1 keep one GIF frame per replay frame (the caption changes
        # every step, so Pillow never merges two frames either).
        frames[0].save(
            path,
            save_all=True,
            append_images=frames[1:],
            duration=durations,
            loop=0,
            optimize=False,
            disposal=1,
        )
        return path

    # -- drawing ---------------------------------------------------------------------------------

    def _background(self, image_mod: Any, draw_mod: Any, view: _View) -> Any:
        """The view's terrain: walkable cells shaded light, blocked cells dark, a faint grid every 4 units."""
        full_w, full_h = int(round(self.map_size[0] * view.scale)), int(round(self.map_size[1] * view.scale))
        grid = np.asarray(self.pathable, dtype=bool)[::-1]  # row 0 of the image is the top of the map
        rgb = np.where(grid[..., None], np.array(_WALKABLE, np.uint8), np.array(_BLOCKED, np.uint8))
        terrain = image_mod.fromarray(rgb.astype(np.uint8), "RGB").resize((full_w, full_h), image_mod.NEAREST)
        left, top = view.x0 * view.scale, full_h - view.y1 * view.scale
        width, height = view.size
        terrain = terrain.crop((left, top, left + width, top + height))
        canvas = image_mod.new("RGB", (width, height + _CAPTION_H), _CAPTION_BG)
        canvas.paste(terrain, (0, 0))
        draw = draw_mod.Draw(canvas)
        for k in range(view.x0 - view.x0 % 4 + 4, view.x1, 4):
            x = view.px((k, 0))[0]
            draw.line([(x, 0), (x, height - 1)], fill=_GRID_LINE)
        for k in range(view.y0 - view.y0 % 4 + 4, view.y1, 4):
            y = view.px((0, k))[1]
            draw.line([(0, y), (width - 1, y)], fill=_GRID_LINE)
        return canvas

    def _death_frame(self) -> np.ndarray:
        """[U] first frame at which each unit is dead (n_frames if it never dies)."""
        dead = ~self.alive
        return np.where(dead.any(axis=0), dead.argmax(axis=0), self.n_frames)

    def _draw_frame(self, t: int, background: Any, draw_mod: Any, font: Any, view: _View) -> Any:
        img = background.copy()
        draw = draw_mod.Draw(img)
        pos, died = self.positions[t], self._death_frame()
        order = np.argsort(self.alive[t], kind="stable")  # dead units underneath the living
        for i in order:
            self._draw_unit(draw, int(i), pos[i], t - int(died[i]), view)
        for i in np.flatnonzero(self.shots[t] >= 0):
            j = int(self.shots[t, i])
            colour = _HEAL if self.healer[i] else _SHOT[int(self.team[i])]
            a, b = view.px(pos[i]), view.px(pos[j])
            a, b = _offset_line(a, b, 1.5 if self.team[i] == 0 else -1.5)  # mutual shots stay visible
            draw.line([a, b], fill=colour, width=max(2, view.scale // 8))
            r = max(2, view.scale // 6)
            draw.ellipse([b[0] - r, b[1] - r, b[0] + r, b[1] + r], fill=colour)
        for i in np.flatnonzero(self.alive[t]):  # bars last, so no body or shot hides them
            self._draw_bars(draw, t, int(i), pos[i], view)
        self._draw_caption(draw, t, font, view.size[1])
        return img

    def _draw_unit(self, draw: Any, i: int, xy: np.ndarray, dead_for: int, view: _View) -> None:
        """A circle sized by radius, a ring if flying, a cross if a healer; a fading X once dead."""
        cx, cy = view.px(xy)
        scale = view.scale
        r = max(3.0, float(self.radius[i]) * scale)
        box = [cx - r, cy - r, cx + r, cy + r]
        base = _TEAM[int(self.team[i])]
        if dead_for >= 0:
            fade = min(0.85, 0.45 + 0.1 * dead_for)
            colour = _blend(base, _WALKABLE, fade)
            draw.ellipse(box, fill=colour, outline=_blend((0, 0, 0), _WALKABLE, fade))
            k = r * 0.7
            cross = _blend((20, 20, 20), _WALKABLE, fade - 0.3)  # the cross outlasts the body
            draw.line([(cx - k, cy - k), (cx + k, cy + k)], fill=cross, width=2)
            draw.line([(cx - k, cy + k), (cx + k, cy - k)], fill=cross, width=2)
            return
        if self.flying[i]:
            ring = [cx - r - 3, cy - r - 3, cx + r + 3, cy + r + 3]
            draw.ellipse(ring, outline=_FLYING_RING, width=2)
        draw.ellipse(box, fill=base, outline=(0, 0, 0), width=1)
        if self.healer[i]:
            k = r * 0.55
            draw.line([(cx - k, cy), (cx + k, cy)], fill=(255, 255, 255), width=2)
            draw.line([(cx, cy - k), (cx, cy + k)], fill=(255, 255, 255), width=2)

    def _draw_bars(self, draw: Any, t: int, i: int, xy: np.ndarray, view: _View) -> None:
        """Health (green) and, for shielded units, shield (cyan) bars above the unit."""
        cx, cy = view.px(xy)
        scale = view.scale
        r = max(3.0, float(self.radius[i]) * scale)
        bar_w, bar_h = max(2 * r, 12.0), max(3, scale // 5)
        top = cy - r - (5 if self.flying[i] else 3) - bar_h
        self._bar(draw, cx, top, bar_w, bar_h, self.health[t, i] / max(self.health_max[i], 1e-6), _HP_BAR)
        if self.shield_max[i] > 0:
            frac = self.shield[t, i] / self.shield_max[i]
            self._bar(draw, cx, top - bar_h - 1, bar_w, bar_h, frac, _SHIELD_BAR)

    @staticmethod
    def _bar(draw: Any, cx: float, top: float, width: float, height: float, frac: float, fill: tuple) -> None:
        left = cx - width / 2
        draw.rectangle([left, top, left + width, top + height], fill=_HP_BACK)
        frac = float(np.clip(frac, 0.0, 1.0))
        if frac > 0:
            draw.rectangle([left, top, left + width * frac, top + height], fill=fill)

    def _draw_caption(self, draw: Any, t: int, font: Any, top: int) -> None:
        """Two lines under the map: step and return so far; units left and, at the end, the outcome."""
        allies = int(self.alive[t][self.team == 0].sum())
        enemies = int(self.alive[t][self.team == 1].sum())
        first = f"{self.map_name}   step {t}/{self.n_frames - 1}   return {float(self.reward[: t + 1].sum()):.2f}"
        second = f"allies {allies}/{int((self.team == 0).sum())}   enemies {enemies}/{int((self.team == 1).sum())}"
        if t == self.n_frames - 1:
            second += f"   {self.outcome.upper()}"
        draw.text((6, top + 3), first, fill=_CAPTION_FG, font=font)
        draw.text((6, top + 3 + _CAPTION_H // 2), second, fill=_CAPTION_FG, font=font)


@dataclass(frozen=True)
class _View:
    """A window [x0, x1) x [y0, y1) of the map drawn at ``scale`` pixels per map unit."""

    x0: int
    y0: int
    x1: int
    y1: int
    scale: int

    @property
    def size(self) -> tuple[int, int]:
        return (self.x1 - self.x0) * self.scale, (self.y1 - self.y0) * self.scale

    def px(self, xy: Any) -> tuple[float, float]:
        """Map coordinates (y up) to pixels of the window (y down)."""
        return float((xy[0] - self.x0) * self.scale), float((self.y1 - xy[1]) * self.scale)


def _offset_line(a: tuple[float, float], b: tuple[float, float], d: float) -> tuple[tuple, tuple]:
    """The segment a-b shifted ``d`` pixels sideways (to its left, walking from a to b)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    norm = max((dx * dx + dy * dy) ** 0.5, 1e-6)
    ox, oy = -dy / norm * d, dx / norm * d
    return (a[0] + ox, a[1] + oy), (b[0] + ox, b[1] + oy)


def _font(font_mod: Any, size: int) -> Any:
    """Pillow's bundled font at ``size`` (Pillow >= 10.1), else its small bitmap font."""
    try:
        return font_mod.load_default(size=size)
    except TypeError:
        return font_mod.load_default()


def _blend(a: tuple[int, int, int], b: tuple[int, int, int], w: float) -> tuple[int, int, int]:
    """``a`` faded towards ``b`` by weight w (GIF frames have no alpha, so fading is a blend)."""
    return tuple(int(round((1 - w) * x + w * y)) for x, y in zip(a, b, strict=True))  # type: ignore[return-value]


# -- recording --------------------------------------------------------------------------------------


def _outcome(won: bool, terminated: bool, truncated: bool, allies_left: int, enemies_left: int) -> str:
    if won:
        return "won"
    if truncated:
        return "time limit"
    if terminated:
        return "draw" if allies_left == 0 and enemies_left == 0 else "lost"
    return "unfinished"


def record_episode(sim: BatchedSim, policy: Policy, battle: int = 0, max_steps: int | None = None) -> Replay:
    """Reset, step the whole batch with ``policy`` and copy battle ``battle``'s arrays after every step.

    The other battles of the batch run along (they are one array program) but only ``battle``
    is recorded; recording stops when it is done or after ``max_steps`` steps.
    """
    if not 0 <= battle < sim.n_envs:
        raise ValueError(f"battle must be in [0, {sim.n_envs}), got {battle}")
    sim.reset()
    tables = sim.tables
    limit = max_steps if max_steps is not None else int(sim.episode_limit) + 1
    frames: dict[str, list[np.ndarray]] = {k: [] for k in ("pos", "health", "shield", "alive", "shot")}

    def grab() -> None:
        for key, rows in frames.items():
            rows.append(getattr(sim.state, f"unit_{key}")[battle].copy())

    grab()
    frames["shot"][0][:] = -1  # nobody has shot before the first step
    rewards = [0.0]
    terminated = truncated = won = False
    for _ in range(limit):
        if bool(sim.state.done[battle]):
            break
        result = sim.step(policy(sim))
        grab()
        rewards.append(float(result.reward[battle]))
        terminated, truncated = bool(result.terminated[battle]), bool(result.truncated[battle])
        won = bool(result.battle_won[battle])
    alive = frames["alive"][-1]
    team = np.asarray(tables.team)
    outcome = _outcome(won, terminated, truncated, int(alive[team == 0].sum()), int(alive[team == 1].sum()))
    return Replay(
        map_name=str(getattr(sim.scenario, "name", "")),
        unit_names=tuple(tables.unit_names),
        team=team.copy(),
        radius=np.asarray(tables.radius, np.float32).copy(),
        flying=np.asarray(tables.flying, bool).copy(),
        healer=np.asarray(tables.healer, bool).copy(),
        health_max=np.asarray(tables.health_max, np.float32).copy(),
        shield_max=np.asarray(tables.shield_max, np.float32).copy(),
        map_size=(float(tables.map_size[0]), float(tables.map_size[1])),
        pathable=np.asarray(tables.pathable, bool).copy(),
        positions=np.stack(frames["pos"]).astype(np.float32),
        health=np.stack(frames["health"]).astype(np.float32),
        shield=np.stack(frames["shield"]).astype(np.float32),
        alive=np.stack(frames["alive"]).astype(bool),
        shots=np.stack(frames["shot"]).astype(np.int32),
        reward=np.asarray(rewards, np.float32),
        outcome=outcome,
    )
