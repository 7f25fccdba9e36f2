"""Environments: the batched MultiAgentEnv protocol (``protocol.py``), the built-in envs and the adapters.

Importing this package loads only the protocol (numpy): the simulator imports it for
the ``EnvInfo`` / ``StepResult`` types. The registry of env names and ``make_env``
live one layer up, in ``factory.py``, with the config.
"""

from __future__ import annotations

from coma_dist.envs.protocol import EnvInfo, MultiAgentEnv, StepResult

__all__ = ["EnvInfo", "MultiAgentEnv", "StepResult"]
