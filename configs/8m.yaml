# COMA on 8m.
env:
  map: 8m
t_max: 1000000
