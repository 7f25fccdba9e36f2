"""Env output checked at the boundary, so a faulty env never ends in a torch traceback.

``make_env`` wraps user and third-party envs in :class:`CheckedEnv` (``env.check``):

* ``first`` (default): ``get_env_info()`` once at start-up, then every output of
  ``reset`` / ``step`` / ``get_obs`` / ``get_state`` / ``get_avail_actions`` until
  ``FIRST_EPISODES`` episodes per copy have finished; our verified built-ins
  (smac_sim, matrix_game) are not wrapped;
* ``always``: every env, built-ins included, on every call (debugging an env);
* ``off``: no wrapper.

Checked: dtypes, shapes against ``get_env_info()``, a reward of shape [B], bool
avail with at least one available action for every agent of every copy, finite
values, zero reward for copies that were already done. An error names the env
class, the method and field, what was expected and what came. Convertible outputs
(another float or int dtype where float32 is expected, 0/1 numbers where bool is
expected, lists) are converted, with one warning per field; the conversion then
stays on for the rest of the run, checked or not.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from coma_dist.envs.context import EnvError, failure
from coma_dist.envs.protocol import EnvInfo, StepResult

CHECK_MODES = ("first", "always", "off")
FIRST_EPISODES = 3  # per copy: checking stops once n_envs * FIRST_EPISODES episodes have finished
INFO_KEYS = ("n_agents", "n_actions", "obs_shape", "state_shape", "episode_limit", "n_envs")
BOOL_STEP_FIELDS = ("terminated", "truncated", "battle_won", "active")
INT_STEP_FIELDS = ("dead_allies", "dead_enemies")


class EnvCheckError(ValueError):
    """An env returned something the trainer cannot use."""


class EnvOutputWarning(UserWarning):
    """An env output was converted (e.g. float64 -> float32); the warning is given once per field."""


def _fmt(value: np.ndarray) -> str:
    return f"{value.dtype} [{', '.join(str(d) for d in value.shape)}]"


def _shape(shape: tuple[int, ...]) -> str:
    return f"[{', '.join(str(d) for d in shape)}]"


def check_env_info(env, cls: str) -> EnvInfo:
    """get_env_info() must be a mapping of the protocol's keys to positive ints (n_envs = env.n_envs)."""
    info = env.get_env_info()
    where = f"{cls}.get_env_info()"
    if not isinstance(info, dict):
        raise EnvCheckError(f"{where} returned {type(info).__name__}; expected a dict with keys {', '.join(INFO_KEYS)}")
    missing = [k for k in INFO_KEYS if k not in info]
    if missing:
        raise EnvCheckError(f"{where} lacks the keys {missing}; expected {', '.join(INFO_KEYS)} (got {sorted(info)})")
    out = {}
    for key in INFO_KEYS:
        value = info[key]
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise EnvCheckError(f"{where} returned {key}={value!r} ({type(value).__name__}); expected a positive int")
        out[key] = int(value)
    n_envs = getattr(env, "n_envs", None)
    if n_envs != out["n_envs"]:
        raise EnvCheckError(f"{where} returned n_envs={out['n_envs']}; expected {n_envs} (the env's n_envs attribute)")
    return EnvInfo(**out)


