"""Episodes on the wire: real collector episodes survive pack/encode/decode/unpack, corruptions are refused."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch

from coma_dist.config import ActorConfig, EnvConfig
from coma_dist.envs.factory import make_env
from coma_dist.nn.actor import RNNActor
from coma_dist.nn.inputs import actor_input_dim
from coma_dist.train.episodes import episodes_to_batch
from coma_dist.train.streaming import StreamingCollector
from coma_dist.wire import messages as m
from coma_dist.wire.base import PROTOCOL_VERSION, Message, WireError
from coma_dist.wire.codec import decode, encode
from coma_dist.wire.episodes import (
    ROW_ARRAYS,
    SPEC_KEYS,
    STEP_ARRAYS,
    make_spec,
    pack_episodes,
    spec_mismatch,
    unpack_episodes,
)

K = 6  # episodes per message
VERSION_EVERY = 8  # collector steps between pretend parameter updates (episodes then span versions)
SESSION = "0123456789abcdef"
Edit = Callable[[dict[str, np.ndarray]], None]


@pytest.fixture(scope="module")
def collected() -> tuple[list[dict], dict, int]:
    """K finished 3m episodes from the real streaming collector, the env spec and the newest version."""
    env = make_env(EnvConfig(map="3m", n_envs=4), seed=0)
    info = env.get_env_info()
    torch.manual_seed(0)
    actor = RNNActor(actor_input_dim(info, ActorConfig()), 16, info["n_actions"])
    collector = StreamingCollector(
        env, actor, ActorConfig(), info, torch.device("cpu"), torch.Generator().manual_seed(0)
    )
    steps = 0
    while len(collector.finished) < K:
        collector.policy_version = steps // VERSION_EVERY
        collector.step(0.5 / (1 + steps // VERSION_EVERY))
        steps += 1
    return collector.pop_finished(K), make_spec("smac_sim", "3m", info), collector.policy_version


@pytest.fixture(scope="module")
def received(collected) -> Message:
    episodes, _, _ = collected
    return decode(encode(pack_episodes(episodes, SESSION, sender="w1", seq=5)))


def unpack(msg: Message, collected, **kw) -> list[dict]:
    _, spec, version = collected
    return unpack_episodes(msg, kw.pop("spec", spec), kw.pop("current_version", version), **kw)


def corrupted(msg: Message, edit: Edit) -> Message:
    """Copy the (read-only) arrays, edit them, and send them through the codec again."""
    arrays = {k: np.array(v) for k, v in msg.arrays.items()}
    edit(arrays)
    return decode(encode(m.make(m.EPISODES, arrays=arrays, session=msg.body.session)))


def rejected(msg: Message, collected, **kw) -> WireError:
    with pytest.raises(WireError) as err:
        unpack(msg, collected, **kw)
    return err.value


# -- round trip -------------------------------------------------------------------------------------


def test_packing_puts_rows_and_steps_end_to_end(collected, received):
    episodes, spec, _ = collected
    lengths = [e["length"] for e in episodes]
    steps, rows = sum(lengths), sum(lengths) + K
    a = received.arrays
    assert (received.type, received.sender, received.seq) == ("episodes", "w1", 5)
    assert received.body.to_dict() == {"session": SESSION}
    assert a["lengths"].tolist() == lengths and a["lengths"].dtype == np.int32
    assert a["obs"].shape == (rows, spec["n_agents"], spec["obs_shape"])
    assert a["avail"].shape == (rows, spec["n_agents"], spec["n_actions"])
    assert all(a[k].shape[0] == rows for k in ROW_ARRAYS)
    assert all(a[k].shape == (steps,) for k in STEP_ARRAYS)
    assert a["won"].tolist() == [e["won"] for e in episodes]


def test_round_trip_keeps_every_field(collected, received):
    episodes, _, _ = collected
    out = unpack(received, collected)
    assert len(out) == K
    for got, sent in zip(out, episodes, strict=True):
        assert got.keys() == sent.keys()
        for key in ROW_ARRAYS + STEP_ARRAYS:
            assert got[key].shape == sent[key].shape, key
            assert np.array_equal(got[key], sent[key]), key
        assert (got["length"], got["won"]) == (sent["length"], sent["won"])
        assert got["return"] == float(sent["reward"].astype(np.float64).sum())
        assert got["return"] == pytest.approx(sent["return"], abs=1e-4)


def test_bootstrap_row_is_kept(collected, received):
    episodes, _, _ = collected
    for got, sent in zip(unpack(received, collected), episodes, strict=True):
        length = got["length"]
        assert all(len(got[k]) == length + 1 for k in ROW_ARRAYS)
        assert all(len(got[k]) == length for k in STEP_ARRAYS)
        assert np.array_equal(got["obs"][length], sent["obs"][length])
        assert np.array_equal(got["actions"][length], sent["actions"][length])
        last_avail = np.take_along_axis(got["avail"][length], got["actions"][length][:, None], axis=-1)
        assert last_avail.all()  # the never-executed bootstrap action is one the final state allows


def test_row_tags_say_which_policy_acted(collected, received):
    episodes, _, version = collected
    out = unpack(received, collected)
    tags = received.arrays["version"]
    assert len(np.unique(tags)) > 2 and int(tags.max()) <= version
    assert any(e["version"][0] != e["version"][-1] for e in out)  # an episode spanning updates
    assert len(np.unique(received.arrays["epsilon"])) > 2
    for got, sent in zip(out, episodes, strict=True):
        assert got["version"].dtype == np.int64 and got["epsilon"].dtype == np.float32
        assert np.array_equal(got["version"], sent["version"]) and np.array_equal(got["epsilon"], sent["epsilon"])


def test_unpacked_episodes_are_read_only_views_and_batch_like_the_originals(collected, received):
    episodes, _, _ = collected
    out = unpack(received, collected)
    assert all(np.shares_memory(e["obs"], received.arrays["obs"]) for e in out)
    assert not any(e[k].flags.writeable for e in out for k in ROW_ARRAYS + STEP_ARRAYS)
    ours, theirs = episodes_to_batch(out), episodes_to_batch(episodes)
    for name in ("obs", "state", "avail_actions", "actions", "behaviour_probs", "reward", "terminated", "filled"):
        assert torch.equal(getattr(ours, name), getattr(theirs, name)), name


# -- corruptions ------------------------------------------------------------------------------------


def cut(*names: str, index=np.s_[..., :-1]) -> Edit:
    def edit(a: dict[str, np.ndarray]) -> None:
        for name in names:
            a[name] = np.ascontiguousarray(a[name][index])

    return edit


def put(name: str, index, value) -> Edit:
    def edit(a: dict[str, np.ndarray]) -> None:
        a[name][index] = value

    return edit


def _last_step(a: dict[str, np.ndarray], episode: int = 0) -> int:
    return int(a["lengths"][: episode + 1].sum()) - 1


def _end_one_step_early(a: dict[str, np.ndarray]) -> None:
    last = _last_step(a)
    a["terminated"][last] = a["truncated"][last] = False
    a["terminated"][last - 1] = True


def _second_terminal(a: dict[str, np.ndarray]) -> None:
    a["terminated"][_last_step(a) - 1] = True


def _truncated_mid_episode(a: dict[str, np.ndarray]) -> None:
    assert a["lengths"][1] > 3
    a["truncated"][_last_step(a, 1) - 3] = True


def _both_flags(a: dict[str, np.ndarray]) -> None:
    last = _last_step(a)
    a["terminated"][last] = a["truncated"][last] = True


def _no_terminal(a: dict[str, np.ndarray]) -> None:
    last = _last_step(a, 2)
    a["terminated"][last] = a["truncated"][last] = False


def _taken_action_unavailable(a: dict[str, np.ndarray]) -> None:
    assert a["avail"][0, 0].sum() > 1  # another action stays available: only the taken one is at fault
    a["avail"][0, 0, a["actions"][0, 0]] = False


def _lengths(delta: int) -> Edit:
    def edit(a: dict[str, np.ndarray]) -> None:
        a["lengths"][0] += delta

    return edit


CORRUPTIONS = [
    pytest.param(cut("obs"), "shape", "", id="obs width"),
    pytest.param(cut("state"), "shape", "", id="state width"),
    pytest.param(cut("obs", "avail", "actions", "probs", index=np.s_[:, :-1]), "shape", "", id="n_agents"),
    pytest.param(cut("avail"), "shape", "", id="n_actions"),
    pytest.param(cut(*ROW_ARRAYS, index=np.s_[:-1]), "shape", "", id="bootstrap row missing"),
    pytest.param(cut("reward", index=np.s_[:-1]), "shape", "", id="reward count"),
    pytest.param(cut("won", index=np.s_[:-1]), "shape", "", id="won count"),
    pytest.param(_lengths(-1), "shape", "", id="lengths short of the rows"),
    pytest.param(_lengths(+1), "shape", "", id="lengths beyond the rows"),
    pytest.param(put("lengths", 0, 61), "values", "lengths", id="length above the limit"),
    pytest.param(put("lengths", 0, 0), "values", "lengths", id="length zero"),
    pytest.param(put("lengths", 1, -5), "values", "lengths", id="length negative"),
    pytest.param(put("obs", (3, 1, 2), np.nan), "values", "obs", id="NaN obs"),
    pytest.param(put("obs", (-1, 0, 0), np.inf), "values", "obs", id="inf obs in a bootstrap row"),
    pytest.param(put("state", (7, 4), -np.inf), "values", "state", id="inf state"),
    pytest.param(put("reward", 11, np.nan), "values", "reward", id="NaN reward"),
    pytest.param(put("reward", 0, np.inf), "values", "reward", id="inf reward"),
    pytest.param(put("actions", (2, 1), 9), "values", "outside", id="action = n_actions"),
    pytest.param(put("actions", (2, 1), -1), "values", "outside", id="negative action"),
    pytest.param(_taken_action_unavailable, "values", "not available", id="action not available"),
    pytest.param(put("avail", (5, 1), False), "values", "no available", id="row with no available action"),
    pytest.param(put("probs", (4, 2), 0.0), "values", "probabilities", id="probability 0"),
    pytest.param(put("probs", (4, 2), 1.0001), "values", "probabilities", id="probability above 1"),
    pytest.param(put("probs", (4, 2), np.nan), "values", "probabilities", id="NaN probability"),
    pytest.param(put("epsilon", 9, -0.01), "values", "epsilon", id="negative epsilon"),
    pytest.param(put("epsilon", 9, 1.01), "values", "epsilon", id="epsilon above 1"),
    pytest.param(put("epsilon", 9, np.nan), "values", "epsilon", id="NaN epsilon"),
    pytest.param(put("version", 2, 10**6), "values", "versions", id="version from the future"),
    pytest.param(put("version", 0, -1), "values", "versions", id="negative version"),
    pytest.param(_end_one_step_early, "values", "end", id="terminal flag before the last step"),
    pytest.param(_second_terminal, "values", "end", id="two terminal flags"),
    pytest.param(_truncated_mid_episode, "values", "end", id="truncated flag mid-episode"),
    pytest.param(_no_terminal, "values", "end", id="no terminal flag"),
    pytest.param(cut("noise", index=np.s_[:-1]), "shape", "", id="latent count"),
    pytest.param(put("noise", 1, 1), "values", "latent", id="a latent where the spec has none"),
    pytest.param(put("noise", 0, -1), "values", "latent", id="negative latent"),
]


@pytest.mark.parametrize(("edit", "reason", "words"), CORRUPTIONS)
def test_corruption_is_rejected(collected, received, edit, reason, words):
    err = rejected(corrupted(received, edit), collected)
    assert err.reason == reason
    assert words in str(err)


def test_the_untouched_copy_is_accepted(collected, received):
    assert [e["length"] for e in unpack(corrupted(received, lambda a: None), collected)] == received.arrays[
        "lengths"
    ].tolist()


@pytest.mark.parametrize(
    "edit",
    [
        put("probs", np.s_[:], 1.0),
        put("epsilon", np.s_[:], 0.0),
        put("epsilon", np.s_[:], 1.0),
        put("version", np.s_[:], 0),
        _both_flags,
    ],
    ids=["probability 1", "epsilon 0", "epsilon 1", "version 0", "terminated and truncated"],
)
def test_boundary_values_are_accepted(collected, received, edit):
    assert len(unpack(corrupted(received, edit), collected)) == K


def test_latents_within_the_specs_noise_dim_are_accepted_and_kept(collected, received):
    _, spec, _ = collected
    with_z = corrupted(received, put("noise", np.s_[:3], [2, 0, 1]))
    assert [e["noise"] for e in unpack(with_z, collected, spec={**spec, "noise_dim": 3})][:3] == [2, 0, 1]
    assert rejected(with_z, collected, spec={**spec, "noise_dim": 2}).reason == "values"


def test_version_must_not_be_ahead_of_the_learner(collected, received):
    newest = int(received.arrays["version"].max())
    assert len(unpack(received, collected, current_version=newest)) == K
    assert rejected(received, collected, current_version=newest - 1).reason == "values"


def test_too_many_episodes(collected, received):
    assert len(unpack(received, collected, max_episodes=K)) == K
    assert rejected(received, collected, max_episodes=K - 1).reason == "shape"
    assert (
        rejected(corrupted(received, cut(*ROW_ARRAYS, "lengths", "won", index=np.s_[:0])), collected).reason == "shape"
    )  # zero episodes


def test_a_learner_with_another_spec_refuses(collected, received):
    _, spec, _ = collected
    assert rejected(received, collected, spec={**spec, "n_agents": 4}).reason == "shape"
    assert rejected(received, collected, spec={**spec, "obs_shape": 31}).reason == "shape"
    assert rejected(received, collected, spec={**spec, "episode_limit": 40}).reason == "values"


# -- specs ------------------------------------------------------------------------------------------


def test_make_spec_has_every_key(collected):
    _, spec, _ = collected
    assert tuple(spec) == SPEC_KEYS
    assert (spec["env"], spec["map"], spec["n_agents"], spec["n_actions"], spec["obs_shape"]) == (
        "smac_sim",
        "3m",
        3,
        9,
        30,
    )
    assert (spec["episode_limit"], spec["protocol"]) == (60, PROTOCOL_VERSION)


def test_spec_mismatch_lists_exactly_the_differing_keys(collected):
    _, spec, _ = collected
    assert spec_mismatch(spec, dict(spec)) == []
    assert spec_mismatch(spec, {**spec, "comment": "ignored"}) == []
    diff = spec_mismatch(spec, {**spec, "map": "8m", "n_agents": 8})
    assert diff == ["map: ours '3m', theirs '8m'", "n_agents: ours 3, theirs 8"]
    missing = {k: v for k, v in spec.items() if k != "protocol"}
    assert spec_mismatch(spec, missing) == [f"protocol: ours {PROTOCOL_VERSION}, theirs None"]
    assert [d.split(":")[0] for d in spec_mismatch(spec, {})] == list(SPEC_KEYS)
    assert spec_mismatch(spec, ["3m"]) == ["env spec must be a map, got list"]
