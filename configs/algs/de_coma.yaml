# DE-COMA (Qu et al. 2024): COMA plus differential evolution over the shared actor (the de section).
algo: de_coma
exploration:
  epsilon_finish: 0.05  # the paper's min_epsilon for DE-COMA (COMA: 0.02)
