# QTRAN-base (Son et al. 2019): QMIX's epsilon-greedy GRU agents and episode replay; in place of the mixer a joint
# action-value network Q_jt(s, u) and a state value V_jt(s), trained with L_td + 1 L_opt + 0.1 L_nopt
# (coma_dist/algo/qtran_learner.py). Defaults as pymarl's qtran.yaml. Where they differ from qmix.yaml: only the
# value.qtran_* block (pymarl: mixing_embed_dim 64, qtran_arch qtran_paper, network_size small, opt_loss 1,
# nopt_min_loss 0.1); epsilon 1.0 -> 0.05 over 50k env steps, 5,000 episodes of replay, batches of 32, a hard target
# copy every 200 episodes, double Q, TD(0) and RMSprop 5e-4 are the same as QMIX's.
algo: qtran_base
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
  qtran_nopt_min_loss: 0.1  # weight of L_nopt (pymarl's nopt_min_loss)
eval:
  sampled: false  # at epsilon 0 an epsilon-greedy agent is greedy: the sampled test would repeat the greedy one
