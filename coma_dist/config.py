"""Typed, layered experiment configuration: the schema, the YAML layers and the value checks.

Layers, later ones winning, merged recursively:
``configs/default.yaml`` <- ``configs/algs/<algo>.yaml`` <- ``configs/envs/<env.name>.yaml`` (the env
family) <- ``configs/envs/<map>.yaml`` <- the experiment file <- command-line ``key=value`` overrides
(dotted keys for nested sections, e.g. ``learner.actor_lr=1e-4``; top-level shortcuts ``algo``,
``t_max``, ``seed``, ``run_dir``, ``map``, ``n_envs``, ``workers``).
The merged tree loads into frozen dataclasses; an unknown key or a wrong type is an
error naming the key and the closest valid one, and impossible values are rejected
before any work starts.

A leaf of the package (it imports only the standard library and yaml): checks that need
the env or map registries run one layer up, in ``coma_dist/loader.py``.
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

VALUE_ADVANTAGES = ("td_error", "lambda_return")  # learner.value_advantage: the advantage of the V-only critics
ACTOR_GRADIENTS = ("sampled", "expected")  # learner.actor_gradient
Q_ALGOS = ("coma", "de_coma", "iac_q", "central_qv")  # critics that give Q for every action of an agent
# value-based: epsilon-greedy agents, a mixer (QTRAN: its joint networks), an episode replay (algo/q_learner.py,
# algo/qtran_learner.py, algo/maven_learner.py)
VALUE_ALGOS = ("qmix", "vdn", "qtran_base", "qtran_alt", "maven")
ALGOS = ("coma", "iac_v", "iac_q", "central_v", "central_qv", "de_coma", *VALUE_ALGOS)
NOISE_POLICIES = ("learned", "uniform")  # actor.noise_policy: how MAVEN's z is drawn
BASE_ALGO = {"de_coma": "coma"}  # DE-COMA trains COMA's critic and actor; DE works on top


@dataclass(frozen=True)
class EnvConfig:
    name: str = "smac_sim"  # registered env name, or 'package.module:Class'
    map: str = "3m"  # map name for the simulator (ignored by envs that take no map)
    n_envs: int = 32  # battles stepped together (the streaming collector keeps them all running)
    args: dict = field(default_factory=dict)  # extra keyword arguments for the env constructor
    check: str = "first"  # output checks (coma_dist/envs/checks.py): 'first' episodes of user envs, 'always', 'off'
    latency_ms: float = 0.0  # > 0: every batched step also waits this long (a game process; coma_dist/envs/latency.py)
    latency_jitter_ms: float = 0.0  # ... plus a uniform random wait in [0, this)


@dataclass(frozen=True)
class ActorConfig:
    hidden_dim: int = 64  # GRU width (the COMA paper used 128)
    obs_last_action: bool = True  # append the agent's own previous action (one-hot)
    obs_agent_id: bool = True  # append a one-hot agent id
    # how the network's outputs become the behaviour policy: 'softmax' (a policy's logits, epsilon-floored) or
    # 'epsilon_greedy' (Q values: 1 - epsilon on the best available action, epsilon spread over the available)
    action_selector: str = "softmax"
    # MAVEN's latent z: > 0 conditions the agents' Q head on a one-hot z of this many values, drawn once per
    # episode by the noise policy (nn/noise_actor.py); 0: the plain agent
    noise_dim: int = 0
    noise_policy: str = "learned"  # how z is drawn: 'learned' (MAVEN's hierarchical policy over s_0) or 'uniform'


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
    batch_episodes: int = 16  # episodes per update (may be fewer than env.n_envs: battles stream)
    # > batch_episodes: a cluster learner trains on batches of batch_episodes / env.n_envs of the workers'
    # battles in flight, up to this many episodes, so the batch grows with the workers and the
    # policy lag stays the inline trainer's (learner/credit.py); <= batch_episodes: always batch_episodes. The
    # default local cluster steps env.n_envs battles in all, so it trains on batch_episodes as before
    max_batch_episodes: int = 256
    gamma: float = 0.99
    td_lambda: float = 0.8
    critic_train_mode: str = "batched"  # 'batched' (one step per batch) or 'sequential' (pymarl sweep)
    critic_updates: int = 4  # critic gradient steps per batch in 'batched' mode
    target_update_interval: int = 10  # hard target copy every K critic steps (used when target_tau == 0)
    target_tau: float = 0.0  # > 0: soft (Polyak) target update with this tau after each critic step
    optimizer: str = "rmsprop"  # 'rmsprop' or 'adam'
    actor_lr: float = 5e-4  # measured on 3m: 1e-3 learns faster on some seeds but collapsed on one
    critic_lr: float = 1e-3
    lr_anneal: bool = False  # anneal both learning rates linearly over t_max
    lr_final_fraction: float = 0.1  # ... down to this fraction of the base rate
    optim_alpha: float = 0.99  # RMSprop smoothing constant
    optim_eps: float = 1e-5
    grad_norm_clip: float = 10.0
    entropy_coef: float = 0.01  # entropy bonus on the actor (keeps the policy from collapsing early)
    standardise_rewards: bool = False  # running mean/std reward standardisation
    # bootstrap from Q at a time-out; False treats it as terminal, as SMAC practice does. Our default: False,
    # because bootstrapping lets a stalling policy keep a stale high Q (the state has no clock), see docs/training.md
    timeout_bootstrap: bool = False
    max_nonfinite_updates: int = 10  # consecutive skipped non-finite updates before training stops
    # policy lag of asynchronous workers: 'none' (on-policy update, as inline) or 'truncated_is' (IMPALA-style
    # per-agent min(rho_bar, pi/mu) on the actor's advantage); docs/training.md has the measurement behind the default
    off_policy_correction: str = "none"
    is_rho_bar: float = 1.0  # truncation of the importance ratio
    # advantage of the V-only critics (iac_v, central_v): 'td_error' r + gamma V(s') - V(s), the COMA paper's
    # ablations, or 'lambda_return' G^lambda - V (G from the target critic); docs/training.md
    value_advantage: str = "td_error"
    # actor gradient of the Q critics: 'sampled' (the paper: A(s, u_taken) grad log pi(u_taken)) or 'expected'
    # (sum over the agent's own actions of grad pi(u) A(s, (u^-a, u)), from the same one-pass Q row; lower
    # variance, no importance ratio; docs/training.md)
    actor_gradient: str = "sampled"


@dataclass(frozen=True)
class ValueConfig:
    """The value-based learners (qmix, vdn, qtran_base, qtran_alt): pymarl's defaults (its qmix.yaml, vdn.yaml,
    qtran.yaml); the qtran_* fields are QTRAN's alone."""

    buffer_size: int = 5000  # episodes in the replay buffer
    batch_size: int = 32  # episodes sampled for each gradient step
    updates_per_batch: int = 1  # gradient steps for every batch of new episodes (once the buffer holds batch_size)
    target_update_interval: int = 200  # episodes between hard copies of the agent network and mixer to their targets
    double_q: bool = True  # the online network picks the next action, the target network scores it
    td_lambda: float = 0.0  # 0: one-step TD targets (pymarl); > 0: TD(lambda) over the target network's values
    lr: float = 5e-4
    mixing_embed_dim: int = 32  # QMIX: width of the mixing network
    hypernet_layers: int = 2  # QMIX: 1 (linear) or 2 (one hidden layer) in the hypernetworks of the weights
    hypernet_embed: int = 64  # QMIX: hidden width of the two-layer hypernetworks
    qtran_embed: int = 64  # QTRAN: width of the MLPs of Q_jt and V_jt (pymarl's qtran.yaml mixing_embed_dim)
    qtran_opt_loss: float = 1.0  # QTRAN: weight of L_opt (pymarl's opt_loss)
    qtran_nopt_min_loss: float = 0.1  # QTRAN: weight of L_nopt (base) / L_nopt-min (alt) (pymarl's nopt_min_loss)
    # MAVEN (its authors' noisemix_smac.yaml and default.yaml): the variational discriminator q(z | softmax Q, s_t)
    maven_mi_loss: float = 1.0  # weight of the mutual-information term (the discriminator's cross-entropy)
    maven_discrim_size: int = 64  # width of the discriminator's hidden layers
    maven_discrim_layers: int = 3  # its hidden layers
    # ... and the hierarchical noise policy p(z | s_0), trained by REINFORCE on episode returns (their EZ_agent)
    maven_noise_lr: float = 5e-4  # its Adam learning rate
    maven_noise_entropy: float = 0.001  # weight of its entropy bonus
    maven_noise_buffer: int = 512  # (s_0, z, return) of the latest episodes it learns from
    maven_noise_batch: int = 64  # samples per step
    maven_noise_iters: int = 8  # steps per batch of new episodes


