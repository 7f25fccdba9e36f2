"""Replays of a real 3m battle: what is recorded, the GIF written from it, and the Pillow guard."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

from coma_dist.policies.scripted import make_policy
from coma_dist.sim.engine import BatchedSim
from coma_dist.sim.render import _CAPTION_H as CAPTION_H
from coma_dist.sim.render import PillowMissingError, Replay, record_episode
from tests.helpers.optional import need

Image = need("PIL.Image")  # the viz extra: a skip locally without it, a failure under CI

SCALE = 8  # small frames keep the test fast


def focus_fire_replay(n_envs: int, seed: int, battle: int) -> Replay:
    """A whole focus-fire 3m episode; spawn jitter makes the battles of a batch differ."""
    sim = BatchedSim("3m", n_envs=n_envs, seed=seed, spawn_jitter=1.0)
    return record_episode(sim, make_policy("focus_fire", sim, 0), battle=battle)


@pytest.fixture(scope="module")
def replay() -> Replay:
    """Battle 1 of a batch of 2."""
    return focus_fire_replay(n_envs=2, seed=3, battle=1)


def test_replay_records_one_battle_frame_per_step(replay: Replay) -> None:
    n_units = 6
    assert replay.positions.shape == (replay.n_frames, n_units, 2)
    assert replay.health.shape == replay.shield.shape == replay.alive.shape == (replay.n_frames, n_units)
    assert 2 <= replay.n_frames <= 61  # reset frame + at most episode_limit steps
    assert replay.reward[0] == 0.0 and np.all(replay.shots[0] == -1)
    assert list(replay.team) == [0, 0, 0, 1, 1, 1]
    assert replay.outcome in ("won", "lost", "draw", "time limit")
    assert replay.outcome != "unfinished"
    # dead units stay dead and have no health
    assert np.all(replay.alive[1:] <= replay.alive[:-1])
    assert np.all(replay.health[~replay.alive] == 0)
    assert (replay.shots >= 0).any(), "focus fire on 3m should shoot"


def test_replay_is_the_requested_battle(replay: Replay) -> None:
    """Battle 1 of a batch seeded 3 is the battle seeded 4 run alone, not battle 0."""
    alone = focus_fire_replay(n_envs=1, seed=4, battle=0)
    assert alone.n_frames == replay.n_frames
    np.testing.assert_array_equal(alone.positions, replay.positions)
    np.testing.assert_array_equal(alone.shots, replay.shots)
    np.testing.assert_array_equal(alone.reward, replay.reward)
    other = focus_fire_replay(n_envs=2, seed=3, battle=0)
    assert not np.array_equal(other.positions[0], replay.positions[0])


def test_max_steps_stops_early() -> None:
    sim = BatchedSim("3m", n_envs=1, seed=0)
    short = record_episode(sim, make_policy("random", sim, 0), max_steps=4)
    assert short.n_frames == 5
    with pytest.raises(ValueError, match="battle"):
        record_episode(sim, make_policy("random", sim, 0), battle=1)


def test_gif_has_one_frame_per_replay_frame(replay: Replay, tmp_path) -> None:
    path = replay.save_gif(tmp_path / "sub" / "3m.gif", scale=SCALE, fps=8)
    with Image.open(path) as gif:
        assert gif.n_frames == replay.n_frames
        assert gif.size == replay.image_size(SCALE)
    width, height = replay.image_size(SCALE)
    assert 12 * SCALE <= width < 32 * SCALE and height > 12 * SCALE  # cropped to where the units go
    full = replay.save_gif(tmp_path / "full.gif", scale=SCALE, crop=False)
    with Image.open(full) as gif:
        assert gif.n_frames == replay.n_frames
        assert gif.size == replay.image_size(SCALE, crop=False) == (32 * SCALE, 32 * SCALE + CAPTION_H)


def _shot_colour_pixels(img, colours: list[tuple[int, int, int]]) -> int:
    rgb = np.asarray(img.convert("RGB"), dtype=np.int32)
    return sum(int((np.abs(rgb - np.array(c)).sum(-1) < 40).sum()) for c in colours)


def test_shots_are_drawn(replay: Replay, tmp_path) -> None:
    """The frame with the most shots has many more shot-coloured pixels than the same frame without."""
    from coma_dist.sim.render import _HEAL, _SHOT

    t = int((replay.shots >= 0).sum(axis=1).argmax())
    quiet = dataclasses.replace(replay, shots=np.full_like(replay.shots, -1))
    frames = []
    for name, rep in (("shots", replay), ("quiet", quiet)):
        path = rep.save_gif(tmp_path / f"{name}.gif", scale=SCALE)
        with Image.open(path) as gif:
            gif.seek(t)
            frames.append(_shot_colour_pixels(gif, [*_SHOT, _HEAL]))
    assert frames[0] > frames[1] + 10


def test_missing_pillow_is_a_clear_error(replay: Replay, tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "PIL", None)  # makes `from PIL import ...` raise ImportError
    with pytest.raises(PillowMissingError, match=r"viz"):
        replay.save_gif(tmp_path / "x.gif")
    assert not (tmp_path / "x.gif").exists()
