"""Pictures of any env: an executed episode (its trail, coloured by the option that ran, and its
realised VFS against the predicted one), region colours, figures as arrays. The zone envs'
own drawings (discs in a square arena) are :mod:`torchrl_stl.envs.zone_drawing`."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["figure_to_rgb", "COLOR_HEX", "color_of", "plot_episode"]

COLOR_HEX = {
    "black": "#1f1f1f", "red": "#d62728", "white": "#b0b0b0", "yellow": "#e6b800", "green": "#2ca02c",
    "blue": "#1f77b4", "grey": "#7f7f7f", "gray": "#7f7f7f",
}


# the colour cycle of region names that are not colours (matplotlib's tab10)
_CYCLE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
          "#17becf")


def color_of(name: str, index: int) -> str:
    """The colour pictures draw region ``name`` (the ``index``-th region) in: the name itself where
    it is a colour (:data:`COLOR_HEX`, or a colour matplotlib knows), else the ``index``-th colour of
    a ten-colour cycle.

    Examples:
        >>> color_of("red", 0), color_of("kitchen", 1)
        ('#d62728', '#ff7f0e')
    """
    if name in COLOR_HEX:
        return COLOR_HEX[name]
    try:
        from matplotlib.colors import is_color_like

        if is_color_like(name):
            return name
    except ImportError:  # pragma: no cover
        pass
    return _CYCLE[index % len(_CYCLE)]


def _np(x):
    try:
        import torch

        if isinstance(x, torch.Tensor):
            return x.detach().cpu().numpy()
    except ImportError:  # pragma: no cover
        pass
    return np.asarray(x)


def plot_episode(res: dict, path, *, contract, steps: int | None = None, title: str | None = None):
    """The paper's Fig. 4 style for any env: its layout (the contract's ``draw``), one trail segment
    per executed option (in its goal's colour), the start; and below, the realised VFS against the
    predicted one. Without a ``draw`` the trail is drawn alone, with a dot of a region's colour
    wherever that region holds.

    Args:
        res: what :func:`~torchrl_stl.recipes.plan_and_run` returns (``episode``, ``skill_names``,
            ``goals``, ``formula``, ``env``).
        path: the PNG to write.
        contract: the env's :class:`~torchrl_stl.envs.EnvContract` (``get_env(res["env"])``).
        steps: draw only the first ``steps`` high-level steps.
        title: the picture's title (default: the formula).

    Returns:
        The path, or ``None`` (nothing written) where the env has no 2-D position.
    """
    import matplotlib  # optional: only pictures need it

    matplotlib.use("Agg")
    import textwrap
    from pathlib import Path

    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    ep, names = res["episode"], res["skill_names"]
    if ep.position is None:
        return None
    H = ep.skills.shape[1] if steps is None else min(steps, ep.skills.shape[1])
    tau = ep.tau
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(4.6, 7.2), gridspec_kw={"height_ratios": [4.6, 2.2]})
    goals = res.get("goals") or [names[int(s)] for s in ep.skills[0].tolist()]
    colour = {n: color_of(n, i) for i, n in enumerate(names)}
    trail = _np(ep.position[0, : H * tau + 1])
    if contract.draw is not None and ep.layout is not None:
        contract.draw(ax, {key: v[0] for key, v in ep.layout.items()}, names=names)
    else:  # the trail alone: where each region holds
        holds = _np(ep.regions[0, : H * tau + 1] > 0)
        for c, name in enumerate(names):
            ax.plot(trail[holds[:, c], 0], trail[holds[:, c], 1], ".", ms=5, color=colour[name], label=name)
        ax.legend(fontsize=7, loc="best")
        ax.margins(0.08)
    for t in range(H):
        seg = trail[t * tau: (t + 1) * tau + 1]
        ax.plot(seg[:, 0], seg[:, 1], "-", lw=1.8, color=colour.get(goals[t], "#1f3b8f"))
    span = max(float(np.ptp(trail[:, 0])), float(np.ptp(trail[:, 1])), 1e-6)
    sc = float(contract.picture.get("arena", span)) / 2.4
    p = trail[0]
    ax.add_patch(Circle(tuple(p), 0.1 * sc, color="#1f3b8f", zorder=5))
    if contract.picture.get("heading") and ep.layout is not None and "heading" in ep.layout:
        th = float(ep.layout["heading"][0])
        ax.annotate("", xy=(p[0] + 0.45 * sc * math.cos(th), p[1] + 0.45 * sc * math.sin(th)), xytext=tuple(p),
                    arrowprops=dict(arrowstyle="->", lw=1.8, color="#1f3b8f"), zorder=6)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title("\n".join(textwrap.wrap(title or res["formula"], 58)), fontsize=8)
    settings = contract.settings
    for c, name in enumerate(names):
        ax2.plot(range(H + 1), _np(ep.vfs[0, : H + 1, c]), "-o", ms=2.5, color=colour[name], label=name)
        ax2.plot(range(H + 1), _np(ep.predicted_vfs[0, : H + 1, c]), "--", lw=0.9, color=colour[name])
    ax2.axhline(settings["eps_reach"], ls=":", lw=0.8, color="green")
    ax2.axhline(settings["eps_avoid"], ls=":", lw=0.8, color="purple")
    ax2.set_xlabel("high-level step (solid: realised VFS, dashed: predicted)", fontsize=8)
    ax2.set_ylim(0, 1.02)
    ax2.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, 1.25))
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def figure_to_rgb(fig, close: bool = True) -> np.ndarray:
    """Renders a matplotlib figure to an ``[H, W, 3]`` uint8 array."""
    import matplotlib.pyplot as plt

    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    if close:
        plt.close(fig)
    return rgb
