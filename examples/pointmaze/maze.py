"""gymnasium-robotics' PointMaze (Medium) as a torchrl_stl environment: a user's env, brought by contract.

Nothing here is private to torchrl_stl: the env is TorchRL's ``GymWrapper`` over a gymnasium vector env of
``PointMaze_Medium-v3`` (a force-actuated ball in a MuJoCo maze, 1 step = 10 ms, speed capped at 5 m/s),
a small transform adds the region keys, and :data:`contract` tells the library what it needs (the region
names, their per-step signal, a brake, a picture).

The maze is ``gymnasium_robotics.envs.maze.maps.MEDIUM_MAZE`` (1 m cells; cell ``(row i, col j)`` has its
centre at ``x = j - 3.5, y = 3.5 - i``, gymnasium-robotics' ``cell_rowcol_to_xy``); ``#`` wall,
``W`` nw, ``E`` ne, ``e`` se, ``w`` sw, ``H`` hub, ``r`` the corridor cells where episodes start::

      col  0 1 2 3 4 5 6 7
    row 0  # # # # # # # #    y =  3.5
        1  # W W # # E E #    y =  2.5
        2  # W W # r E E #    y =  1.5
        3  # # r H r # # #    y =  0.5
        4  # r r # r r r #    y = -0.5
        5  # w # r r # e #    y = -1.5
        6  # w w r # e e #    y = -2.5
        7  # # # # # # # #    y = -3.5
    x =   -3.5  ...  3.5

The regions are axis-aligned boxes ``(x0, x1, y0, y1)`` in metres (:data:`REGIONS`); a region holds while
the ball's centre is strictly inside its box. ``nw``, ``ne`` (2 x 2 m rooms) and ``se`` (the far end of
the south-east corridor) are dead ends; ``hub`` (one cell) is the door between the west and the east
halves, and the loop ``(3,2) -> (4,2) -> sw -> (6,3) -> (5,3) -> (4,4) -> (3,4)`` goes around it through
``sw``: "reach ne, never the hub" has a way (via sw), "never the hub nor sw" from the west has none.
"""

from __future__ import annotations

import ctypes
import math
import time
from collections import deque

import gymnasium as gym
import gymnasium_robotics
import torch
from gymnasium_robotics.envs.maze.maps import MEDIUM_MAZE, RESET
from tensordict import TensorDictBase
from torchrl.data import Categorical, Unbounded
from torchrl.envs import DoubleToFloat, ExcludeTransform, GymEnv, GymWrapper, SerialEnv, Transform, TransformedEnv

from torchrl_stl.envs import EnvContract

gym.register_envs(gymnasium_robotics)


def _return_freed_envs_to_the_os() -> None:
    """Each PointMaze env holds an 11.5 MB MuJoCo model (its skybox texture). glibc serves blocks that
    large from the heap once one has been freed (its dynamic mmap threshold), and keeps the freed
    heap: every batch of envs built for an evaluation then adds ~12 MB per env to the process for
    good (a training run with periodic evaluations grew past 10 GB). A fixed threshold (``mallopt``
    ``M_MMAP_THRESHOLD``) keeps them in ``mmap``, which ``free`` returns to the OS. Not glibc: nothing."""
    try:
        ctypes.CDLL(None).mallopt(-3, 4 << 20)  # M_MMAP_THRESHOLD = -3, 4 MiB
    except (OSError, AttributeError):
        pass


_return_freed_envs_to_the_os()

MAZE_ID = "PointMaze_Medium-v3"
MAZE_MAP = tuple(tuple(int(c) for c in row) for row in MEDIUM_MAZE)  # 1: wall, 0: free
SCALE = 1.0  # PointMaze's maze_size_scaling (metres per cell)
ROWS, COLS = len(MAZE_MAP), len(MAZE_MAP[0])
X_CENTRE, Y_CENTRE = COLS / 2 * SCALE, ROWS / 2 * SCALE  # the maze's x_map_center / y_map_center

REGIONS = {  # name: (x0, x1, y0, y1)
    "nw": (-3.0, -1.0, 1.0, 3.0),
    "ne": (1.0, 3.0, 1.0, 3.0),
    "se": (1.0, 3.0, -3.0, -1.0),
    "sw": (-3.0, -1.0, -3.0, -1.0),
    "hub": (-1.0, 0.0, 0.0, 1.0),
}
NAMES = tuple(REGIONS)
BOXES = torch.tensor(list(REGIONS.values()), dtype=torch.float32)  # [R, 4]

