"""A tiny batched cooperative game where credit assignment decides who learns ("lucky hands").

**The game.** Each round every one of ``n_agents`` agents sees a private random cue
c^a in {0..n_actions-1} and picks an action; agent a is *right* when
u^a = perm(c^a) for a fixed permutation ``perm`` (drawn once from ``game_seed``).
The team also gets a *luck* term: a per-round sign sigma in {-1, +1}, drawn by the
environment, written into the global state and hidden from every agent. The shared
reward of a round is

    r = sum_a [u^a == perm(c^a)]  +  luck * sigma

The optimal decentralised policy is "answer perm(cue)" and the optimal expected return
is ``n_agents * n_rounds``: sigma is zero-mean and no agent can see or influence it,
so ``luck`` does not change the optimum (``optimal_return``). Observation of agent a:
its cue one-hot || the round one-hot; state: every cue one-hot || the round one-hot ||
sigma.

**Why credit assignment decides it.** Both COMA and an independent actor-critic
(IAC-V: r - V(tau^a)) follow *unbiased* estimates of the same policy gradient (neither
baseline depends on u^a), so they can differ only in variance. The variance of any
term that depends on agent a's own action lands in COMA's advantage too, so it cannot
separate them; what separates them is reward that the agent's own history cannot
explain but (s, u^{-a}) can: the other agents' right/wrong terms (variance
(N-1) p (1-p)) and the luck term (variance luck^2). IAC-V's advantage carries both
around an own signal of size 1 (per-sample SNR about 1 / luck). COMA's actor never
sees the reward itself, only the critic's differences across its own actions,
Q(s, u) - sum_u' pi(u') Q(s, (u^{-a}, u')); the luck and the others' terms are the
same for all of a's actions, so they cancel there up to the critic's per-action
fitting error.

**Measured** (table in tests/algo/test_credit_assignment.py): N=10, |U|=3, luck 30, 32
episodes per update: COMA at the optimum on seeds 0-4 by 150 updates, IAC-V at
0.31-0.36 of it then and 0.31-0.83 after 600; with luck 0 both solve it by 50.

Protocol: ``coma_dist/envs/protocol.py``. Battle i's k-th episode draws its cues and
signs from ``default_rng([seed + i, k])`` only.
"""

from __future__ import annotations

import numpy as np

from coma_dist.envs.protocol import EnvInfo, StepResult


class LuckyHandsGame:
    def __init__(
        self,
        n_envs: int = 8,
        seed: int = 0,
        n_agents: int = 10,
        n_actions: int = 3,
        n_rounds: int = 1,
        luck: float = 30.0,
        game_seed: int = 0,
    ) -> None:
        if n_agents < 1 or n_actions < 2 or n_rounds < 1 or luck < 0:
            raise ValueError("need n_agents >= 1, n_actions >= 2, n_rounds >= 1, luck >= 0")
        self.n_envs, self.seed = n_envs, seed
        self.n_agents, self.n_actions, self.n_rounds, self.luck = n_agents, n_actions, n_rounds, luck
        self.perm = np.random.default_rng(game_seed).permutation(n_actions)
        self.episode_index = np.full(n_envs, -1, dtype=np.int64)
        self.rngs = [np.random.default_rng([seed + i, 0]) for i in range(n_envs)]
        self.t = np.zeros(n_envs, dtype=np.int64)
        self.done = np.zeros(n_envs, dtype=bool)
        self.cues = np.zeros((n_envs, n_agents), dtype=np.int64)
        self.sign = np.ones(n_envs, dtype=np.float32)

    @property
    def optimal_return(self) -> float:
        """Expected return of the optimal policy (the luck term averages to zero)."""
        return float(self.n_agents * self.n_rounds)

    def get_env_info(self) -> EnvInfo:
        r1 = self.n_rounds + 1
        return EnvInfo(
            n_agents=self.n_agents,
            n_actions=self.n_actions,
            obs_shape=self.n_actions + r1,
            state_shape=self.n_agents * self.n_actions + r1 + 1,
            episode_limit=self.n_rounds,
            n_envs=self.n_envs,
        )

    def _draw(self, envs: np.ndarray) -> None:
        """New cues and a new luck sign for the next round of battles ``envs``."""
        for i in envs:
            self.cues[i] = self.rngs[i].integers(0, self.n_actions, self.n_agents)
            self.sign[i] = 1.0 if self.rngs[i].random() < 0.5 else -1.0

    def reset(self, env_mask: np.ndarray | None = None) -> None:
        mask = np.ones(self.n_envs, dtype=bool) if env_mask is None else np.asarray(env_mask, dtype=bool)
        self.t[mask] = 0
        self.done[mask] = False
        for i in np.flatnonzero(mask):  # battle i's k-th episode depends only on (seed + i, k)
            self.episode_index[i] += 1
            self.rngs[i] = np.random.default_rng([self.seed + int(i), int(self.episode_index[i])])
        self._draw(np.flatnonzero(mask))

    def right_actions(self) -> np.ndarray:
        """[B, N]: the action each agent should take for its current cue."""
        return self.perm[self.cues]

    def step(self, actions: np.ndarray) -> StepResult:
        actions = np.asarray(actions)
        if actions.shape != (self.n_envs, self.n_agents):
            raise ValueError(f"actions must be [{self.n_envs}, {self.n_agents}], got {actions.shape}")
        active = ~self.done
        right = actions == self.right_actions()
        team = right.sum(axis=1) + self.luck * self.sign
        reward = np.where(active, team, 0.0).astype(np.float32)
        self.t = self.t + active
        terminated = active & (self.t >= self.n_rounds)
        self.done = self.done | terminated
        self._draw(np.flatnonzero(active & ~terminated))
        zeros = np.zeros(self.n_envs, dtype=np.int64)
        return StepResult(
            reward=reward,
            terminated=terminated,
            truncated=np.zeros(self.n_envs, dtype=bool),
            battle_won=terminated & right.all(axis=1),
            dead_allies=zeros,
            dead_enemies=zeros.copy(),
            active=active,
        )

    def _round_onehot(self) -> np.ndarray:
        """[B, n_rounds + 1]: one-hot of the round index (the last slot marks the end)."""
        return np.eye(self.n_rounds + 1, dtype=np.float32)[np.minimum(self.t, self.n_rounds)]

    def get_obs(self) -> np.ndarray:
        cue = np.eye(self.n_actions, dtype=np.float32)[self.cues]  # [B, N, A]
        rounds = np.repeat(self._round_onehot()[:, None], self.n_agents, axis=1)
        return np.concatenate([cue, rounds], axis=-1)

    def get_state(self) -> np.ndarray:
        cue = np.eye(self.n_actions, dtype=np.float32)[self.cues].reshape(self.n_envs, -1)
        return np.concatenate([cue, self._round_onehot(), self.sign[:, None]], axis=-1)

    def get_avail_actions(self) -> np.ndarray:
        return np.ones((self.n_envs, self.n_agents, self.n_actions), dtype=bool)


MatrixGame = LuckyHandsGame  # the name the env registry points at