class CheckedEnv:
    """Wraps a MultiAgentEnv; other attributes (label, n_envs, close, state_dict...) pass through."""

    def __init__(self, env, mode: str = "first", name: str = "") -> None:
        if mode not in CHECK_MODES:
            raise ValueError(f"env.check must be one of {', '.join(CHECK_MODES)}, got {mode!r}")
        self.env, self.mode, self.name = env, mode, name or type(env).__name__
        self.cls = f"env {self.name}: {type(env).__name__}"  # how every message names the env
        self.info = self._call("get_env_info", lambda: check_env_info(env, self.cls))
        b, n, i = self.info["n_envs"], self.info["n_agents"], self.info
        self.expect = {  # method/field -> (dtype, shape, where the shape comes from)
            "get_obs": (np.float32, (b, n, i["obs_shape"]), "obs_shape from get_env_info"),
            "get_state": (np.float32, (b, i["state_shape"]), "state_shape from get_env_info"),
            "get_avail_actions": (np.bool_, (b, n, i["n_actions"]), "n_actions from get_env_info"),
            "reward": (np.float32, (b,), "n_envs from get_env_info"),
            **{f: (np.bool_, (b,), "n_envs from get_env_info") for f in BOOL_STEP_FIELDS},
            **{f: (np.int64, (b,), "n_envs from get_env_info") for f in INT_STEP_FIELDS},
        }
        self.converting: set[str] = set()
        self.checking = mode != "off"
        self.finished = 0

    def __getattr__(self, name: str):
        if name == "env":  # not yet set (e.g. while unpickling): do not recurse
            raise AttributeError(name)
        return getattr(self.env, name)

    # ------------------------------------------------------------ the protocol
    def get_env_info(self) -> EnvInfo:
        return EnvInfo(**self.info)

    def reset(self, env_mask: np.ndarray | None = None) -> None:
        self._call("reset", self.env.reset, env_mask)

    def get_obs(self) -> np.ndarray:
        return self._array("get_obs", "", self._call("get_obs", self.env.get_obs))

    def get_state(self) -> np.ndarray:
        return self._array("get_state", "", self._call("get_state", self.env.get_state))

    def get_avail_actions(self) -> np.ndarray:
        avail = self._array("get_avail_actions", "", self._call("get_avail_actions", self.env.get_avail_actions))
        if self.checking:
            none = ~avail.any(axis=-1)
            if none.any():
                copy, agent = (int(v) for v in np.argwhere(none)[0])
                raise EnvCheckError(
                    f"{self.cls}.get_avail_actions() gives agent {agent} of copy {copy} no available "
                    "action; expected at least one per agent (dead or done agents: the no-op)"
                )
        return avail

    def step(self, actions: np.ndarray) -> StepResult:
        result = self._call("step", self.env.step, actions)
        if not self.checking and not self.converting:
            return result
        if not all(hasattr(result, f.name) for f in dataclasses.fields(StepResult)):
            raise EnvCheckError(
                f"{self.cls}.step() returned {type(result).__name__}; expected a StepResult "
                "(coma_dist/envs/protocol.py)"
            )
        fields = {f.name: self._array("step", f.name, getattr(result, f.name)) for f in dataclasses.fields(StepResult)}
        if self.checking:
            stale = (~fields["active"]) & (fields["reward"] != 0)
            if stale.any():
                raise EnvCheckError(
                    f"{self.cls}.step() returned reward {fields['reward'][stale][0]} for copy "
                    f"{int(np.flatnonzero(stale)[0])}, which was already done; expected 0"
                )
            self.finished += int((fields["terminated"] | fields["truncated"]).sum())
            if self.mode == "first" and self.finished >= FIRST_EPISODES * self.info["n_envs"]:
                self.checking = False
        return StepResult(**fields)

    def _call(self, method: str, fn, *args):
        """``fn(*args)``; while checking, an exception from the env becomes one line with its context."""
        if method != "get_env_info" and not self.checking:
            return fn(*args)
        try:
            return fn(*args)
        except (EnvCheckError, EnvError):
            raise
        except Exception as exc:
            shown = ", ".join(f"ndarray {_shape(a.shape)}" if isinstance(a, np.ndarray) else repr(a) for a in args)
            raise failure(f"{self.cls}.{method}({shown})", exc) from exc

    # ------------------------------------------------------------ one array
    def _array(self, method: str, field: str, value) -> np.ndarray:
        key = field or method
        dtype, shape, source = self.expect[key]
        if not self.checking:
            return np.asarray(value, dtype) if key in self.converting else value
        where = f"{self.cls}.{method}() returned {field + ' ' if field else ''}"
        wanted = f"expected {np.dtype(dtype)} {_shape(shape)} ({source})"
        arr = value if isinstance(value, np.ndarray) else None
        if arr is None:
            try:
                arr = np.asarray(value)
            except (TypeError, ValueError):
                raise EnvCheckError(f"{where}{type(value).__name__}; {wanted}") from None
            if arr.dtype.kind not in "biuf":
                raise EnvCheckError(f"{where}{type(value).__name__} (not a numeric array); {wanted}")
        if arr.shape != shape:
            raise EnvCheckError(f"{where}{_fmt(arr)}; {wanted}")
        if arr.dtype != dtype or not isinstance(value, np.ndarray):
            arr = self._convert(where, wanted, key, arr, dtype, value)
        if dtype is np.float32 and not np.isfinite(arr).all():
            pos = tuple(int(v) for v in np.argwhere(~np.isfinite(arr))[0])
            raise EnvCheckError(
                f"{where}a non-finite value {arr[pos]} at {list(pos)}; expected finite {np.dtype(dtype)}"
            )
        return arr

    def _convert(self, where: str, wanted: str, key: str, arr: np.ndarray, dtype, value) -> np.ndarray:
        kind = arr.dtype.kind
        if dtype is np.bool_:
            ok = kind == "b" or (kind in "iuf" and np.isin(arr, (0, 1)).all())
        elif dtype is np.float32:
            ok = kind in "fiu"
        else:  # the integer counters
            ok = kind in "iu" or (kind == "f" and (arr == np.round(arr)).all())
        if not ok:
            detail = " with values other than 0/1" if dtype is np.bool_ and kind in "iuf" else ""
            raise EnvCheckError(f"{where}{_fmt(arr)}{detail}; {wanted}")
        if key not in self.converting:
            got = _fmt(arr) if isinstance(value, np.ndarray) else f"{type(value).__name__} {_shape(arr.shape)}"
            warnings.warn(
                f"{where}{got}; converting to {np.dtype(dtype)} (the env should return "
                f"{np.dtype(dtype)}; this warning is given once)",
                EnvOutputWarning,
                stacklevel=4,
            )
            self.converting.add(key)
        return arr.astype(dtype)
