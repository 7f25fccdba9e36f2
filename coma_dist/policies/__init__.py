"""Policies that play the simulator outside training: scripted baselines (``scripted.py``, the ``POLICIES``
registry and ``make_policy``) and agents trained elsewhere, replayed from their files (``rnn_agent.py``).

They sit above ``coma_dist.sim``: they read a simulator's state and masks, and the simulator never imports them
(``coma sim play|bench|render`` reach them through ``make_policy``)."""
