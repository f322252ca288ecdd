"""Work over several processes or machines with Ray (the optional ``torchrl-stl[distributed]`` extra).

:func:`ray_session` starts a local Ray instance sized to the work (or joins a cluster at an
address) and stops what it started; :func:`map_ordered` runs a task over items on a pool of
actors that each build their state once (load the skills, the dynamics, a simulator), and yields
the results in the items' order as they come in. The recipes use it for sharded evaluation
(``evaluate --workers N``, ``collect --workers N``): every batch of episodes is seeded by its own
index, so the workers' results merge into the serial run's (exactly for ZoneEnv; a simulator that
keeps physics state across resets, such as ManiSkill's CPU backend, can differ in the last digits).
"""

from __future__ import annotations

import contextlib
from typing import Any, Callable, Iterator, Sequence

from .errors import UserError

__all__ = ["DistributedUnavailable", "require_ray", "ray_session", "map_ordered"]

EXTRA_HINT = "pip install 'torchrl-stl[distributed]' (or: make distributed)"


class DistributedUnavailable(UserError):
    """Ray is not installed (or cannot start): the message says which extra to install."""


def require_ray():
    """The ``ray`` module, or :class:`DistributedUnavailable` naming the extra."""
    try:
        import ray
    except ImportError:
        raise DistributedUnavailable(f"--workers > 1 needs Ray, which is not installed: {EXTRA_HINT}") from None
    return ray


@contextlib.contextmanager
def ray_session(workers: int, address: str | None = None) -> Iterator[Any]:
    """A Ray instance for ``workers`` actors: the running one, the cluster at ``address``, or a new
    local one with ``workers`` CPUs (stopped at the end). Yields the ``ray`` module."""
    ray = require_ray()
    started = False
    if not ray.is_initialized():
        kwargs = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
        # the workers import this package from the driver's environment
        env = {"env_vars": {"OMP_NUM_THREADS": "1", "MS_SKIP_ASSET_DOWNLOAD_PROMPT": "1"}}
        try:
            if address:
                ray.init(address=address, runtime_env=env, **kwargs)
            else:
                ray.init(num_cpus=max(1, int(workers)), runtime_env=env, **kwargs)
        except Exception as e:  # a bad address, no free port, ...: one line
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise DistributedUnavailable(f"Ray did not start ({'address ' + address if address else 'local'}): "
                                         f"{first}") from None
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def map_ordered(make_state: Callable[..., Any], task: Callable[[Any, Any], Any], items: Sequence[Any], *,
                workers: int, state_args: tuple = (), threads: int | None = None,
                on_result: Callable[[int, Any], None] | None = None) -> list:
    """``[task(state, item) for item in items]`` on ``workers`` Ray actors, each holding
    ``state = make_state(*state_args)`` built once; results in the order of ``items``.

    Args:
        make_state, task: module-level functions (Ray pickles them by reference).
        items: the work, one task call each, handed to whichever actor is free.
        workers: actors (at most ``len(items)``).
        state_args: arguments of ``make_state``.
        threads: torch intra-op threads in each actor (default: the driver's current count, so
            that floating-point results equal a serial run's).
        on_result: called as ``on_result(index, result)`` as each result comes in (progress).

    Must run inside :func:`ray_session`.
    """
    ray = require_ray()
    if not items:
        return []
    import torch

    threads = torch.get_num_threads() if threads is None else int(threads)

    @ray.remote(num_cpus=1)
    class _Actor:
        def __init__(self):
            torch.set_num_threads(threads)
            self.state = make_state(*state_args)

        def run(self, item):
            return task(self.state, item)

    actors = [_Actor.remote() for _ in range(max(1, min(int(workers), len(items))))]
    results: list = [None] * len(items)
    pending: dict = {}
    free = list(actors)
    queue = list(enumerate(items))
    while queue or pending:
        while queue and free:
            idx, item = queue.pop(0)
            actor = free.pop(0)
            pending[actor.run.remote(item)] = (idx, actor)
        done, _ = ray.wait(list(pending), num_returns=1)
        idx, actor = pending.pop(done[0])
        try:
            results[idx] = ray.get(done[0])
        except ray.exceptions.RayTaskError as e:  # re-raise the worker's own exception
            raise e.as_instanceof_cause() from None
        free.append(actor)
        if on_result is not None:
            on_result(idx, results[idx])
    for actor in actors:
        ray.kill(actor)
    return results
