# COMA on 3m (3 marines vs 3 marines, SMAC episode limit 60).
env:
  map: 3m
t_max: 1000000