MAX_SPEED = 5.0  # PointEnv clips the ball's velocity to +-5 m/s per axis
DT = 0.01  # MuJoCo timestep, one env step (frame_skip 1)
BRAKE_GAIN = 3.0  # hold action -BRAKE_GAIN * velocity: about dead-beat (100 N per unit action on a 4.2 kg ball)


# ----- the maze's geometry ---------------------------------------------------------------------
def cell_centre(i: int, j: int) -> tuple[float, float]:
    """The xy centre of cell (row i, column j) (gymnasium_robotics' ``Maze.cell_rowcol_to_xy``)."""
    return (j + 0.5) * SCALE - X_CENTRE, Y_CENTRE - (i + 0.5) * SCALE


def cell_of(pos: torch.Tensor) -> torch.Tensor:
    """``[*B]`` long: the flat index ``i * COLS + j`` of the cell holding each xy position ``[*B, 2]``."""
    i = torch.floor((Y_CENTRE - pos[..., 1]) / SCALE).long().clamp(0, ROWS - 1)
    j = torch.floor((pos[..., 0] + X_CENTRE) / SCALE).long().clamp(0, COLS - 1)
    return i * COLS + j


FREE = [(i, j) for i in range(ROWS) for j in range(COLS) if MAZE_MAP[i][j] == 0]


def neighbours(i: int, j: int) -> list[tuple[int, int]]:
    """The free 4-neighbours of a cell."""
    return [(i + di, j + dj) for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1))
            if 0 <= i + di < ROWS and 0 <= j + dj < COLS and MAZE_MAP[i + di][j + dj] == 0]


def cells_in(box) -> list[tuple[int, int]]:
    """The free cells whose centre lies in a box ``(x0, x1, y0, y1)``."""
    x0, x1, y0, y1 = box
    return [(i, j) for i, j in FREE if x0 <= cell_centre(i, j)[0] <= x1 and y0 <= cell_centre(i, j)[1] <= y1]


def bfs(sources, blocked=frozenset(), *, through: bool = True) -> dict:
    """Cell-step distances to ``sources`` over the free cells, around the ``blocked`` ones: the cells
    that can reach a source without crossing a blocked cell get that path's length; with ``through``,
    the blocked cells (and those behind them) then get their shortest path through them."""
    dist = {c: 0 for c in sources}
    queue = deque(sources)
    while queue:
        c = queue.popleft()
        for n in neighbours(*c):
            if n not in dist and n not in blocked:
                dist[n] = dist[c] + 1
                queue.append(n)
    if not through:
        return dist
    queue = deque(sorted(dist, key=dist.get))  # then into (and past) the blocked cells
    while queue:
        c = queue.popleft()
        for n in neighbours(*c):
            if n not in dist:
                dist[n] = dist[c] + 1
                queue.append(n)
    return dist


def in_regions(pos: torch.Tensor) -> torch.Tensor:
    """``[*B, R]`` bool: which region boxes hold each xy position ``[*B, 2]`` (strictly inside)."""
    b = BOXES.to(pos.device)
    x, y = pos[..., None, 0], pos[..., None, 1]
    return (x > b[:, 0]) & (x < b[:, 1]) & (y > b[:, 2]) & (y < b[:, 3])


GRID = 0.1  # m: the resolution of the distance fields of region_distance


def _distance_fields() -> torch.Tensor:
    """``[R, ROWS / GRID, COLS / GRID]``: for each region, the length of a shortest path through the
    free cells (8-connected grid of ``GRID`` m, no corner cutting; Dijkstra) from each grid node to the
    region's nearest inside node; ``inf`` in the walls."""
    import heapq

    n_y, n_x = round(ROWS * SCALE / GRID), round(COLS * SCALE / GRID)
    xs = -X_CENTRE + GRID * (torch.arange(n_x) + 0.5)
    ys = Y_CENTRE - GRID * (torch.arange(n_y) + 0.5)  # row a of the grid: y = ys[a] (north first, as the map)
    free = [[MAZE_MAP[int(a * GRID / SCALE)][int(b * GRID / SCALE)] == 0 for b in range(n_x)] for a in range(n_y)]
    steps = [(da, db, math.hypot(da, db) * GRID) for da in (-1, 0, 1) for db in (-1, 0, 1) if da or db]
    fields = torch.full((len(NAMES), n_y, n_x), math.inf)
    for r, (x0, x1, y0, y1) in enumerate(REGIONS.values()):
        dist = {(a, b): 0.0 for a in range(n_y) for b in range(n_x)
                if free[a][b] and x0 < xs[b] < x1 and y0 < ys[a] < y1}
        heap = [(0.0, node) for node in dist]
        while heap:
            d, (a, b) = heapq.heappop(heap)
            if d > dist[(a, b)]:
                continue
            for da, db, w in steps:
                na, nb = a + da, b + db
                if not (0 <= na < n_y and 0 <= nb < n_x and free[na][nb] and free[a][nb] and free[na][b]):
                    continue
                if d + w < dist.get((na, nb), math.inf):
                    dist[(na, nb)] = d + w
                    heapq.heappush(heap, (d + w, (na, nb)))
        for (a, b), d in dist.items():
            fields[r, a, b] = d
    return fields


