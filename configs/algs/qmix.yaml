# QMIX (Rashid et al. 2018): epsilon-greedy GRU agents, a monotonic mixer over the state, an episode replay.
# Defaults as pymarl's qmix.yaml (and the DE-COMA paper's Table 2): epsilon 1.0 -> 0.05 over 50k env steps,
# 5,000 episodes of replay, batches of 32, a hard target copy every 200 episodes, double Q, TD(0), RMSprop 5e-4.
algo: qmix
actor:
  action_selector: epsilon_greedy
exploration:
  epsilon_start: 1.0
  epsilon_finish: 0.05
  epsilon_anneal_time: 50000
  epsilon_anneal_unit: steps
learner:
  batch_episodes: 8  # new episodes per train call (value.updates_per_batch gradient steps each)
  timeout_bootstrap: true  # pymarl's QMIX bootstraps at a time-out (only a true terminal cuts the target)
eval:
  sampled: false  # at epsilon 0 an epsilon-greedy agent is greedy: the sampled test would repeat the greedy one
value:
  updates_per_batch: 8  # one gradient step per new episode, as pymarl's episode runner (measured: docs/training.md)
