"""A tiny batched cooperative game where multi-agent credit assignment decides the outcome.

**The game ("many hands").** Each round every one of ``n_agents`` agents sees a private
random cue c^a in {0..n_actions-1} and picks an action; agent a is "right" when
u^a = perm(c^a) for a fixed permutation ``perm`` (drawn once from ``game_seed``). The
whole team gets one shared reward per round,

    r = (1 / N) * sum_a ( [u^a == perm(c^a)]  +  [u^a != perm(c^a)] * xi^a ),   xi^a ~ N(0, wrong_noise^2)

so a wrong action is worth 0 on average but its outcome is noisy. The episode
terminates after ``n_rounds`` rounds (default 1: a one-step game); the optimal return
is ``n_rounds``. Observation of agent a: its cue one-hot || the round one-hot; state:
every cue || the round one-hot.

**Why credit assignment matters here.** The right mapping cue -> action is the same
for every agent, so the shared actor is easy to fit; what is hard is knowing who was
right. Agent a's own contribution to r is +-1/N, while the N-1 other agents'
exploration adds noise of order sqrt(N-1)/N * (p(1-p) + (1-p) wrong_noise^2)^(1/2)
to the same scalar. An independent learner (IAC-V) uses r - V(tau^a): unbiased but
drowned in the others' noise. COMA's centralised critic sees the state and u^{-a};
once it has learned the (additive) expected Q, the counterfactual advantage
Q(s, u) - sum_u' pi(u') Q(s, (u^{-a}, u')) removes every other agent's term and all
of the xi noise, leaving each agent only its own [right] - pi(right) signal.

**What was measured** (tests/algo/test_credit_assignment.py, N=10, |U|=3, noise 1,
32 episodes per update, 60 critic updates under a fixed policy): COMA's advantage
separates right from wrong agents with d' 1.6-2.9 (sign correct for 73-88% of agents),
IAC-V's with d' 0.4-0.7 (56-61%). A *learning race* does not show the same ordering at
small budgets: with a parameter-shared actor IAC-V pools B*N samples per update and
reached the optimum within 100-150 updates in every setting tried (N 10-20, |U| 2-5,
noise 0-3, 1-4 rounds), while COMA first has to learn its counterfactual Q and its actor
follows a biased advantage meanwhile (with an oracle Q, COMA's actor matches IAC-V).

Protocol: ``coma_dist/envs/protocol.py``. Battle i's k-th episode draws its cues and
noise from ``default_rng([seed + i, k])`` only.
"""

from __future__ import annotations

import numpy as np

from coma_dist.envs.protocol import EnvInfo, StepResult


class ManyHandsGame:
    def __init__(self, n_envs: int = 8, seed: int = 0, n_agents: int = 10, n_actions: int = 3,
                 n_rounds: int = 1, wrong_noise: float = 1.0, game_seed: int = 0) -> None:
        if n_agents < 1 or n_actions < 2 or n_rounds < 1 or wrong_noise < 0:
            raise ValueError("need n_agents >= 1, n_actions >= 2, n_rounds >= 1, wrong_noise >= 0")
        self.n_envs, self.seed = n_envs, seed
        self.n_agents, self.n_actions, self.n_rounds = n_agents, n_actions, n_rounds
        self.wrong_noise = wrong_noise
        self.perm = np.random.default_rng(game_seed).permutation(n_actions)
        self.episode_index = np.full(n_envs, -1, dtype=np.int64)
        self.rngs = [np.random.default_rng([seed + i, 0]) for i in range(n_envs)]
        self.t = np.zeros(n_envs, dtype=np.int64)
        self.done = np.zeros(n_envs, dtype=bool)
        self.cues = np.zeros((n_envs, n_agents), dtype=np.int64)

    @property
    def optimal_return(self) -> float:
        return float(self.n_rounds)

    def get_env_info(self) -> EnvInfo:
        r1 = self.n_rounds + 1
        return EnvInfo(n_agents=self.n_agents, n_actions=self.n_actions, obs_shape=self.n_actions + r1,
                       state_shape=self.n_agents * self.n_actions + r1, episode_limit=self.n_rounds,
                       n_envs=self.n_envs)

    def _draw_cues(self, envs: np.ndarray) -> None:
        for i in envs:
            self.cues[i] = self.rngs[i].integers(0, self.n_actions, self.n_agents)

    def reset(self, env_mask: np.ndarray | None = None) -> None:
        mask = np.ones(self.n_envs, dtype=bool) if env_mask is None else np.asarray(env_mask, dtype=bool)
        self.t[mask] = 0
        self.done[mask] = False
        for i in np.flatnonzero(mask):  # battle i's k-th episode depends only on (seed + i, k)
            self.episode_index[i] += 1
            self.rngs[i] = np.random.default_rng([self.seed + int(i), int(self.episode_index[i])])
        self._draw_cues(np.flatnonzero(mask))

    def right_actions(self) -> np.ndarray:
        """[B, N]: the action each agent should take for its current cue."""
        return self.perm[self.cues]

    def step(self, actions: np.ndarray) -> StepResult:
        actions = np.asarray(actions)
        if actions.shape != (self.n_envs, self.n_agents):
            raise ValueError(f"actions must be [{self.n_envs}, {self.n_agents}], got {actions.shape}")
        active = ~self.done
        right = actions == self.right_actions()
        noise = np.stack([rng.normal(0.0, self.wrong_noise, self.n_agents) for rng in self.rngs])
        team = np.where(right, 1.0, noise).mean(axis=1)
        reward = np.where(active, team, 0.0).astype(np.float32)
        self.t = self.t + active
        terminated = active & (self.t >= self.n_rounds)
        self.done = self.done | terminated
        self._draw_cues(np.flatnonzero(active & ~terminated))
        zeros = np.zeros(self.n_envs, dtype=np.int64)
        return StepResult(reward=reward, terminated=terminated, truncated=np.zeros(self.n_envs, dtype=bool),
                          battle_won=terminated & right.all(axis=1), dead_allies=zeros,
                          dead_enemies=zeros.copy(), active=active)

    def _round_onehot(self) -> np.ndarray:
        """[B, n_rounds + 1]: one-hot of the round index (the last slot marks the end)."""
        return np.eye(self.n_rounds + 1, dtype=np.float32)[np.minimum(self.t, self.n_rounds)]

    def get_obs(self) -> np.ndarray:
        cue = np.eye(self.n_actions, dtype=np.float32)[self.cues]  # [B, N, A]
        rounds = np.repeat(self._round_onehot()[:, None], self.n_agents, axis=1)
        return np.concatenate([cue, rounds], axis=-1)

    def get_state(self) -> np.ndarray:
        cue = np.eye(self.n_actions, dtype=np.float32)[self.cues].reshape(self.n_envs, -1)
        return np.concatenate([cue, self._round_onehot()], axis=-1)

    def get_avail_actions(self) -> np.ndarray:
        return np.ones((self.n_envs, self.n_agents, self.n_actions), dtype=bool)


MatrixGame = ManyHandsGame  # the name the env registry may point at