def _filled(fields: torch.Tensor) -> torch.Tensor:
    """The fields with every wall node given the mean of its free neighbours (repeatedly, outwards), so
    that bilinear interpolation next to a wall never reads an ``inf``."""
    f = fields.clone()
    while not torch.isfinite(f).all():
        ok = torch.isfinite(f)
        pad = torch.nn.functional.pad(torch.where(ok, f, torch.zeros_like(f)), (1, 1, 1, 1))
        cnt = torch.nn.functional.pad(ok.float(), (1, 1, 1, 1))
        s = sum(pad[:, 1 + da:pad.shape[1] - 1 + da, 1 + db:pad.shape[2] - 1 + db]
                for da in (-1, 0, 1) for db in (-1, 0, 1))
        n = sum(cnt[:, 1 + da:cnt.shape[1] - 1 + da, 1 + db:cnt.shape[2] - 1 + db]
                for da in (-1, 0, 1) for db in (-1, 0, 1))
        f = torch.where(ok | (n == 0), f, s / n.clamp(min=1))
    return f


FIELDS = _filled(_distance_fields())[None]  # [1, R, H, W], for grid_sample


def region_distance(pos: torch.Tensor) -> torch.Tensor:
    """``[*B, R]`` the length (m) of a shortest path through the maze from each xy position ``[*B, 2]``
    to each region's box, 0 inside (the distance fields of :func:`_distance_fields`, interpolated
    bilinearly; never less than the straight distance to the box)."""
    B = pos.shape[:-1]
    p = pos.reshape(-1, 2)
    # grid_sample's (x, y) in [-1, 1] over the whole map; the fields' rows run north to south
    g = torch.stack([p[:, 0] / X_CENTRE, -p[:, 1] / Y_CENTRE], -1).view(1, -1, 1, 2)
    via = torch.nn.functional.grid_sample(FIELDS.to(pos.device, pos.dtype), g, mode="bilinear",
                                          padding_mode="border", align_corners=False)[0, :, :, 0].T
    via = via - GRID / 2  # from the nearest inside node to the box's side
    b = BOXES.to(pos.device, pos.dtype)
    gap = ((b[:, [0, 2]] - p[:, None]).clamp(min=0) + (p[:, None] - b[:, [1, 3]]).clamp(min=0)).norm(dim=-1)
    return torch.where(gap > 0, torch.maximum(via, gap), torch.zeros_like(gap)).reshape(*B, len(NAMES))


def region_margin(pos: torch.Tensor) -> torch.Tensor:
    """``[*B, R]`` the signed distance (m) of each xy position to each region: inside, the distance to
    the box's nearest side (> 0); outside, minus :func:`region_distance` (the way through the maze)."""
    b = BOXES.to(pos.device)
    x, y = pos[..., None, 0], pos[..., None, 1]
    inner = torch.stack([x - b[:, 0], b[:, 1] - x, y - b[:, 2], b[:, 3] - y], -1).amin(-1)
    return torch.where(inner > 0, inner, -region_distance(pos))


