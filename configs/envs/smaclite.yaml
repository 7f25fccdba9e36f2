# Layered automatically when env.name is smaclite (after configs/algs/<algo>.yaml, before the experiment
# file). SMAClite steps its units in Python (a few ms per battle step on 3m), far above the ~0.1 ms round
# trip of a worker pipe, so its copies step in worker processes, one per core: 135 against 102 env steps/s
# on 3m with 32 battles on 2 cores (90 s each, inline, evaluations off).
env:
  args:
    vector: subprocess
