"""The HER recipe's TD3 update: torchrl_stl's GoalTD3 against TorchRL's TD3Loss, time per update.

Both train the same twin critics and actor (the push skill's sizes: 24 observation values, goal
blocks of 2, 2 actions, 256 x 256 ReLU networks, fused Adam) on the same random batches: a critic
step every update, an actor step and a soft update of the targets every second one. GoalTD3's
extra regression of the library's V is timed apart (TD3Loss has no counterpart).

    OMP_NUM_THREADS=1 python benchmarks/td3_update.py --json docs/results/speed/bench_td3_update.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from torchrl_stl.modules import SkillLibrary  # noqa: E402
from torchrl_stl.objectives.td3 import GoalTD3  # noqa: E402

SHARED, BLOCK, COLORS, A = 16, 2, 4, 2


def _batch(n: int, g: torch.Generator) -> dict:
    obs = torch.randn(n, SHARED + BLOCK * COLORS, generator=g)
    goal = torch.zeros(n, COLORS)
    goal[:, 0] = 1
    return {"obs": obs, "goal": goal, "action": torch.rand(n, A, generator=g) * 2 - 1,
            "next_obs": torch.randn(n, SHARED + BLOCK * COLORS, generator=g),
            "reward": (torch.rand(n, generator=g) < 0.1).float()}


def _timed(step, batches, warmup: int) -> list[float]:
    times = []
    for i, b in enumerate(batches):
        t0 = time.perf_counter()
        step(i, b)
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return times


def goal_td3(batches, warmup: int, *, value: bool) -> list[float]:
    torch.manual_seed(0)
    lib = SkillLibrary([f"c{i}" for i in range(COLORS)], SHARED + BLOCK * COLORS, action_dim=A, hidden=(256, 256),
                       activation="relu", goal_select=(SHARED, COLORS, BLOCK), obs_features=SHARED, goal_onehot=False)
    td3 = GoalTD3(lib, SHARED + BLOCK, A, gamma=0.95, lr=1e-3, hidden=(256, 256), activation="relu", action_l2=0.02,
                  polyak=0.05)
    g = torch.Generator().manual_seed(1)

    def step(i, b):
        if value:
            td3.update(b["obs"], b["goal"], b["action"], b["next_obs"], b["reward"], actor_turn=i % 2 == 1, generator=g)
            return
        td3._critic_step(b["obs"], b["goal"], b["action"], b["next_obs"], b["reward"], g)
        if i % 2 == 1:
            td3._actor_step(b["obs"], b["goal"], td3.pi(lib.actor_net, b["obs"], b["goal"]))

    return _timed(step, batches, warmup)


class _Actor(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.mlp = MLP(in_features=SHARED + BLOCK, out_features=A, num_cells=[256, 256], activation_class=torch.nn.ReLU)

    def forward(self, observation):
        return torch.tanh(self.mlp(observation))


def torchrl_td3(batches, warmup: int) -> list[float]:
    torch.manual_seed(0)
    actor = TensorDictModule(_Actor(), in_keys=["observation"], out_keys=["action"])
    qnet = MLP(in_features=SHARED + BLOCK + A, out_features=1, num_cells=[256, 256], activation_class=torch.nn.ReLU)
    qvalue = ValueOperator(qnet, in_keys=["observation", "action"])
    loss = TD3Loss(actor, qvalue, action_spec=Bounded(-1.0, 1.0, shape=(A,)), loss_function="l2")
    loss.make_value_estimator(gamma=0.95)
    target = SoftUpdate(loss, tau=0.05)
    opt_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=1e-3, fused=True)
    opt_q = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=1e-3, fused=True)

    def step(i, b):
        n = b["obs"].shape[0]
        obs = b["obs"][:, : SHARED + BLOCK]  # the goal block, as the library's input builder picks it
        td = TensorDict({"observation": obs, "action": b["action"],
                         "next": {"observation": b["next_obs"][:, : SHARED + BLOCK], "reward": b["reward"][:, None],
                                  "done": b["reward"][:, None] > 0, "terminated": b["reward"][:, None] > 0}}, [n])
        lq, _ = loss.value_loss(td)
        opt_q.zero_grad(set_to_none=True)
        lq.backward()
        opt_q.step()
        if i % 2 == 1:
            la, _ = loss.actor_loss(td)
            opt_actor.zero_grad(set_to_none=True)
            la.backward()
            opt_actor.step()
            target.step()

    return _timed(step, batches, warmup)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--warmup", type=int, default=30)
    p.add_argument("--json")
    args = p.parse_args()
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    batches = [_batch(args.batch, g) for _ in range(args.updates)]
    rows = {"GoalTD3 (TD3 part)": goal_td3(batches, args.warmup, value=False),
            "GoalTD3 (with V regression)": goal_td3(batches, args.warmup, value=True),
            "TorchRL TD3Loss + SoftUpdate": torchrl_td3(batches, args.warmup)}
    out = {"batch": args.batch, "updates": args.updates - args.warmup, "threads": 1,
           "ms_per_update": {k: 1e3 * statistics.median(v) for k, v in rows.items()}}
    print(f"{'update':<32} {'ms (median)':>12}   batch {args.batch}, {out['updates']} timed updates, 1 thread")
    for k, v in out["ms_per_update"].items():
        print(f"{k:<32} {v:12.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
