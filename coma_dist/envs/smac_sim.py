"""The ``smac_sim`` env: our batched SMAC-style simulator behind the MultiAgentEnv protocol."""

from __future__ import annotations

from coma_dist.sim.engine import BatchedSim


def make_smac_sim(map_name: str, n_envs: int = 1, seed: int = 0, **args) -> BatchedSim:
    """``BatchedSim(map_name, n_envs, seed, **options)``; make_env passes the config's map as map_name.

    For training, the state leaves out the last actions unless ``state_last_action`` is
    given: every critic appends u_{t-1} itself (pymarl's COMA config does the same).
    ``BatchedSim`` on its own keeps SMAC's default.
    """
    args.setdefault("state_last_action", False)
    return BatchedSim(map_name, n_envs=n_envs, seed=seed, **args)
