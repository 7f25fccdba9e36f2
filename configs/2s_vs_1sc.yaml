# COMA on 2s_vs_1sc.
env:
  map: 2s_vs_1sc
t_max: 1000000
