"""Scripted skills for the maze: a waypoint controller over the cell graph (a stepping stone, and a
reference for the PPO skills).

``WaypointSkills`` meets the library's skills contract (``torchrl_stl.modules.Skills``): ``names``,
``k``, ``meta``, ``values(obs)`` and ``act(obs, goal, avoid)``. For every goal region and every set of
avoided regions it precomputes, by breadth-first search over the maze's free cells, the next cell
towards the goal (the avoided regions' cells are blocked unless the goal cannot be reached without
them); the action steers the ball to the centre of that cell at a capped speed. The value of a goal
is ``exp(-d / length)`` of ``d``, the path length to the goal's box (``maze.region_distance``; 0
inside: the value is 1 there).
"""

from __future__ import annotations

import itertools
import math

import torch

import maze

__all__ = ["WaypointSkills"]


class WaypointSkills(torch.nn.Module):
    """Goal-reaching (and region-avoiding) skills for :mod:`maze`, one per region.

    Args:
        speed: cruise speed (m/s; PointMaze caps it at 5).
        gain: velocity-tracking gain (action per m/s of velocity error).
        length: the value's length scale (m): ``V = exp(-path length / length)``. Short enough that a
            ball parked in one region sees every other region's value under the avoid threshold
            0.2 (the nearest pair, ``nw``'s entry cell and ``hub``, is 0.71 m apart: V = 0.17).
    """

    avoid_conditioned = True  # act() honours avoid sets (where the goal can be reached without them)

    def __init__(self, speed: float = 3.5, gain: float = 2.0, length: float = 0.4):
        super().__init__()
        self.names = maze.NAMES
        self.meta = {"env_name": maze.contract.name}
        self.speed, self.gain, self.length = float(speed), float(gain), float(length)
        R, C = len(maze.NAMES), maze.ROWS * maze.COLS
        goal_cells = [set(maze.cells_in(box)) for box in maze.REGIONS.values()]
        # table[g, avoid bits, cell] = (waypoint x, y, remaining path after it, 1 where the cell is in the goal)
        table = torch.zeros(R, 2 ** R, C, 4)
        for g, bits in itertools.product(range(R), range(2 ** R)):
            blocked = set().union(*[goal_cells[r] for r in range(R) if bits >> r & 1 and r != g]) - goal_cells[g]
            around = maze.bfs(goal_cells[g], frozenset(blocked), through=False)
            dist = maze.bfs(goal_cells[g], frozenset(blocked))  # where the avoid set cuts the goal off: through it
            for i, j in maze.FREE:
                c = i * maze.COLS + j
                if dist[(i, j)] == 0:
                    table[g, bits, c] = torch.tensor([*maze.cell_centre(i, j), 0.0, 1.0])
                    continue
                field = around if (i, j) in around else dist  # around the avoided cells where there is a way
                nxt = min(maze.neighbours(i, j), key=lambda n: (field.get(n, math.inf), n))
                table[g, bits, c] = torch.tensor([*maze.cell_centre(*nxt), float(dist[nxt]), 0.0])
        self.register_buffer("table", table)
        self.register_buffer("bit", 2 ** torch.arange(R))

    @property
    def k(self) -> int:
        return len(self.names)

    def _lookup(self, pos: torch.Tensor, goal_idx: torch.Tensor, bits: torch.Tensor) -> torch.Tensor:
        """``[*B, 4]`` the table row of each position's cell for its goal and avoid bits."""
        return self.table[goal_idx, bits, maze.cell_of(pos)]

    def values(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.exp(-maze.region_distance(obs[..., :2]) / self.length)

    def act(self, obs: torch.Tensor, goal: torch.Tensor, avoid: torch.Tensor | None = None) -> torch.Tensor:
        pos, vel = obs[..., :2], obs[..., 2:4]
        g = goal.argmax(-1)
        bits = torch.zeros_like(g) if avoid is None else ((avoid > 0.5).long() * self.bit).sum(-1)
        row = self._lookup(pos, g, bits)
        to = row[..., :2] - pos
        dist = to.norm(dim=-1, keepdim=True).clamp(min=1e-6)
        # cruise towards the waypoint; slow down on the last approach (the goal cell's centre)
        slow = torch.where(row[..., 3:4] > 0, (dist / 0.5).clamp(max=1.0), torch.ones_like(dist))
        v_des = to / dist * self.speed * slow * (dist / 0.3).clamp(max=1.0)
        return (self.gain * (v_des - vel)).clamp(-1.0, 1.0)
