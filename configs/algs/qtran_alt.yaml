# QTRAN-alt (Son et al. 2019): QTRAN-base (qtran_base.yaml) with the paper's L_nopt-min, the counterfactual
# condition min over each agent's own actions of [sum_b Q_b - Q_jt + V_jt] = 0 with the other agents' actions kept,
# evaluated for all of an agent's actions in one pass of Q_jt (coma_dist/algo/qtran_learner.py). pymarl has no
# qtran_alt (its learner raises "Not implemented"), so the defaults are its qtran.yaml's, as for qtran_base. Where
# they differ from qmix.yaml: only the value.qtran_* block; exploration, replay, targets, double Q, TD(0) and
# RMSprop 5e-4 are the same as QMIX's.
algo: qtran_alt
actor:
  action_selector: epsilon_greedy
exploration:
  epsilon_start: 1.0
  epsilon_finish: 0.05
  epsilon_anneal_time: 50000
  epsilon_anneal_unit: steps
learner:
  batch_episodes: 8  # new episodes per train call (value.updates_per_batch gradient steps each)
  timeout_bootstrap: true  # as pymarl's QTRAN (and QMIX): only a true terminal cuts the target
value:
  updates_per_batch: 8  # one gradient step per new episode, as pymarl's episode runner (measured: docs/training.md)
  qtran_embed: 64  # width of Q_jt's and V_jt's MLPs (pymarl's qtran.yaml mixing_embed_dim; QMIX's mixer uses 32)
  qtran_opt_loss: 1.0  # weight of L_opt (pymarl's opt_loss)
  qtran_nopt_min_loss: 0.1  # weight of L_nopt-min (pymarl's nopt_min_loss)
eval:
  sampled: false  # at epsilon 0 an epsilon-greedy agent is greedy: the sampled test would repeat the greedy one
