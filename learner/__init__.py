"""The learner daemon, ``coma-learner`` (installed as ``coma_dist.learner``): the service loop, its control
plane, the episode credit and intake, the worker roster and the evaluation / fitness task board.

The daemon only: the training code it runs (the learner update, the DE coordinator, the run lifecycle)
is the library's, under ``coma_dist/``, which never imports this package.
"""
