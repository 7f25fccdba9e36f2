# Layered automatically when env.name is pettingzoo (see configs/envs/gymnasium.yaml and
# docs/training.md, "Defaults for third-party envs"): MPE-style rewards are small per-step
# distances, far from SMAC's scale, so rewards are standardised.
# No soft target here: learner.target_tau=0.01 (the gymnasium layer's) was ahead on one
# simple_spread seed and behind on another (docs/training.md, "The soft target on simple_spread").
# A time-out is a terminal here (EPyMARL's rule for these envs, and COMA's default already): QMIX
# bootstrapping at simple_spread's 25-step time-outs let Q_tot climb without bound (inline, 150k
# steps: 1.4 -> 14.7 and rising; through the cluster 900 by 340k while the greedy return fell from
# -61 to -98); cut, it stayed near 4 (docs/training.md, "QMIX's time-outs on simple_spread").
learner:
  standardise_rewards: true
  timeout_bootstrap: false
