"""VFSDynamics: the learned high-level transition ``Z_{t+1} = f(Z_t, skill)`` in the VFS."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from ..errors import UserError
from ..files import check_sha256, load_torch_file, read_json_object
from ..runs import atomic_save, git_commit, write_manifest
from .errors_model import ERRORS_FILE, DynamicsErrors
from .options import OptionSet

__all__ = ["VFSDynamics", "VFSDynamicsNet", "DynamicsCheckpointError"]


class DynamicsCheckpointError(UserError, ValueError):
    """A missing, corrupt or incompatible dynamics checkpoint."""


class _EnsembleLinear(nn.Module):
    """``E`` independent linear layers applied to ``[E, N, in]`` at once."""

    def __init__(self, E: int, fan_in: int, fan_out: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(E, fan_in, fan_out))
        self.bias = nn.Parameter(torch.empty(E, 1, fan_out))
        bound = 1 / math.sqrt(fan_in)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x):
        return torch.baddbmm(self.bias, x, self.weight)


class VFSDynamicsNet(nn.Module):
    """MLP ``[vfs, features(action)] -> next vfs``, optionally an ensemble.

    The action is a one-hot over ``n`` high-level actions; the network reads it through a fixed
    ``[n, d]`` feature table (``action @ features``): the identity for the paper's ``k`` skills,
    or an :class:`~torchrl_stl.modules.options.OptionSet`'s encoding (goal one-hot and avoid
    multi-hot) for reach-avoid options.

    The network predicts the *change* of the VFS; the prediction is ``clamp(vfs + delta, 0, 1)``
    (values live in [0, 1]). Training uses the unclamped :meth:`predict_raw` so no gradient is cut.

    Args:
        k: VFS size (number of skills).
        hidden: hidden widths (the paper: two layers of 1024, ReLU).
        ensemble: number of independently initialised members (1: a single MLP).
        features: ``[n, d]`` action features (``None``: the identity over ``k`` skills).
    """

    def __init__(self, k: int, hidden: Sequence[int] = (1024, 1024), *, ensemble: int = 1,
                 features: torch.Tensor | None = None):
        super().__init__()
        self.k, self.hidden, self.ensemble = int(k), tuple(int(h) for h in hidden), int(ensemble)
        features = torch.eye(self.k) if features is None else torch.as_tensor(features, dtype=torch.float32)
        if features.dim() != 2:
            raise ValueError(f"features must be [n, d], got shape {tuple(features.shape)}")
        self.register_buffer("features", features, persistent=False)
        self.n_actions, self.feature_dim = features.shape
        sizes = [self.k + self.feature_dim, *self.hidden, self.k]
        if self.ensemble == 1:
            layers: list[nn.Module] = []
            for i in range(len(sizes) - 1):
                layers.append(nn.Linear(sizes[i], sizes[i + 1]))
                if i < len(sizes) - 2:
                    layers.append(nn.ReLU())
            self.net = nn.Sequential(*layers)
        else:
            self.layers = nn.ModuleList(_EnsembleLinear(self.ensemble, sizes[i], sizes[i + 1])
                                        for i in range(len(sizes) - 1))

    def _inputs(self, vfs: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
        if vfs.shape[-1] != self.k:
            raise ValueError(f"vfs has {vfs.shape[-1]} entries on its last dim, the model expects k = {self.k}")
        if skill.shape[-1] != self.n_actions:
            raise ValueError(f"the action must be a one-hot over the model's {self.n_actions} actions (last dim), "
                             f"got shape {tuple(skill.shape)}")
        return torch.cat([vfs, skill.to(vfs.dtype) @ self.features.to(vfs.dtype)], -1)

    def members_raw(self, vfs: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
        """Unclamped predictions of every member: ``[E, *B, k]``."""
        x = self._inputs(vfs, skill)
        if self.ensemble == 1:
            return (vfs + self.net(x)).unsqueeze(0)
        lead = x.shape[:-1]
        h = x.reshape(1, -1, x.shape[-1]).expand(self.ensemble, -1, -1)
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i < len(self.layers) - 1:
                h = torch.relu(h)
        return vfs.unsqueeze(0) + h.reshape(self.ensemble, *lead, self.k)

    def predict_raw(self, vfs, skill):
        """Unclamped mean prediction ``[*B, k]`` (for training)."""
        return self.members_raw(vfs, skill).mean(0)

    def forward(self, vfs: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
        """Next VFS ``[*B, k]`` in [0, 1] (ensemble mean)."""
        return self.predict_raw(vfs, skill).clamp(0.0, 1.0)

    def members(self, vfs, skill) -> torch.Tensor:
        """Clamped predictions of every member ``[E, *B, k]`` (their spread is the model's doubt)."""
        return self.members_raw(vfs, skill).clamp(0.0, 1.0)


class VFSDynamics(TensorDictModule):
    """The VFS dynamics as a TensorDictModule: reads ``in_keys = [vfs, action one-hot]`` and writes
    the predicted next VFS to ``out_keys`` (default ``["vfs"]``, in place, as a world model does).

    Args:
        k: VFS size.
        hidden: hidden widths.

    Keyword Args:
        ensemble: ensemble members.
        in_keys: ``[vfs_key, action_key]``.
        out_keys: ``[next_vfs_key]``.
        names: optional skill names (stored in the manifest, checked on load).
        options: the high-level actions (an :class:`~torchrl_stl.modules.options.OptionSet`);
            ``None``: the paper's ``k`` skills.
        option_features: how the model reads an option: ``"goal+avoid"`` (the avoid set matters)
            or ``"goal"`` (only the goal: a reach-skill model driving reach-avoid options, e.g.
            under a value shield).

    Examples:
        >>> from tensordict import TensorDict
        >>> f = VFSDynamics(4, hidden=(64, 64))
        >>> td = TensorDict({"vfs": torch.rand(8, 4), "action": torch.eye(4)[torch.randint(4, (8,))]}, [8])
        >>> f(td)["vfs"].shape
        torch.Size([8, 4])
    """

    def __init__(self, k: int, hidden: Sequence[int] = (1024, 1024), *, ensemble: int = 1,
                 in_keys=("vfs", "action"), out_keys=("vfs",), names: Sequence[str] | None = None,
                 options=None, option_features: str = "goal+avoid"):
        if options is not None and options.k != k:
            raise ValueError(f"options over {options.k} skills for k = {k}")
        self.options, self.option_features = options, option_features
        features = None if options is None else options.features(option_features)
        net = VFSDynamicsNet(k, hidden, ensemble=ensemble, features=features)
        super().__init__(net, in_keys=list(in_keys), out_keys=list(out_keys))
        self.names = tuple(names) if names is not None else None
        if self.names is not None and len(self.names) != k:
            raise ValueError(f"{len(self.names)} names for k = {k} skills")
        self.manifest: dict = {}
        self.errors: DynamicsErrors | None = None  # held-out one-step errors (success probabilities)

    def with_options(self, options) -> "VFSDynamics":
        """A copy of this skill-only model that takes ``options`` (one-hot over ``options.n``) and
        reads only their goals: a reach-skill model driving reach-avoid options (e.g. under a
        value shield, which does not change where a skill ends up, only how it gets there).

        Raises:
            ValueError: the model reads more than the goal (it was trained on avoid sets).
        """
        if self.net.feature_dim != self.k:  # it reads more than the goal one-hot
            raise ValueError("only a model that reads the skill alone can drive other options")
        new = VFSDynamics(self.k, self.net.hidden, ensemble=self.net.ensemble, in_keys=self.in_keys,
                          out_keys=self.out_keys, names=self.names, options=options, option_features="goal")
        new.net.load_state_dict(self.net.state_dict())
        new.manifest, new.errors = self.manifest, self.errors
        return new

    @property
    def n_actions(self) -> int:
        return self.net.n_actions

    @property
    def net(self) -> VFSDynamicsNet:
        return self.module

    @property
    def k(self) -> int:
        return self.module.k

    def config(self) -> dict:
        return {"k": self.k, "hidden": list(self.net.hidden), "ensemble": self.net.ensemble,
                "names": list(self.names) if self.names else None,
                "options": self.options.config() if self.options is not None else None,
                "option_features": self.option_features,
                "in_keys": [str(k) for k in self.in_keys], "out_keys": [str(k) for k in self.out_keys]}

    def save(self, directory: str | Path, *, manifest: dict | None = None, dtype: torch.dtype | None = None) -> Path:
        """Writes ``dynamics.pt`` (optionally cast to ``dtype``, e.g. bfloat16), ``manifest.json``
        and, where the model has them, its held-out errors (``errors.pt``, :attr:`errors`)."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        state = {k: (v.to("cpu", dtype) if dtype is not None and v.is_floating_point() else v.cpu())
                 for k, v in self.net.state_dict().items()}
        atomic_save({"config": self.config(), "state_dict": state}, d / "dynamics.pt")
        man = {"kind": "torchrl_stl.VFSDynamics", **self.config(), "git_commit": git_commit()}
        man.update(manifest or {})
        man["stored_dtype"] = str(dtype or torch.float32)
        if self.errors is not None:
            self.errors.save(d)
            man["errors"] = {**man.get("errors", {}), **self.errors.summary()}
        elif (d / ERRORS_FILE).exists():
            (d / ERRORS_FILE).unlink()  # a stale pool of another model
            man.pop("errors", None)
        write_manifest(d / "manifest.json", man, artifacts=["dynamics.pt", ERRORS_FILE])
        return d

    @classmethod
    def load(cls, directory: str | Path, *, k: int | None = None, names: Sequence[str] | None = None,
             map_location="cpu", **keys) -> "VFSDynamics":
        """Loads a saved model (weights cast to float32); checks ``k`` / skill ``names`` if given.

        Raises:
            DynamicsCheckpointError: missing files, or a model for another VFS.
        """
        d = Path(directory)
        if not (d / "dynamics.pt").exists() or not (d / "manifest.json").exists():
            raise DynamicsCheckpointError(f"no dynamics checkpoint in {d} (expected dynamics.pt and manifest.json)")
        manifest = read_json_object(d / "manifest.json", DynamicsCheckpointError, what="dynamics manifest")
        data = load_torch_file(d / "dynamics.pt", DynamicsCheckpointError, what="dynamics checkpoint",
                               keys=("config", "state_dict"), map_location=map_location)
        try:
            model = cls._from_saved(d, data, manifest, k=k, names=names, keys=keys)
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as e:
            if isinstance(e, DynamicsCheckpointError):
                raise
            raise DynamicsCheckpointError(f"{d / 'dynamics.pt'}: not a valid dynamics checkpoint ({type(e).__name__}: "
                                          f"{str(e).splitlines()[0] if str(e) else e!r})") from None
        if (d / ERRORS_FILE).exists():
            model.errors = _load_errors(d / ERRORS_FILE, model.k)
        check_sha256(d, manifest, DynamicsCheckpointError)  # readable files, but not the ones saved
        return model

    @classmethod
    def _from_saved(cls, d: Path, data: dict, manifest: dict, *, k, names, keys) -> "VFSDynamics":
        cfg = data["config"]
        if k is not None and cfg["k"] != k:
            raise DynamicsCheckpointError(f"dynamics model in {d} is for k = {cfg['k']} skills, not {k}")
        if names is not None and cfg.get("names") and tuple(cfg["names"]) != tuple(names):
            raise DynamicsCheckpointError(f"dynamics model in {d} was trained for skills {cfg['names']}, "
                                          f"not {list(names)}")

        options = OptionSet.from_config(cfg["options"]) if cfg.get("options") else None
        model = cls(cfg["k"], cfg["hidden"], ensemble=cfg["ensemble"], names=cfg.get("names"),
                    in_keys=keys.get("in_keys", cfg["in_keys"]), out_keys=keys.get("out_keys", cfg["out_keys"]),
                    options=options, option_features=cfg.get("option_features", "goal+avoid"))
        model.net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in data["state_dict"].items()})
        model.manifest = manifest
        model.manifest_path = str(d / "manifest.json")
        return model


def _load_errors(path: Path, k: int) -> DynamicsErrors:
    """The held-out errors saved beside a model (:class:`DynamicsCheckpointError` if unusable)."""
    state = load_torch_file(path, DynamicsCheckpointError, what="dynamics errors file",
                            keys=("pred", "goal", "error", "neighbours"), map_location="cpu")
    try:
        errors = DynamicsErrors.from_state_dict(state)
    except (TypeError, ValueError, RuntimeError) as e:
        raise DynamicsCheckpointError(f"{path}: not a valid dynamics errors file ({str(e).splitlines()[0]})") from None
    if errors.k != k:
        raise DynamicsCheckpointError(f"{path} holds the errors of a k = {errors.k} model, not k = {k}")
    return errors
