"""What a worker is started with (``WorkerOptions``) and how it ends when the learner will not have it (``Refused``).

The leaf of the worker's modules: the session, the rollout and the composition all import it, and it imports
none of them, so the three can share the options and the refusal without an import circle.
"""

from __future__ import annotations

from dataclasses import dataclass

from coma_dist.config import Config


@dataclass
class WorkerOptions:
    learner: str = "127.0.0.1"
    episode_port: int = 5555
    param_port: int = 5556
    control_port: int = 5557
    envs: int = 0  # 0: the config's cluster.worker_envs, else env.n_envs
    seed: int | None = None  # None: the learner derives a distinct one at welcome (learner/control.py)
    name: str = ""
    device: str = "cpu"
    metrics_port: int = 0
    metrics_host: str = "127.0.0.1"
    keys_dir: str = ""
    client_name: str = ""  # which pair in keys_dir/clients (needed when there are several)
    client_key: str = ""  # the client secret certificate itself (a secret's file)
    server_key: str = ""  # the server public certificate itself
    config: Config | None = None  # --config: the worker's own config (its env spec is checked at hello)
    give_up_s: float = 0.0  # stop (exit 3) after this long without a learner; 0: keep trying
    quiet: bool = False


class Refused(Exception):
    """The learner refused this worker, or the worker cannot use what the learner sent."""