@dataclass(frozen=True)
class EvalConfig:
    interval: int = 10_000  # env steps between evaluations (0 disables)
    episodes: int = 32  # battles per evaluation
    final_episodes: int = 128  # battles for the final evaluation (a steadier final figure)
    greedy: bool = True  # also evaluate the greedy (argmax) policy
    sampled: bool = True  # also evaluate the sampled policy (epsilon 0)


@dataclass(frozen=True)
class LoggingConfig:
    progress_interval_s: float = 5.0  # seconds between progress lines
    checkpoint_interval: int = 100_000  # env steps between checkpoints (0: only at the end)
    keep_checkpoints: int = 3


@dataclass(frozen=True)
class DEConfig:
    """DE-COMA's differential evolution over the shared actor (defaults: the DE-COMA paper's Table 2;
    its minimum epsilon 0.05 is ``exploration.epsilon_finish`` in ``configs/algs/de_coma.yaml``)."""

    np: int = 10  # population size NP (DE/rand/1 needs >= 4)
    rounds: int = 5  # DE generations per invocation
    f: float = 0.7  # mutation factor F in (0, 2]
    cr: float = 0.7  # binomial crossover rate CR in [0, 1]
    crossover: str = "element"  # 'element' (classic) or 'tensor' (whole parameter blocks)
    # the schedule the paper leaves open (docs/de_coma.md says why these defaults)
    interval: int = 100_000  # training env steps between DE invocations (the first at this many steps)
    episodes: int = 8  # battles that score one member; every member of an invocation plays the same battles
    sigma: float = 0.02  # std of the Gaussian perturbations that seed the population around the actor
    keep_population: bool = True  # keep members between invocations (member 0 is always the current actor)
    reentry: str = "validated"  # 'validated': the best member replaces the actor only if it beats it on
    #                             validate_episodes fresh battles (no winner's curse); 'if_better': on the
    #                             selection battles; 'replace': it always does (docs/de_coma.md)
    validate_episodes: int = 32  # battles of the 'validated' re-entry, for the best member and for the actor
    greedy: bool = False  # fitness battles with argmax actions instead of the sampled policy COMA trains
    count_in_budget: bool = False  # True: fitness env steps count toward t_max (a budget equal to COMA's in total)
    # DE over the agent network of any algorithm (algo=qmix de.enabled=true: "DE-QMIX"); algo=de_coma is COMA with
    # DE always on, kept under its paper's name
    enabled: bool = False


