# Defaults for every run. Layers merged over this, later winning:
#   configs/algs/<algo>.yaml <- configs/envs/<env.name>.yaml (the env family) <- configs/envs/<map>.yaml
#   <- the experiment file <- key=value overrides (coma_dist/config.py)
algo: coma              # coma | iac_v | iac_q | central_v | central_qv | de_coma
t_max: 1000000          # env-step budget (agent-steps counted once per battle step)
seed: 0
run_dir: ""             # default runs/<map>_<algo>_s<seed>
device: auto            # auto (cuda when present) | cpu | cuda
torch_threads: 0        # inline trainer's intra-op threads; 0: OMP_NUM_THREADS when set, else every core

env:
  name: smac_sim        # registered env, or package.module:Class implementing coma_dist/envs/protocol.py
  map: 3m               # `coma sim maps` lists them
  n_envs: 32            # battles stepped together; the collector keeps them all running
  args: {}              # env options, e.g. simulator flags (coma_dist/sim/options.py); smac_sim leaves
                        # last actions out of the state by default because the critics add u_{t-1}
  latency_ms: 0.0       # > 0: each batched step also waits this long, as a game process would (scale-out benches)
  latency_jitter_ms: 0.0  # ... plus a uniform random wait in [0, this)

actor:
  hidden_dim: 64        # GRU width (COMA paper: 128)
  obs_last_action: true # actor input: own previous action one-hot
  obs_agent_id: true    # actor input: agent id one-hot

critic:
  hidden_dim: 128       # MLP 128-128
  obs_individual_obs: true
  obs_last_action: true

exploration:
  epsilon_start: 0.5    # bounded softmax floor, annealed linearly (COMA paper: 0.5 -> 0.02 over 750 episodes)
  epsilon_finish: 0.02
  epsilon_anneal_time: 750
  epsilon_anneal_unit: episodes   # episodes | steps

learner:
  batch_episodes: 16    # episodes per update; may be fewer than env.n_envs (battles stream episodes)
  max_batch_episodes: 256  # cluster: batches of batch_episodes per env.n_envs of the workers' battles,
                           # up to this many episodes (0: always batch_episodes); learner/credit.py
  gamma: 0.99
  td_lambda: 0.8
  critic_train_mode: batched      # batched | sequential (pymarl's per-timestep sweep)
  critic_updates: 4               # critic gradient steps per batch (batched mode)
  target_update_interval: 10      # critic steps between hard target copies
  target_tau: 0.0                 # > 0: soft target update instead
  optimizer: rmsprop              # rmsprop | adam
  actor_lr: 0.0005                # 1e-3 learned faster on one 3m seed and collapsed on another
  critic_lr: 0.001
  lr_anneal: false                # anneal both learning rates linearly over t_max ...
  lr_final_fraction: 0.1          # ... down to this fraction
  optim_alpha: 0.99
  optim_eps: 0.00001
  grad_norm_clip: 10.0
  entropy_coef: 0.01
  standardise_rewards: false
  timeout_bootstrap: false        # true: bootstrap Q at time-outs (see docs/training.md)
  max_nonfinite_updates: 10
  off_policy_correction: none     # none | truncated_is (per-agent min(is_rho_bar, pi/mu) on the advantage)
  is_rho_bar: 1.0
  value_advantage: td_error       # iac_v / central_v: td_error (r + gamma V(s') - V(s), the paper) | lambda_return
  actor_gradient: sampled         # Q critics: sampled (the paper) | expected (sum_u grad pi(u) A(u); docs/training.md)

eval:
  interval: 10000       # env steps between evaluations
  episodes: 32
  final_episodes: 128   # the final evaluation uses more battles for a steadier figure
  greedy: true
  sampled: true

logging:
  progress_interval_s: 5.0
  checkpoint_interval: 100000
  keep_checkpoints: 3

cluster:                # the distributed service (coma-learner + coma-worker); docs/protocol.md
  host: 127.0.0.1       # learner bind address; workers connect with --learner HOST
  episode_port: 5555    # PULL <- PUSH: episodes
  param_port: 5556      # PUB -> SUB: (version, parameters)
  control_port: 5557    # ROUTER <-> DEALER: hello, heartbeats, evaluation tasks
  metrics_port: 9100    # learner /metrics (0: off)
  worker_metrics_port: 9101  # first worker /metrics port of a local cluster (0: off)
  workers: 0            # local cluster size (`workers=N`); 0: sized to the cores
  worker_envs: 0        # battles per worker; 0: env.n_envs (split over the workers of a local cluster)
  learner_threads: 0    # 0: from the cores and the number of local processes
  worker_threads: 1
  max_policy_lag: 8     # versions; older episodes are dropped and counted (docs/training.md)
  intake_episodes: 24   # floor of the learner's episode budget (queued + granted credit; learner/credit.py)
  worker_window_episodes: 0  # episodes each worker adds to the budget (0: 2 x episodes_per_message)
  credit_timeout_s: 30.0     # credit held this long without a send is revoked (the worker gets one message at a time)
  episodes_per_message: 4
  send_interval_s: 0.05
  send_hwm: 1           # worker PUSH high-water mark, in messages
  heartbeat_interval_s: 1.0
  liveness: 5           # missed intervals before a peer is dead
  eval_task_timeout_s: 120.0
  max_message_bytes: 67108864
  curve: false          # CURVE encryption + client-key allow-list on every socket
  keys_dir: ""          # made by `coma keys DIR`
  restart_workers: 3    # local cluster: restarts per worker before it is given up

de:                     # DE-COMA (algo=de_coma): differential evolution over the shared actor
  np: 10                # population size (>= 4)
  rounds: 5             # DE generations per invocation
  f: 0.7                # mutation factor, (0, 2]
  cr: 0.7               # crossover rate, [0, 1]
  crossover: element    # element | tensor (whole parameter blocks)
  interval: 100000      # training env steps between DE invocations
  episodes: 8           # battles scoring one member (the same battles for every member of an invocation)
  sigma: 0.02           # perturbation std seeding the population around the actor
  keep_population: true # keep members between invocations (member 0 is always the current actor)
  reentry: validated    # validated | if_better | replace: how the best member re-enters COMA
  validate_episodes: 32 # reentry=validated: fresh battles scoring the best member and the actor
  greedy: false         # fitness with argmax actions (true) or the sampled policy COMA trains (docs/de_coma.md)
  count_in_budget: false  # true: fitness env steps count toward t_max
