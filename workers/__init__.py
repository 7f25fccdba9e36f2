"""The rollout worker daemon, ``coma-worker`` (installed as ``coma_dist.workers``): plays battles with the
learner's latest policy and sends the episodes back.

The daemon only: the rollout and wire code it runs is the library's, under ``coma_dist/``, which never
imports this package.
"""