# ----- the TorchRL env -------------------------------------------------------------------------
class RegionFlags(Transform):
    """Adds, from the env's ``"observation"`` (x, y, vx, vy), ``"position"`` (the ball's xy,
    ``[*B, 2]``), ``"in_region"`` (``[*B, R]`` bool: the region boxes holding it) and
    ``"region_margin"`` (``[*B, R]`` float, :func:`region_margin`: positive exactly where
    ``"in_region"`` holds) and ``"velocity"`` (``[*B, 2]``) to every tensordict; with ``scaled``
    the ``"observation"`` becomes ``[x, y] / POS_SCALE, [vx, vy] / MAX_SPEED`` (about unit range, for
    learned skills), and with ``observe_margins`` the margins (divided by :data:`MARGIN_SCALE`) are
    appended to it."""

    def __init__(self, observe_margins: bool = False, scaled: bool = False):
        super().__init__(in_keys=["observation"], out_keys=["position", "velocity", "in_region", "region_margin"])
        self.observe_margins, self.scaled = bool(observe_margins), bool(scaled)

    def _call(self, td: TensorDictBase) -> TensorDictBase:
        obs = td["observation"]
        pos, vel = obs[..., :2], obs[..., 2:4]
        margin = region_margin(pos)
        td.set("position", pos.clone())
        td.set("velocity", vel.clone())
        td.set("in_region", in_regions(pos))
        td.set("region_margin", margin)
        if self.scaled:
            obs = torch.cat([pos / POS_SCALE, vel / MAX_SPEED], -1)
        if self.observe_margins:
            obs = torch.cat([obs, margin / MARGIN_SCALE], -1)
        td.set("observation", obs)
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase | None:
        # a reset without a "_reset" mask resets every env: TorchRL's GymWrapper over a vector env with
        # autoreset disabled reads the missing mask as None and fails (torchrl 0.14, GymWrapper._replace_reset)
        if tensordict is not None and "_reset" not in tensordict.keys():
            return None
        return tensordict

    def transform_observation_spec(self, observation_spec):
        B = observation_spec.shape
        obs = observation_spec["observation"]
        R = len(NAMES)
        observation_spec["position"] = Unbounded((*B, 2), dtype=obs.dtype, device=obs.device)
        observation_spec["velocity"] = Unbounded((*B, 2), dtype=obs.dtype, device=obs.device)
        observation_spec["in_region"] = Categorical(2, (*B, R), dtype=torch.bool, device=obs.device)
        observation_spec["region_margin"] = Unbounded((*B, R), dtype=obs.dtype, device=obs.device)
        if self.observe_margins:
            observation_spec["observation"] = Unbounded((*B, obs.shape[-1] + R), dtype=obs.dtype, device=obs.device)
        return observation_spec


MARGIN_SCALE = 5.0  # m: the margins in an observation are divided by this (the maze's paths are <= ~9 m)
POS_SCALE = 3.0  # m: a scaled observation's x, y are divided by this (the free cells lie in [-3, 3]^2)


GYM_KWARGS = {"continuing_task": True, "reset_target": False, "max_episode_steps": 2 ** 31 - 1}


def start_map(starts: str) -> list:
    """PointMaze's ``maze_map`` with the start cells marked ``"r"`` (gymnasium-robotics draws a
    reset among those): ``"corridors"``, the free cells outside every region; ``"anywhere"``, every
    free cell (the map as it is)."""
    if starts == "anywhere":
        return [list(row) for row in MAZE_MAP]
    if starts != "corridors":
        raise ValueError(f"starts must be 'corridors' or 'anywhere', got {starts!r}")
    inside = set().union(*[cells_in(box) for box in REGIONS.values()])
    return [[RESET if MAZE_MAP[i][j] == 0 and (i, j) not in inside else MAZE_MAP[i][j] for j in range(COLS)]
            for i in range(ROWS)]


def _base_env(batch: int, backend: str, device, starts: str, frame_skip: int):
    """The batched GymEnv of the maze, without the example's transforms (see :func:`make_maze_env`)."""
    kwargs = {**GYM_KWARGS, "maze_map": start_map(starts)}
    if backend == "vector":
        vec = gym.make_vec(MAZE_ID, num_envs=batch, vectorization_mode="sync",
                           vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.DISABLED}, **kwargs)
        return GymWrapper(vec, device=device, frame_skip=frame_skip)
    if backend == "serial":
        return SerialEnv(batch, lambda: GymEnv(MAZE_ID, device=device, frame_skip=frame_skip, **kwargs))
    if backend == "async":
        return GymEnv(MAZE_ID, num_envs=batch, device=device, frame_skip=frame_skip, **kwargs)
    raise ValueError(f"backend must be 'vector', 'serial' or 'async', got {backend!r}")