@dataclass(frozen=True)
class ClusterConfig:
    """The distributed service: sockets, sizes and liveness (``coma-learner`` / ``coma-worker``)."""

    host: str = "127.0.0.1"  # learner bind address; workers connect with --learner HOST
    episode_port: int = 5555  # PULL (learner) <- PUSH (workers): episodes
    param_port: int = 5556  # PUB (learner) -> SUB (workers): (version, parameters)
    control_port: int = 5557  # ROUTER (learner) <-> DEALER (workers): hello, heartbeats, tasks
    metrics_port: int = 9100  # learner /metrics, /healthz, /readyz (0: off)
    metrics_host: str = "127.0.0.1"  # ... and their listen address (unauthenticated: loopback or a private network)
    worker_metrics_port: int = 9101  # first worker /metrics port of a local cluster (0: off)
    workers: int = 0  # local cluster size; 0: sized to the cores
    worker_envs: int = 0  # battles per worker; 0: env.n_envs (a local cluster splits env.n_envs over its workers)
    learner_threads: int = 0  # learner torch threads; 0: from the cores and the local processes
    worker_threads: int = 1  # torch threads per worker
    max_policy_lag: int = 8  # episodes whose oldest row is older than this many versions are dropped
    intake_episodes: int = 24  # floor of the learner's episode budget (queued + granted); learner/credit.py
    worker_window_episodes: int = 0  # episodes each worker adds to that budget; 0: two messages' worth
    credit_timeout_s: float = 30.0  # credit a worker holds this long without sending is revoked
    episodes_per_message: int = 4  # a worker sends when this many episodes finished (or after send_interval_s)
    send_interval_s: float = 0.05  # ... or when the oldest finished episode waited this long
    send_hwm: int = 1  # worker PUSH high-water mark (messages): the backpressure
    heartbeat_interval_s: float = 1.0
    liveness: int = 5  # missed heartbeat intervals before a peer is declared dead
    eval_task_timeout_s: float = 120.0  # an evaluation task not answered in this time is re-sent
    max_message_bytes: int = 64 * 1024 * 1024  # ZMQ_MAXMSGSIZE on every receiving socket
    curve: bool = False  # CURVE encryption + client-key allow-list on every socket
    keys_dir: str = ""  # folder made by `coma keys` (server.key, server.key_secret, allowed/)
    server_key_file: str = ""  # the server secret certificate, if not keys_dir/server.key_secret (a secret's file)
    allowed_keys: str = ""  # allow-list: a folder of *.key, or one file of public-key lines; default keys_dir/allowed
    insecure: bool = False  # let the learner bind a non-loopback host without CURVE (anyone reaching it can join)
    health_timeout_s: float = 120.0  # /healthz fails once a daemon's main loop has not turned for this long
    expected_workers: int = 0  # workers the operator runs (a gauge for the fewer-workers alert); 0: no expectation
    restart_workers: int = 3  # local cluster: restarts allowed per worker before giving up


