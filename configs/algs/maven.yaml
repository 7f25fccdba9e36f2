# MAVEN (Mahajan et al. 2019): QMIX whose agents read a latent z drawn once per episode by a hierarchical
# noise policy p(z | s_0), with a mutual-information term that makes each z a distinct mode of play.
# Defaults as QMIX here (pymarl's qmix.yaml, the DE-COMA paper's Table 2) and the MAVEN authors'
# noisemix_smac.yaml: noise_dim 2, mi_loss 1, a 3-layer discriminator of 64; the noise policy learned
# by REINFORCE (their EZ_agent's buffer 512, batches of 64, 8 steps, Adam 5e-4, entropy 0.001).
algo: maven
actor:
  action_selector: epsilon_greedy
  noise_dim: 2
  noise_policy: learned  # 'uniform': z drawn uniformly (the authors' SMAC runs)
exploration:
  epsilon_start: 1.0
  epsilon_finish: 0.05
  epsilon_anneal_time: 50000
  epsilon_anneal_unit: steps
learner:
  batch_episodes: 8  # new episodes per train call (value.updates_per_batch gradient steps each)
  timeout_bootstrap: true  # as QMIX: only a true terminal cuts the target
eval:
  sampled: false  # at epsilon 0 an epsilon-greedy agent is greedy: the sampled test would repeat the greedy one
value:
  updates_per_batch: 8  # one gradient step per new episode, as QMIX here
  # The MI term's weight: MARL-Algorithms' lambda_mi (the code whose argument names the DE-COMA paper's Table 2
  # uses; noise_dim 16 there), not the authors' 1. At 1 the discriminator is perfect within 10k steps and the
  # agents' Q values stay where that put them: 8m never won a battle in 200k steps (0.00), 3m 0.59. At 0.001:
  # 8m 0.5+ from 85k, 3m 0.72 (docs/results/table3/maven_mi.md). value.maven_mi_loss=1 gives the authors' run.
  maven_mi_loss: 0.001
