"""Steps per second of the ways to batch the maze in TorchRL, and whether each resets a subset.

    OMP_NUM_THREADS=1 taskset -c 0 python examples/pointmaze/bench.py [--batch 16,64] [--backends vector,serial]
        [--frame_skip 4]

``vector``: ``GymWrapper`` over one ``gymnasium.vector.SyncVectorEnv`` (autoreset disabled);
``serial``: ``SerialEnv`` of ``GymEnv``; ``async``: ``GymEnv(num_envs=N)`` (one process per env);
``gymnasium``: the same SyncVectorEnv stepped without TorchRL (the floor). Random actions.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402

import maze  # noqa: E402


def partial_reset(backend: str) -> str:
    """Steps 4 envs, resets envs 0 and 2 by a ``"_reset"`` mask: what happened to each."""
    env = maze.make_maze_env(4, seed=0, backend=backend)
    try:
        td = env.reset()
        for _ in range(20):
            td["action"] = torch.full((4, 2), 0.5)
            td = env.step(td)["next"]
        before = td["observation"].clone()
        td["_reset"] = torch.tensor([[True], [False], [True], [False]])
        after = env.reset(td)["observation"]
    except Exception as e:  # noqa: BLE001 - reported, not raised
        return f"error: {type(e).__name__}: {str(e).splitlines()[0]}"
    finally:
        env.close()
    moved = (after != before).any(-1).tolist()
    still = (after[:, 2:] == 0).all(-1).tolist()
    ok = moved == [True, False, True, False] and still[0] and still[2]
    return "ok (envs 0, 2 reset, 1, 3 untouched)" if ok else f"wrong: changed {moved}"


def gymnasium_rate(batch: int, steps: int) -> float:
    import gymnasium as gym

    vec = gym.make_vec(maze.MAZE_ID, num_envs=batch, vectorization_mode="sync",
                       vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.DISABLED},
                       **maze.GYM_KWARGS, maze_map=maze.start_map("corridors"))
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(steps):
        vec.step(rng.uniform(-1, 1, (batch, 2)).astype(np.float32))
    rate = batch * steps / (time.perf_counter() - t)
    vec.close()
    return rate


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", default="16,64")
    p.add_argument("--backends", default="gymnasium,vector,serial")
    p.add_argument("--env_steps", type=int, default=20_000, help="env steps per measurement (batch x steps)")
    p.add_argument("--frame_skip", type=int, default=1, help="MuJoCo steps per env step (TorchRL backends)")
    args = p.parse_args()
    torch.set_num_threads(1)
    out = {}
    for backend in args.backends.split(","):
        row = {} if backend == "gymnasium" else {"partial_reset": partial_reset(backend)}
        for n in map(int, args.batch.split(",")):
            steps = max(20, args.env_steps // n)
            if backend == "gymnasium":
                rate = gymnasium_rate(n, steps)
            else:  # in MuJoCo steps (10 ms each), whatever the frame skip
                k = args.frame_skip
                rate = k * maze.steps_per_second(n, backend, max(1, steps // k), frame_skip=k)
            row[f"N={n}"] = round(rate)
        out[backend] = row
        print(backend, row, flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
