"""Typed, layered experiment configuration.

Layers, later ones winning, merged recursively:
``configs/default.yaml`` <- ``configs/algs/<algo>.yaml`` <- ``configs/envs/<map>.yaml``
<- the experiment file <- command-line ``key=value`` overrides (dotted keys for
nested sections, e.g. ``learner.actor_lr=1e-4``; top-level shortcuts ``algo``,
``t_max``, ``seed``, ``run_dir``, ``map``).
The merged tree loads into frozen dataclasses; an unknown key or a wrong type is an
error naming the key and the closest valid one, and impossible values are rejected
before any work starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

ALGOS = ("coma", "iac_v", "iac_q", "central_v", "central_qv")


@dataclass(frozen=True)
class EnvConfig:
    name: str = "smac_sim"  # registered env name, or 'package.module:Class'
    map: str = "3m"  # map name for the simulator (ignored by envs that take no map)
    n_envs: int = 8  # battles stepped together; one batch of episodes per rollout
    args: dict = field(default_factory=dict)  # extra keyword arguments for the env constructor


@dataclass(frozen=True)
class ActorConfig:
    hidden_dim: int = 64  # GRU width (the COMA paper used 128)
    obs_last_action: bool = True  # append the agent's own previous action (one-hot)
    obs_agent_id: bool = True  # append a one-hot agent id


@dataclass(frozen=True)
class CriticConfig:
    hidden_dim: int = 128  # width of both hidden layers of the MLP critic
    obs_individual_obs: bool = True  # include o^a in the COMA critic input
    obs_last_action: bool = True  # include u_{t-1} of all agents in the COMA critic input


@dataclass(frozen=True)
class ExplorationConfig:
    epsilon_start: float = 0.5  # bounded-softmax floor at the start
    epsilon_finish: float = 0.02  # floor after annealing
    epsilon_anneal_time: int = 750  # length of the linear anneal, in epsilon_anneal_unit
    epsilon_anneal_unit: str = "episodes"  # 'episodes' or 'steps' (env steps)


@dataclass(frozen=True)
class LearnerConfig:
    batch_episodes: int = 8  # episodes per update (must equal env.n_envs for the inline trainer)
    gamma: float = 0.99
    td_lambda: float = 0.8
    critic_train_mode: str = "batched"  # 'batched' (one step per batch) or 'sequential' (pymarl sweep)
    critic_updates: int = 1  # critic gradient steps per batch in 'batched' mode
    target_update_interval: int = 200  # hard target copy every K critic steps (used when target_tau == 0)
    target_tau: float = 0.0  # > 0: soft (Polyak) target update with this tau after each critic step
    optimizer: str = "rmsprop"  # 'rmsprop' or 'adam'
    actor_lr: float = 5e-4
    critic_lr: float = 5e-4
    optim_alpha: float = 0.99  # RMSprop smoothing constant
    optim_eps: float = 1e-5
    grad_norm_clip: float = 10.0
    entropy_coef: float = 0.0  # optional entropy bonus on the actor
    standardise_rewards: bool = False  # running mean/std reward standardisation
    timeout_bootstrap: bool = True  # bootstrap from Q at a time-out (False: treat as terminal, as SMAC does)
    max_nonfinite_updates: int = 10  # consecutive skipped non-finite updates before training stops


@dataclass(frozen=True)
class EvalConfig:
    interval: int = 10_000  # env steps between evaluations (0 disables)
    episodes: int = 32  # battles per evaluation
    greedy: bool = True  # also evaluate the greedy (argmax) policy
    sampled: bool = True  # also evaluate the sampled policy (epsilon 0)


@dataclass(frozen=True)
class LoggingConfig:
    progress_interval_s: float = 5.0  # seconds between progress lines
    checkpoint_interval: int = 100_000  # env steps between checkpoints (0: only at the end)
    keep_checkpoints: int = 3


@dataclass(frozen=True)
class Config:
    algo: str = "coma"  # one of ALGOS
    t_max: int = 1_000_000  # env-step budget
    seed: int = 0
    run_dir: str = ""  # default: runs/<map>_<algo>_s<seed>
    device: str = "auto"  # 'auto' (cuda when present), 'cpu' or 'cuda'
    torch_threads: int = 1  # intra-op threads for the inline trainer
    env: EnvConfig = field(default_factory=EnvConfig)
    actor: ActorConfig = field(default_factory=ActorConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