@dataclass(frozen=True)
class Config:
    algo: str = "coma"  # one of ALGOS
    t_max: int = 1_000_000  # env-step budget
    seed: int = 0
    run_dir: str = ""  # default: runs/<map>_<algo>_s<seed>
    device: str = "auto"  # 'auto' (cuda when present), 'cpu' or 'cuda'
    torch_threads: int = 0  # inline trainer's intra-op threads; 0: OMP_NUM_THREADS when set, else every core
    env: EnvConfig = field(default_factory=EnvConfig)
    actor: ActorConfig = field(default_factory=ActorConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    de: DEConfig = field(default_factory=DEConfig)
    value: ValueConfig = field(default_factory=ValueConfig)


# ---------------------------------------------------------------- loading


def _config_dir() -> Path:
    """$COMA_CONFIG_DIR, else the checkout's configs/ (editable install), else the copy shipped in the
    package (a plain install: setup.py copies configs/*.yaml into coma_dist/configs)."""
    import os

    if os.environ.get("COMA_CONFIG_DIR"):
        return Path(os.environ["COMA_CONFIG_DIR"])
    here = Path(__file__).resolve().parent
    beside = here.parent / "configs"
    return beside if (beside / "default.yaml").is_file() else here / "configs"


CONFIG_DIR = _config_dir()
SHORTCUTS = {"map": "env.map", "n_envs": "env.n_envs", "workers": "cluster.workers"}


class ConfigError(ValueError):
    """A configuration problem, reported before any work starts."""


def load_yaml(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return data


def deep_merge(base: dict, over: dict) -> dict:
    """Recursive merge: mappings combine, everything else in ``over`` replaces."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key != "args":
            out[key] = deep_merge(out[key], value)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def parse_override(text: str) -> tuple[list[str], object]:
    """``a.b=value`` -> (['a', 'b'], value) with the value parsed as YAML."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise ConfigError(f"override {text!r} must look like key=value")
    key = SHORTCUTS.get(key, key)
    try:
        value = yaml.safe_load(raw) if raw != "" else ""
    except yaml.YAMLError:
        value = raw
    if isinstance(value, dict | list) and not raw.lstrip().startswith(("{", "[")):
        value = raw  # a mapping or list on a command line is written in braces; '::' (IPv6's any) is an address
    return key.split("."), value


def split_overrides(args: list[str]) -> tuple[list[str], list[str]]:
    """Split leftover command-line words into ``key=value`` overrides and everything else."""
    overrides = [a for a in args if "=" in a and not a.startswith("-")]
    return overrides, [a for a in args if a not in overrides]


RESUME_MODES = ("always", "auto")  # --resume: continue (a checkpoint must be there); --resume auto: if one is


def resume_argv(argv: list[str]) -> list[str]:
    """``--resume`` takes ``auto`` only when it follows at once; a config path after a bare ``--resume`` stays one."""
    return [
        "--resume=always" if arg == "--resume" and (i + 1 >= len(argv) or argv[i + 1] not in RESUME_MODES) else arg
        for i, arg in enumerate(argv)
    ]


def overrides_to_dict(overrides: list[str]) -> dict:
    tree: dict = {}
    for text in overrides:
        path, value = parse_override(text)
        node = tree
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {text!r}: {part!r} is not a section")
        node[path[-1]] = value
    return tree


def _check_type(where: str, value: object, hint: object) -> object:
    """Coerce ints to floats where a float is expected; reject other mismatches."""
    origin = typing.get_origin(hint)
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint is float and isinstance(value, str):  # YAML 1.1 reads 1e-4 (no dot) as a string
        try:
            return float(value)
        except ValueError:
            pass
    if hint in (int, str, bool, float):
        if isinstance(value, hint) and not (hint is int and isinstance(value, bool)):
            return value
        raise ConfigError(f"{where}: expected {hint.__name__}, got {type(value).__name__} {value!r}")
    if hint is dict or origin is dict:
        if isinstance(value, dict):
            return value
        raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
    return value  # unions (``str | None``) and anything else pass as given


def build_dataclass(cls: type, data: dict, where: str = ""):
    """Instantiate dataclass ``cls`` from a mapping, rejecting unknown keys and wrong types."""
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        path = f"{where}{key}"
        if key not in known:
            near = difflib.get_close_matches(key, list(known), n=1, cutoff=0.5)
            hint = f"; did you mean '{where}{near[0]}'?" if near else ""
            raise ConfigError(f"unknown config key {path!r}{hint} (valid in this section: {', '.join(known)})")
        hint_t = hints[key]
        if dataclasses.is_dataclass(hint_t):
            if not isinstance(value, dict):
                raise ConfigError(f"{path}: expected a section (mapping), got {type(value).__name__}")
            kwargs[key] = build_dataclass(hint_t, value, f"{path}.")
        else:
            kwargs[key] = _check_type(path, value, hint_t)
    return cls(**kwargs)


def changed_fields(section: object) -> list[str]:
    """The fields of a config section that differ from the section's defaults (what a user set)."""
    default = type(section)()
    return [f.name for f in dataclasses.fields(section) if getattr(section, f.name) != getattr(default, f.name)]


def de_active(cfg: Config) -> bool:
    """Whether differential evolution runs over the agent network: DE-COMA, or any algorithm with de.enabled."""
    return cfg.algo == "de_coma" or cfg.de.enabled


def algo_label(cfg: Config) -> str:
    """The algorithm as runs and reports name it: ``de_<algo>`` for DE over another algorithm (de_qmix)."""
    return f"de_{cfg.algo}" if cfg.de.enabled and cfg.algo != "de_coma" else cfg.algo


def check_de_options(cfg: Config) -> list[str]:
    """de.* options only where DE runs: elsewhere a changed one would silently do nothing."""
    if de_active(cfg):
        return []
    changed = changed_fields(cfg.de)
    return [
        f"de.{name} is an option of differential evolution (algo=de_coma, or de.enabled=true with any algorithm)"
        f"; {cfg.algo} runs without it"
        for name in changed
    ]


def check_maven(cfg: Config) -> list[tuple[bool, str]]:
    """MAVEN's latent: a z of at least one value for maven, none elsewhere (no other learner reads it)."""
    a, v = cfg.actor, cfg.value
    if cfg.algo != "maven":
        return [(a.noise_dim == 0, f"actor.noise_dim is MAVEN's latent (algo=maven); {cfg.algo} has none")]
    return [
        (a.noise_dim >= 1, f"actor.noise_dim must be >= 1 for maven, got {a.noise_dim}"),
        (
            a.noise_policy in NOISE_POLICIES,
            f"actor.noise_policy must be one of {NOISE_POLICIES}, got {a.noise_policy!r}",
        ),
        (v.maven_mi_loss >= 0, f"value.maven_mi_loss must be >= 0, got {v.maven_mi_loss}"),
        (
            v.maven_discrim_size > 0 and v.maven_discrim_layers > 0,
            "value.maven_discrim_size and value.maven_discrim_layers must be > 0",
        ),
        (
            v.maven_noise_lr > 0 and v.maven_noise_entropy >= 0,
            "value.maven_noise_lr must be > 0 and value.maven_noise_entropy >= 0",
        ),
        (
            v.maven_noise_buffer >= v.maven_noise_batch > 0 and v.maven_noise_iters > 0,
            "value.maven_noise_buffer >= value.maven_noise_batch > 0 and value.maven_noise_iters > 0 are needed",
        ),
    ]


def check_value_learning(cfg: Config) -> list[str]:
    """The value section only with a value-based algorithm, and its numbers possible; the selector that fits."""
    v, value_based = cfg.value, cfg.algo in VALUE_ALGOS
    if not value_based:
        changed = changed_fields(v)
        problems = [
            f"value.{name} is an option of the value-based algorithms ({', '.join(VALUE_ALGOS)}), not of {cfg.algo}"
            for name in changed
        ]
        if cfg.actor.action_selector != "softmax":
            problems.append(f"actor.action_selector must be softmax for {cfg.algo} (an actor-critic's policy)")
        return problems + [msg for ok, msg in check_maven(cfg) if not ok]
    foreign = [n for n in changed_fields(v) if n.startswith("qtran_") and not cfg.algo.startswith("qtran")]
    foreign_maven = [n for n in changed_fields(v) if n.startswith("maven_") and cfg.algo != "maven"]
    checks = [
        *((False, f"value.{n} is an option of qtran_base and qtran_alt, not of {cfg.algo}") for n in foreign),
        *((False, f"value.{n} is an option of maven, not of {cfg.algo}") for n in foreign_maven),
        *check_maven(cfg),
        (v.batch_size > 0, f"value.batch_size must be > 0, got {v.batch_size}"),
        (
            v.buffer_size >= v.batch_size,
            f"value.buffer_size ({v.buffer_size}) cannot hold one batch of value.batch_size ({v.batch_size}) episodes",
        ),
        (v.updates_per_batch > 0, f"value.updates_per_batch must be > 0, got {v.updates_per_batch}"),
        (v.target_update_interval > 0, f"value.target_update_interval must be > 0, got {v.target_update_interval}"),
        (0.0 <= v.td_lambda <= 1.0, f"value.td_lambda must be in [0, 1], got {v.td_lambda}"),
        (v.lr > 0, f"value.lr must be > 0, got {v.lr}"),
        (
            v.mixing_embed_dim > 0 and v.hypernet_embed > 0,
            "value.mixing_embed_dim and value.hypernet_embed must be > 0",
        ),
        (v.hypernet_layers in (1, 2), f"value.hypernet_layers must be 1 or 2, got {v.hypernet_layers}"),
        (v.qtran_embed > 0, f"value.qtran_embed must be > 0, got {v.qtran_embed}"),
        (
            v.qtran_opt_loss >= 0 and v.qtran_nopt_min_loss >= 0,
            "value.qtran_opt_loss and value.qtran_nopt_min_loss must be >= 0",
        ),
        (
            cfg.actor.action_selector == "epsilon_greedy",
            f"actor.action_selector must be epsilon_greedy for {cfg.algo} (its agents output Q values)",
        ),
    ]
    return [msg for ok, msg in checks if not ok]


def validate(cfg: Config) -> Config:
    """Reject impossible values before any work starts."""
    problems = []
    if cfg.algo not in ALGOS:
        near = difflib.get_close_matches(cfg.algo, ALGOS, n=1)
        problems.append(
            f"algo {cfg.algo!r} is not one of {', '.join(ALGOS)}" + (f" (did you mean {near[0]!r}?)" if near else "")
        )
    lr = cfg.learner
    checks = [
        (0.0 <= lr.td_lambda <= 1.0, f"learner.td_lambda must be in [0, 1], got {lr.td_lambda}"),
        (0.0 <= lr.gamma <= 1.0, f"learner.gamma must be in [0, 1], got {lr.gamma}"),
        (lr.actor_lr > 0, f"learner.actor_lr must be > 0, got {lr.actor_lr}"),
        (lr.critic_lr > 0, f"learner.critic_lr must be > 0, got {lr.critic_lr}"),
        (lr.batch_episodes > 0, f"learner.batch_episodes must be > 0, got {lr.batch_episodes}"),
        (
            lr.max_batch_episodes >= 0,
            f"learner.max_batch_episodes must be >= 0 (at or below "
            f"learner.batch_episodes: a fixed batch), got {lr.max_batch_episodes}",
        ),
        (lr.critic_updates > 0, f"learner.critic_updates must be > 0, got {lr.critic_updates}"),
        (
            0.0 <= lr.lr_final_fraction <= 1.0,
            f"learner.lr_final_fraction must be in [0, 1], got {lr.lr_final_fraction}",
        ),
        (lr.target_update_interval > 0, "learner.target_update_interval must be > 0"),
        (0.0 <= lr.target_tau <= 1.0, f"learner.target_tau must be in [0, 1], got {lr.target_tau}"),
        (lr.grad_norm_clip > 0, f"learner.grad_norm_clip must be > 0, got {lr.grad_norm_clip}"),
        (lr.entropy_coef >= 0, f"learner.entropy_coef must be >= 0, got {lr.entropy_coef}"),
        (lr.optimizer in ("rmsprop", "adam"), f"learner.optimizer must be rmsprop or adam, got {lr.optimizer!r}"),
        (
            lr.critic_train_mode in ("batched", "sequential"),
            f"learner.critic_train_mode must be batched or sequential, got {lr.critic_train_mode!r}",
        ),
        (lr.max_nonfinite_updates > 0, "learner.max_nonfinite_updates must be > 0"),
        (
            lr.off_policy_correction in ("none", "truncated_is"),
            f"learner.off_policy_correction must be none or truncated_is, got {lr.off_policy_correction!r}",
        ),
        (lr.is_rho_bar > 0, f"learner.is_rho_bar must be > 0, got {lr.is_rho_bar}"),
        (
            lr.value_advantage in VALUE_ADVANTAGES,
            f"learner.value_advantage must be one of {', '.join(VALUE_ADVANTAGES)}, got {lr.value_advantage!r}",
        ),
        (
            lr.actor_gradient in ACTOR_GRADIENTS,
            f"learner.actor_gradient must be one of {', '.join(ACTOR_GRADIENTS)}, got {lr.actor_gradient!r}",
        ),
        (
            lr.actor_gradient == "sampled" or cfg.algo in Q_ALGOS,
            f"learner.actor_gradient=expected needs a critic with Q for every action ({', '.join(Q_ALGOS)}); "
            f"{cfg.algo} has only V",
        ),
        (
            lr.actor_gradient == "sampled" or lr.off_policy_correction == "none",
            "learner.actor_gradient=expected sums over all actions and takes no importance ratio; "
            "use learner.off_policy_correction=none",
        ),
        (cfg.env.n_envs > 0, f"env.n_envs must be > 0, got {cfg.env.n_envs}"),
        (cfg.t_max > 0, f"t_max must be > 0, got {cfg.t_max}"),
        (cfg.actor.hidden_dim > 0 and cfg.critic.hidden_dim > 0, "hidden_dim must be > 0"),
        (
            cfg.device in ("auto", "cpu", "cuda") or cfg.device.startswith("cuda:"),
            f"device must be auto, cpu or cuda[:N], got {cfg.device!r}",
        ),
        (cfg.torch_threads >= 0, "torch_threads must be >= 0 (0: OMP_NUM_THREADS when set, else every core)"),
        (
            cfg.eval.interval >= 0 and cfg.eval.episodes > 0 and cfg.eval.final_episodes > 0,
            "eval.interval must be >= 0, eval.episodes and eval.final_episodes > 0",
        ),
        (
            cfg.eval.greedy or cfg.eval.sampled,
            "eval.greedy and eval.sampled are both false: the tests (and the final one) would play nothing; "
            "turn one on (eval.interval=0 turns off the periodic tests, not the final one)",
        ),
    ]
    ex = cfg.exploration
    checks += [
        (0.0 <= ex.epsilon_finish <= 1.0 and 0.0 <= ex.epsilon_start <= 1.0, "epsilon values must be in [0, 1]"),
        (ex.epsilon_anneal_time >= 0, "exploration.epsilon_anneal_time must be >= 0"),
        (
            ex.epsilon_anneal_unit in ("episodes", "steps"),
            f"exploration.epsilon_anneal_unit must be episodes or steps, got {ex.epsilon_anneal_unit!r}",
        ),
    ]
    problems += [msg for ok, msg in checks if not ok]
    problems += check_value_learning(cfg)
    problems += check_de_options(cfg)
    problems += check_cluster(cfg.cluster)
    problems += check_de(cfg.de)
    problems += check_env_values(cfg.env)
    if problems:
        raise ConfigError("invalid config:\n  " + "\n  ".join(problems))
    return cfg


def check_cluster(c: ClusterConfig) -> list[str]:
    ports = {
        "cluster.episode_port": c.episode_port,
        "cluster.param_port": c.param_port,
        "cluster.control_port": c.control_port,
    }
    checks = [(0 <= p < 65536, f"{k} must be in 0..65535 (0: any free port), got {p}") for k, p in ports.items()]
    fixed = [p for p in ports.values() if p]
    checks += [
        (len(set(fixed)) == len(fixed), f"cluster ports must differ, got {sorted(ports.values())}"),
        (0 <= c.metrics_port < 65536 and 0 <= c.worker_metrics_port < 65536, "metrics ports must be in 0..65535"),
        (c.workers >= 0 and c.worker_envs >= 0, "cluster.workers and cluster.worker_envs must be >= 0"),
        (c.learner_threads >= 0 and c.worker_threads > 0, "cluster thread counts must be >= 0 (learner), > 0 (worker)"),
        (c.max_policy_lag >= 0, f"cluster.max_policy_lag must be >= 0, got {c.max_policy_lag}"),
        (c.intake_episodes > 0, f"cluster.intake_episodes must be > 0, got {c.intake_episodes}"),
        (c.worker_window_episodes >= 0, f"cluster.worker_window_episodes must be >= 0, got {c.worker_window_episodes}"),
        (c.credit_timeout_s > 0, f"cluster.credit_timeout_s must be > 0, got {c.credit_timeout_s}"),
        (c.episodes_per_message > 0, f"cluster.episodes_per_message must be > 0, got {c.episodes_per_message}"),
        (c.send_interval_s >= 0 and c.send_hwm > 0, "cluster.send_interval_s must be >= 0, cluster.send_hwm > 0"),
        (c.heartbeat_interval_s > 0, f"cluster.heartbeat_interval_s must be > 0, got {c.heartbeat_interval_s}"),
        (c.liveness >= 2, f"cluster.liveness must be >= 2, got {c.liveness}"),
        (c.eval_task_timeout_s > 0, "cluster.eval_task_timeout_s must be > 0"),
        (c.max_message_bytes >= 1024, "cluster.max_message_bytes must be >= 1024"),
        (
            not c.curve or bool(c.keys_dir) or bool(c.server_key_file and c.allowed_keys),
            "cluster.curve=true needs cluster.keys_dir (make one with `coma keys DIR`), or both "
            "cluster.server_key_file and cluster.allowed_keys",
        ),
        (
            c.health_timeout_s > 0 and c.expected_workers >= 0,
            "cluster.health_timeout_s must be > 0 and cluster.expected_workers >= 0",
        ),
        (c.restart_workers >= 0, "cluster.restart_workers must be >= 0"),
    ]
    return [msg for ok, msg in checks if not ok]


REENTRY_RULES = ("validated", "if_better", "replace")


def check_de(d: DEConfig) -> list[str]:
    checks = [
        (d.np >= 4, f"de.np must be >= 4 (DE/rand/1 draws three members besides the target), got {d.np}"),
        (d.rounds >= 1, f"de.rounds must be >= 1, got {d.rounds}"),
        (0.0 < d.f <= 2.0, f"de.f must be in (0, 2], got {d.f}"),
        (0.0 <= d.cr <= 1.0, f"de.cr must be in [0, 1], got {d.cr}"),
        (d.crossover in ("element", "tensor"), f"de.crossover must be element or tensor, got {d.crossover!r}"),
        (d.interval >= 1, f"de.interval must be >= 1, got {d.interval}"),
        (1 <= d.episodes <= 1024, f"de.episodes must be in 1..1024, got {d.episodes}"),
        (d.sigma >= 0, f"de.sigma must be >= 0, got {d.sigma}"),
        (d.reentry in REENTRY_RULES, f"de.reentry must be one of {', '.join(REENTRY_RULES)}, got {d.reentry!r}"),
        (1 <= d.validate_episodes <= 1024, f"de.validate_episodes must be in 1..1024, got {d.validate_episodes}"),
    ]
    return [msg for ok, msg in checks if not ok]


ENV_CHECKS = ("first", "always", "off")


def check_env_values(env: EnvConfig) -> list[str]:
    """The env section's own values; whether the env exists is checked one layer up (``coma_dist/loader.py``)."""
    if env.check not in ENV_CHECKS:
        return [f"env.check must be one of {', '.join(ENV_CHECKS)}, got {env.check!r}"]
    if env.latency_ms < 0 or env.latency_jitter_ms < 0:
        return [f"env.latency_ms and env.latency_jitter_ms must be >= 0, got {env.latency_ms}, {env.latency_jitter_ms}"]
    return []


def layer_paths(algo: str, map_name: str, config_dir: Path = CONFIG_DIR, env_name: str = "") -> list[Path]:
    """The default, algorithm, env-family (``configs/envs/<env.name>.yaml``) and map layers that exist."""
    paths = [
        config_dir / "default.yaml",
        config_dir / "algs" / f"{algo}.yaml",
        config_dir / "envs" / f"{env_name}.yaml",
        config_dir / "envs" / f"{map_name}.yaml",
    ]
    return [p for p in paths if p.is_file()]


def experiment_path(path: str | Path, config_dir: Path = CONFIG_DIR) -> Path:
    """``path`` itself, else the bundled experiment of that name (``configs/3m.yaml`` works from anywhere)."""
    path = Path(path)
    if path.is_file() or path.is_absolute():
        return path
    parts = path.parts[1:] if path.parts and path.parts[0] == "configs" else path.parts
    bundled = config_dir.joinpath(*parts) if parts else path
    return bundled if bundled.is_file() else path


def resolve_config(
    path: str | Path | None = None, overrides: list[str] | None = None, config_dir: Path = CONFIG_DIR
) -> Config:
    """Resolve defaults <- algorithm <- env family <- map <- file <- overrides into a Config whose values are
    checked; ``coma_dist.loader.load_config`` also checks that the env exists (it needs the registries)."""
    user = load_yaml(experiment_path(path, config_dir)) if path else {}
    cli = overrides_to_dict(overrides or [])
    top = deep_merge(user, cli)
    algo = top.get("algo", Config.algo)
    env_top = top.get("env") if isinstance(top.get("env"), dict) else {}
    map_name, env_name = env_top.get("map", EnvConfig.map), env_top.get("name", EnvConfig.name)
    if not isinstance(algo, str) or not isinstance(map_name, str) or not isinstance(env_name, str):
        raise ConfigError("algo, env.name and env.map must be strings")
    merged: dict = {}
    for layer in layer_paths(algo, map_name, config_dir, "" if ":" in env_name else env_name):
        merged = deep_merge(merged, load_yaml(layer))
    merged = deep_merge(merged, top)
    return validate(build_dataclass(Config, merged))


def config_to_dict(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def save_config(cfg: Config, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(config_to_dict(cfg), sort_keys=False))
