"""Task functions for tests/test_pool.py; module-level so spawned workers can import them."""

from __future__ import annotations

import ctypes
import os
import signal
import time

# Per-process cache of built "environments", as the objectives keep theirs.
_BUILT: dict[str, object] = {}


def square(x: float) -> float:
    """x squared."""
    return x * x


def sleep_then_return(seconds: float) -> float:
    """Sleep ``seconds``, then return them."""
    time.sleep(seconds)
    return seconds


def sleep_and_clock(seconds: float) -> tuple[float, float]:
    """Sleep ``seconds``; return the system-wide monotonic clock at the start and at the end."""
    began = time.monotonic()
    time.sleep(seconds)
    return began, time.monotonic()


def raise_value_error(message: str) -> None:
    """Raise ValueError(message)."""
    raise ValueError(message)


def kill_self(_: object) -> None:
    """SIGKILL the worker process running this task."""
    os.kill(os.getpid(), signal.SIGKILL)


def segfault(_: object) -> None:
    """Crash the worker process with a real segmentation fault."""
    ctypes.string_at(0)


def exit_process(code: int) -> None:
    """Leave the worker process at once, without cleanup."""
    os._exit(code)


def cached_env(key: str) -> tuple[int, int]:
    """(pid, environments built so far in this process): ``key`` is built on first use only."""
    if key not in _BUILT:
        _BUILT[key] = object()
    return os.getpid(), len(_BUILT)


def pid_of_worker(_: object) -> int:
    """The worker's process id."""
    return os.getpid()


def return_unpicklable(_: object) -> object:
    """A value that cannot be pickled back to the pool."""
    return lambda: None


def call(fn, arg):
    """``fn(arg)``: lets one batch mix task functions."""
    return fn(arg)


def environment_variable(name: str) -> str | None:
    """The worker's value of the environment variable ``name``."""
    return os.environ.get(name)