def make_maze_env(batch: int, *, seed: int = 0, device="cpu", starts: str = "corridors", frame_skip: int = 1,
                  observe_margins: bool = False, scaled: bool = False, backend: str = "vector"):
    """The batched maze env: batch size ``[batch]``; keys ``"observation"`` (float32 x, y, vx, vy),
    ``"position"`` (x, y), ``"velocity"`` (vx, vy), ``"in_region"`` (``[batch, 5]`` bool, :data:`NAMES`' order) and
    ``"region_margin"`` (``[batch, 5]``, metres, :func:`region_margin`); action: the ball's force in
    ``[-1, 1]^2``. No goal, no time limit (a continuing task: the maze's own target is never
    reached-and-moved, and an episode ends only when reset). Starts are uniform over the ``starts``
    cells (:func:`start_map`; by default the corridors, so that no formula is decided at its first
    step) plus PointMaze's +-0.25 m noise, seeded by ``seed`` (``set_seed`` re-seeds).

    Args:
        frame_skip: each env step repeats its action this many MuJoCo steps of 10 ms (TorchRL's
            ``frame_skip``): fewer decisions per crossing (``tau`` counts env steps).
        observe_margins: append the region margins (divided by :data:`MARGIN_SCALE`) to
            ``"observation"`` (4 + 5 features): a hint of the way through the maze for learned skills.
        scaled: the observation's x, y divided by :data:`POS_SCALE` and vx, vy by :data:`MAX_SPEED`
            (about unit range: what learned skills read best).
        backend: ``"vector"`` (TorchRL's ``GymWrapper`` over one synchronous gymnasium vector env with
            autoreset disabled: partial resets by the ``"_reset"`` mask go to gymnasium's
            ``reset_mask``; the fastest), ``"serial"`` (``SerialEnv`` of ``GymEnv``) or ``"async"``
            (``GymEnv(num_envs=batch)``: one process per env; a ``"_reset"`` of envs that are not done
            raises).
    """
    env = TransformedEnv(_base_env(batch, backend, device, starts, int(frame_skip)),
                         ExcludeTransform("achieved_goal", "desired_goal"))
    env.append_transform(DoubleToFloat())
    env.append_transform(RegionFlags(observe_margins, scaled))
    env.set_seed(seed)
    return env


def hold_action(env, td: TensorDictBase) -> torch.Tensor:
    """Brakes the ball: a force against its velocity (about dead-beat at :data:`BRAKE_GAIN`)."""
    return (-BRAKE_GAIN * td["velocity"]).clamp(-1.0, 1.0)


def layout(td: TensorDictBase) -> dict:
    """Nothing changes between episodes: the maze is fixed (pictures draw :data:`MAZE_MAP`)."""
    return {}


def draw(ax, layout: dict, *, names) -> None:
    """Draws the maze's walls and the region boxes on a matplotlib axis."""
    from matplotlib.patches import Rectangle

    for i in range(ROWS):
        for j in range(COLS):
            if MAZE_MAP[i][j] == 1:
                x, y = cell_centre(i, j)
                ax.add_patch(Rectangle((x - SCALE / 2, y - SCALE / 2), SCALE, SCALE, color="0.35", zorder=1))
    colours = ["tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown"]
    for n, (name, (x0, x1, y0, y1)) in enumerate(REGIONS.items()):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=True, alpha=0.15, color=colours[n % len(colours)],
                               zorder=0))
        ax.text((x0 + x1) / 2, (y0 + y1) / 2, name, ha="center", va="center", fontsize=8)
    ax.set_xlim(-X_CENTRE, X_CENTRE)
    ax.set_ylim(-Y_CENTRE, Y_CENTRE)
    ax.set_aspect("equal")


contract = EnvContract(
    name="pointmaze",
    regions=NAMES,
    make_env=make_maze_env,
    region_signal="region_margin",  # > 0 exactly where "in_region" holds; robustness in metres
    hold_action=hold_action,
    position="position",
    layout=layout,
    draw=draw,
    # tau: a good controller (scripted.py, 3.5 m/s) goes between any two regions in at most ~230 steps,
    # and around an avoided region in at most ~370
    defaults={"tau": 400, "horizon": 6, "batch": 32, "skill_max_steps": 800},
)


def steps_per_second(batch: int, backend: str = "vector", steps: int = 200, seed: int = 0, **kwargs) -> float:
    """Env steps per second (batch x steps / wall time) of random actions in :func:`make_maze_env`
    (with ``kwargs``); with ``frame_skip=k`` each env step is k MuJoCo steps."""
    env = make_maze_env(batch, seed=seed, backend=backend, **kwargs)
    td = env.reset()
    t = time.perf_counter()
    for _ in range(steps):
        td["action"] = torch.rand(batch, 2) * 2 - 1
        td = env.step(td)["next"]
    rate = batch * steps / (time.perf_counter() - t)
    env.close()
    return rate

