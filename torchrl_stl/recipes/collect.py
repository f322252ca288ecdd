"""Recipe: collect VFS transitions with uniformly random skills (``torchrl-stl collect``).

Runs a batched SkillEnv over random layouts of the skills' low-level env (ZoneEnv, or ManiSkill
one episode at a time); every episode executes ``horizon`` random skills of ``tau`` low-level
steps each. Two on-disk TorchRL replay buffers (memory-mapped) are
written under ``out/``:

* ``transitions``: one entry per high-level step: ``vfs`` ``[k]``, ``action`` (one-hot ``[k]``),
  ``skill`` (index), ``("next", "vfs")`` ``[k]``, ``episode`` (index);
* ``episodes``: one entry per episode: ``vfs`` ``[H+1, k]``, ``skill`` ``[H]``, ``robot_pos``
  ``[H+1, 2]`` (the tracked position: the robot, or ManiSkill's cube), ``zone_pos`` ``[C, Z, 2]``
  (for multi-step evaluation and plots).

Re-running with the same ``out`` extends the dataset (new seeds continue the old ones).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict

from ..modules.options import OptionSet
from .loading import default_options

__all__ = ["CollectConfig", "collect", "load_dataset", "open_buffer"]

log = logging.getLogger(__name__)


@dataclass
class CollectConfig:
    """Options of data collection.

    Attributes:
        transitions: high-level transitions to add (the paper: 40,000).
        horizon: high-level steps per episode.
        num_envs: parallel envs (ManiSkill's CPU backend: episodes run one at a time).
        tau: low-level steps per skill execution (``None``: the env's default).
        on_reach: SkillEnv ``on_reach`` (``None``: the env's default).
        seed: base seed (batch b of this call uses ``seed + b``).
        skills: skill folder (default: the shipped asset).
        threads: torch threads.
    """

    transitions: int = 40_000
    horizon: int = 24
    num_envs: int = 500
    tau: int | None = None
    seed: int = 0
    skills: str | None = None
    threads: int = 1
    on_reach: str | None = None
    env: str = "zones"


def open_buffer(path: Path, batch_size: int = 256):
    """Loads a dumped replay buffer of :func:`collect` (memory-mapped)."""
    from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

    if not (path / "buffer_metadata.json").exists():
        raise FileNotFoundError(f"no replay buffer in {path}")
    size = json.loads((path / "storage" / "meta.json").read_text())["shape"][0]
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(size), batch_size=batch_size)
    rb.loads(str(path))
    rb._batch_size = batch_size  # loads() restores the batch size the buffer was dumped with (none)
    return rb


def _write_buffer(path: Path, data: TensorDict):
    from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

    tmp = path.with_name(path.name + ".tmp")
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(data.shape[0], scratch_dir=str(tmp) + "_scratch"))
    rb.extend(data)
    rb.dumps(str(tmp))
    if path.exists():
        shutil.rmtree(path)
    tmp.replace(path)
    shutil.rmtree(str(tmp) + "_scratch", ignore_errors=True)


def load_dataset(directory: str | Path) -> tuple[TensorDict, TensorDict, dict]:
    """``(transitions, episodes, meta)`` of a collected dataset, as in-memory TensorDicts."""
    d = Path(directory)
    meta_path = d / "meta.json"
    if not meta_path.exists():
        raise FileNotFoundError(f"no collected dataset in {d} (run `torchrl-stl collect --out {d}`)")
    meta = json.loads(meta_path.read_text())
    trans = open_buffer(d / "transitions")[:].exclude("index").clone()
    eps = open_buffer(d / "episodes")[:].exclude("index").clone()
    return trans, eps, meta


@torch.no_grad()
def collect(cfg: CollectConfig, out: str | Path, *, progress: bool = True) -> dict:
    """Collects ``cfg.transitions`` transitions into ``out`` (extending what is there)."""
    from tqdm.auto import tqdm

    from .loading import load_skills, make_skill_env, resolve

    torch.set_num_threads(cfg.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    skills = load_skills(cfg.skills, env=cfg.env)
    env_name = skills.meta.get("env_name", "zones")
    cfg = dataclasses.replace(cfg, tau=resolve(cfg.tau, skills, "tau"), on_reach=resolve(cfg.on_reach, skills, "on_reach"),
                              num_envs=cfg.num_envs if env_name == "zones" else 1)
    k = skills.k
    options = default_options(skills)
    n_opt = options.n
    old_trans = old_eps = None
    meta = {"calls": []}
    if (out / "meta.json").exists():
        old_trans, old_eps, meta = load_dataset(out)
        if meta["k"] != k or meta["skill_names"] != list(skills.names):
            raise ValueError(f"{out} holds data for skills {meta['skill_names']}, not {list(skills.names)}")
        if meta.get("options") and OptionSet.from_config(meta["options"]) != options:
            raise ValueError(f"{out} holds data over other options than these skills' ({options})")
        if meta["horizon"] != cfg.horizon or meta["tau"] != cfg.tau:
            raise ValueError(f"{out} holds data with horizon {meta['horizon']} and tau {meta['tau']}; "
                             f"extend with the same values")
    n_eps = -(-cfg.transitions // cfg.horizon)
    first_ep = 0 if old_eps is None else old_eps.shape[0]
    batches = -(-n_eps // cfg.num_envs)
    seed0 = cfg.seed + 1000 * len(meta["calls"])
    ep_tds, t0 = [], time.perf_counter()
    bar = tqdm(total=n_eps * cfg.horizon, desc="collect", unit="transition", disable=not progress)
    env = None
    for b in range(batches):
        B = min(cfg.num_envs, n_eps - b * cfg.num_envs)
        if env is None or env_name == "zones":  # ManiSkill: one simulator, reset per episode
            env = make_skill_env(skills, B, seed=seed0 + b, tau=cfg.tau, on_reach=cfg.on_reach, options=options)
        pos_key = env.position_key_of(env.env)
        g = torch.Generator().manual_seed(seed0 + b)
        td = env.reset()
        vfs, pos, sk = [td["vfs"]], [td[pos_key]], []
        zone_pos = td["zone_pos"]
        for _ in range(cfg.horizon):
            s = torch.randint(n_opt, (B,), generator=g)
            td["action"] = torch.nn.functional.one_hot(s, n_opt)
            td = env.step(td)["next"]
            vfs.append(td["vfs"])
            pos.append(td[pos_key])
            sk.append(s)
            bar.update(B)
        ep_tds.append(TensorDict({"vfs": torch.stack(vfs, 1), "skill": torch.stack(sk, 1),
                                  "robot_pos": torch.stack(pos, 1), "zone_pos": zone_pos}, [B]))
    bar.close()
    if env_name != "zones":
        env.env.close()
    eps = torch.cat(ep_tds, 0)
    n, H = eps.shape[0], cfg.horizon
    ep_index = (torch.arange(n) + first_ep)[:, None].expand(n, H)
    trans = TensorDict({
        "vfs": eps["vfs"][:, :-1], "skill": eps["skill"],
        "action": torch.nn.functional.one_hot(eps["skill"], n_opt),
        "next": {"vfs": eps["vfs"][:, 1:]},
        "episode": ep_index, "t": torch.arange(H).expand(n, H),
    }, [n, H]).reshape(-1)
    if old_trans is not None:
        trans, eps = torch.cat([old_trans, trans], 0), torch.cat([old_eps, eps], 0)
    _write_buffer(out / "transitions", trans)
    _write_buffer(out / "episodes", eps)
    wall = time.perf_counter() - t0
    meta.update({"k": k, "skill_names": list(skills.names), "options": options.config(),
                 "horizon": H, "tau": cfg.tau, "env_name": env_name,
                 "on_reach": cfg.on_reach,
                 "transitions": int(trans.shape[0]), "episodes": int(eps.shape[0]),
                 "skills_manifest": {key: skills.manifest.get(key) for key in ("git_commit", "frames", "metrics")}
                 if hasattr(skills, "manifest") else None})
    meta["calls"].append({"config": dataclasses.asdict(cfg), "added_transitions": n * H, "wall_s": wall})
    (out / "meta.json").write_text(json.dumps(meta, indent=2, default=str) + "\n")
    log.info("collected %d transitions in %.1f s", n * H, wall)
    return meta


def add_parser(sub) -> None:
    from .cli import add_env_argument

    p = sub.add_parser("collect", help="collect VFS transitions with random skills (replay buffer on disk)")
    p.add_argument("--out", default="runs/data", help="dataset folder (extended if it exists)")
    p.add_argument("--transitions", type=int, default=CollectConfig.transitions)
    p.add_argument("--horizon", type=int, default=CollectConfig.horizon)
    p.add_argument("--num-envs", type=int, default=CollectConfig.num_envs)
    p.add_argument("--tau", type=int, help="low-level steps per skill (default: the env's, zones 100, maniskill 50)")
    add_env_argument(p, "whose shipped skills")
    p.add_argument("--seed", type=int, default=CollectConfig.seed)
    p.add_argument("--skills", help="skill folder (default: the shipped asset)")

    def _run(args):
        from .cli import UserError

        cfg = CollectConfig(transitions=args.transitions, horizon=args.horizon, num_envs=args.num_envs,
                            tau=args.tau, seed=args.seed, skills=args.skills, env=args.env)
        try:
            meta = collect(cfg, args.out)
        except (ValueError, FileNotFoundError) as e:
            raise UserError(str(e)) from None
        call = meta["calls"][-1]
        print(f"added {call['added_transitions']} transitions in {call['wall_s']:.1f} s; dataset {args.out}: "
              f"{meta['transitions']} transitions, {meta['episodes']} episodes")
        return 0

    p.set_defaults(func=_run)
