"""One line of context for a failing third-party or user env: which env, class, method and arguments.

A misspelt keyword or a missing map file inside a third-party constructor otherwise surfaces as
that library's bare message (or a traceback), with no word of which env or argument it came from.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any


class EnvError(ValueError):
    """A user or third-party env failed while it was built or first called; the message has the context."""


def where(target: Any, method: str) -> str:
    """``module.Class.method`` of a class or an instance, ``module.function`` of a function."""
    owner = target if isinstance(target, type) or inspect.isroutine(target) else type(target)
    name = f"{owner.__module__}.{owner.__qualname__}"
    return f"{name}.{method}" if method else name


def _arguments(args: tuple, kwargs: dict) -> str:
    text = ", ".join([*(repr(a) for a in args), *(f"{k}={v!r}" for k, v in kwargs.items())])
    return text if len(text) <= 300 else text[:297] + "..."


def failure(call: str, exc: BaseException) -> EnvError:
    """The one-line error for ``call`` (env, class, method and arguments) having raised ``exc``."""
    message = " ".join(str(exc).split()) or "(no message)"
    return EnvError(f"{call} failed: {type(exc).__name__}: {message}")


def env_call(env_name: str, target: Any, method: str, fn: Callable, *args, **kwargs):
    """``fn(*args, **kwargs)``; any exception becomes one :class:`EnvError` line naming env, class, method,
    the arguments and the original message (the original stays chained as ``__cause__``)."""
    try:
        return fn(*args, **kwargs)
    except EnvError:
        raise
    except Exception as exc:
        raise failure(f"env {env_name}: {where(target, method)}({_arguments(args, kwargs)})", exc) from exc
