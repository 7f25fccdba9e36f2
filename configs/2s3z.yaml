# COMA on 2s3z.
env:
  map: 2s3z
t_max: 1000000
