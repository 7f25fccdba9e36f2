# Layered automatically when env.name is pettingzoo (see configs/envs/gymnasium.yaml and
# docs/training.md, "Defaults for third-party envs"): MPE-style rewards are small per-step
# distances, far from SMAC's scale, so rewards are standardised.
learner:
  standardise_rewards: true
# No soft target here: learner.target_tau=0.01 (the gymnasium layer's) was ahead on one
# simple_spread seed and behind on another (docs/training.md, "The soft target on simple_spread").
