"""The streaming collector against a plain reference of its algorithm: bit-identical episodes and state.

The reference is the collector as first written (torch acting through ``act``, one fancy-index write per
field and battle set, masks over every battle); the collector's fast path must change nothing observable.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from coma_dist.config import ActorConfig, EnvConfig
from coma_dist.envs.factory import make_env
from coma_dist.nn.inputs import make_actor
from coma_dist.train.acting import act
from coma_dist.train.episodes import ROW_FIELDS, STEP_FIELDS, TAG_FIELDS, episode_buffers
from coma_dist.train.streaming import StreamingCollector


class Reference:
    """The streaming algorithm, written for clarity (``StreamingCollector.step``'s contract)."""

    def __init__(self, env, actor, cfg: ActorConfig, info: dict, generator: torch.Generator) -> None:
        self.env, self.actor, self.cfg, self.generator = env, actor, cfg, generator
        b, n, a = info["n_envs"], info["n_agents"], info["n_actions"]
        self.b, self.n = b, n
        self.buf = episode_buffers(info, b)
        self.t, self.ended = np.zeros(b, np.int64), np.zeros(b, bool)
        self.returns, self.won = np.zeros(b, np.float64), np.zeros(b, bool)
        self.hidden, self.last = actor.init_hidden(b * n), torch.zeros(b, n, a)
        self.finished: list[dict] = []
        self.policy_version = 0
        self.z, self.needs_z = torch.zeros(b, dtype=torch.int64), np.ones(b, bool)  # MAVEN's latent per battle
        env.reset()

    def draw_z(self, state: np.ndarray) -> torch.Tensor | None:
        """A z from p(z | s_0) for each battle whose episode starts now; the one-hot of every battle's z."""
        if not self.cfg.noise_dim:
            return None
        if self.needs_z.any():
            probs = self.actor.noise_probs(torch.from_numpy(state[self.needs_z]))
            self.z[torch.from_numpy(self.needs_z)] = torch.multinomial(probs, 1, generator=self.generator)[:, 0]
            self.needs_z[:] = False
        return torch.nn.functional.one_hot(self.z, self.cfg.noise_dim).float()

    @torch.inference_mode()
    def step(self, epsilon: float) -> int:
        env, buf, b, n = self.env, self.buf, self.b, self.n
        obs, avail = env.get_obs(), env.get_avail_actions()
        noise = self.draw_z(env.get_state())
        actions_t, chosen, self.hidden = act(
            self.actor,
            self.cfg,
            torch.from_numpy(obs),
            torch.from_numpy(avail),
            self.last,
            self.hidden,
            epsilon,
            self.generator,
            noise=noise,
        )
        actions, rows, envs = actions_t.numpy(), self.t, np.arange(b)
        buf["obs"][envs, rows], buf["avail"][envs, rows], buf["actions"][envs, rows] = obs, avail, actions
        buf["state"][envs, rows], buf["probs"][envs, rows] = env.get_state(), chosen.numpy()
        buf["version"][envs, rows], buf["epsilon"][envs, rows] = self.policy_version, epsilon
        done = self.ended
        for i in np.flatnonzero(done):
            length = int(self.t[i])
            episode = {k: buf[k][i, : length + 1].copy() for k in ROW_FIELDS + TAG_FIELDS}
            episode.update({k: buf[k][i, :length].copy() for k in STEP_FIELDS})
            episode.update({"length": length, "return": float(self.returns[i]), "won": bool(self.won[i])})
            episode["noise"] = int(self.z[i])
            self.finished.append(episode)
        result = env.step(actions)
        live = ~done
        for key in STEP_FIELDS:
            buf[key][envs[live], rows[live]] = getattr(result, key)[live]
        self.returns[live] += result.reward[live]
        self.won[live] |= result.battle_won[live]
        self.t[live] += 1
        ended_now = live & (result.terminated | result.truncated)
        self.last = torch.nn.functional.one_hot(actions_t, self.last.shape[-1]).float()
        if done.any():
            env.reset(env_mask=done)
            fresh = torch.from_numpy(done)
            self.hidden = self.hidden.reshape(b, n, -1).masked_fill(fresh[:, None, None], 0.0).reshape(b * n, -1)
            self.last = self.last.masked_fill(fresh[:, None, None], 0.0)
            self.t[done], self.returns[done], self.won[done] = 0, 0.0, False
            self.needs_z |= done
        self.ended = ended_now
        return int(live.sum())


def pair(n_envs: int, cfg: ActorConfig, trainable: bool) -> tuple[StreamingCollector, Reference]:
    made = []
    for _ in range(2):
        env = make_env(EnvConfig(map="3m", n_envs=n_envs), seed=n_envs)
        info = env.get_env_info()
        torch.manual_seed(n_envs)
        actor = make_actor(info, cfg)
        if not trainable:  # as a worker builds it; the inline trainer's actor keeps requires_grad
            actor.eval().requires_grad_(False)
        made.append((env, actor, info))
    (env, actor, info), (env_r, actor_r, info_r) = made
    collector = StreamingCollector(
        env, actor, cfg, info, torch.device("cpu"), torch.Generator().manual_seed(3), batch_episodes=1
    )
    return collector, Reference(env_r, actor_r, cfg, info_r, torch.Generator().manual_seed(3))


def same_episode(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k, v in a.items():
        if isinstance(v, np.ndarray):
            assert v.dtype == b[k].dtype and np.array_equal(v, b[k]), k
        else:
            assert type(v) is type(b[k]) and v == b[k], k


@pytest.mark.parametrize(
    ("n_envs", "cfg", "trainable"),
    [
        (8, ActorConfig(hidden_dim=16), False),
        (5, ActorConfig(hidden_dim=16), True),
        (3, ActorConfig(hidden_dim=8, obs_last_action=False), False),
        (4, ActorConfig(hidden_dim=8, obs_agent_id=False), False),
        (6, ActorConfig(hidden_dim=8, action_selector="epsilon_greedy", noise_dim=3), False),  # MAVEN's agent
        (3, ActorConfig(hidden_dim=8, noise_dim=2, noise_policy="uniform", obs_agent_id=False), True),
    ],
)
def test_episodes_and_state_are_those_of_the_reference(n_envs, cfg, trainable):
    collector, ref = pair(n_envs, cfg, trainable)
    for s in range(160):
        collector.policy_version = ref.policy_version = s // 23
        epsilon = [0.5, 0.0, 0.05, 1.0][(s // 20) % 4]
        assert collector.step(epsilon) == ref.step(epsilon)
    finished = collector.pop_finished()
    assert len(finished) == len(ref.finished) > n_envs
    for a, b in zip(finished, ref.finished, strict=True):
        same_episode(a, b)
    sd = collector.state_dict()
    for k, v in ref.buf.items():
        assert torch.equal(sd["buf"][k], torch.from_numpy(v)), k
    assert torch.equal(sd["hidden"], ref.hidden) and torch.equal(sd["last_onehot"], ref.last)
    assert torch.equal(sd["t"], torch.from_numpy(ref.t)) and torch.equal(sd["ended"], torch.from_numpy(ref.ended))
    assert torch.equal(sd["returns"], torch.from_numpy(ref.returns))
    assert torch.equal(collector.generator.get_state(), ref.generator.get_state())
    if cfg.noise_dim:  # every z was drawn: more than one value among the episodes, each constant over its episode
        assert len({e["noise"] for e in finished}) > 1 and torch.equal(sd["noise"], ref.z)
