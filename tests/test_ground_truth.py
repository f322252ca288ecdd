"""Ground-truth task success: the formula on the physical low-level trace.

Every expectation comes from hand-built traces and an independent reference written as explicit
Python loops over low-level steps (``math.hypot`` distances, ``any`` / ``all`` over the scaled
windows), never the STL engine. The metrics read the env contract's region trace; the traces here
are ZoneEnv's (and ManiSkill's): the signed disc margin of the tracked position
(:func:`~torchrl_stl.envs.zone_task.disc_margin`), built from hand-placed positions.
"""

import json
import math
import os

import pytest
import torch

from torchrl_stl.cli import main
from torchrl_stl.envs.zone_task import disc_margin
from torchrl_stl.metrics import (
    physical_formula,
    physical_robustness,
    task_success,
    verdict_agreement,
    verdict_confusion,
)
from torchrl_stl.recipes.evaluation import TRAJECTORY_KEYS, load_trajectories, trajectories_task_success
from torchrl_stl.stl import parse
from torchrl_stl.tasks import ROLES, make_task

COLORS = ("black", "red", "white", "yellow")
R = 0.25
FAR = (9.0, 9.0)  # outside every zone of the layouts below


def layout(E=1):
    """``[E, 4, 2, 2]``: colour c has zones at (2c, 0) and (2c, 4)."""
    z = torch.tensor([[[2.0 * c, 0.0], [2.0 * c, 4.0]] for c in range(4)])
    return z.expand(E, 4, 2, 2).clone()


def trace(points):
    """``[1, T, 2]`` from a list of (x, y)."""
    return torch.tensor([points], dtype=torch.float32)


def regions_of(pos, zones, radius=R):
    """``pos [E, T, 2]``, ``zones [E, C, Z, 2]`` -> ``[E, T, C]``: the zone envs' region trace (the disc margin)."""
    return disc_margin(pos, zones[:, None].expand(-1, pos.shape[1], -1, -1, -1), radius)


def ref_dist_inside(pos, zones, radius):
    """``[E, T, C]`` bool: the zone envs' own inside test (``dist <= radius``, in float32 as the envs)."""
    return ((pos[:, :, None, None, :] - zones[:, None]).norm(dim=-1) <= radius).any(-1)


def at_zone(c, n=0):
    return (2.0 * c, 4.0 * n)


def ref_inside(pos, zones, radius=R):
    """``inside[t][c]`` by explicit loops (the float32 distances the library sees)."""
    out = []
    for t in range(pos.shape[0]):
        row = []
        for c in range(zones.shape[0]):
            hit = False
            for z in range(zones.shape[1]):
                dx, dy = float(pos[t, 0] - zones[c, z, 0]), float(pos[t, 1] - zones[c, z, 1])
                hit = hit or math.hypot(dx, dy) <= radius
            row.append(hit)
        out.append(row)
    return out


def ref_F(inside, c, a, b, tau):
    """``F[a,b]`` "inside colour c" at t = 0: some low-level step in [a*tau, b*tau] (clipped)."""
    T = len(inside)
    return any(inside[t][c] for t in range(a * tau, min(b * tau, T - 1) + 1))


def ref_G_out(inside, c, a, b, tau):
    """``G[a,b]`` "outside every zone of colour c": every low-level step in [a*tau, b*tau]."""
    T = len(inside)
    return all(not inside[t][c] for t in range(a * tau, min(b * tau, T - 1) + 1))


def ref_template(name, inside, roles, H, tau):
    i, j, k = roles
    if name == "phi1":
        return ref_F(inside, i, 0, H, tau) and ref_G_out(inside, j, 0, H, tau)
    if name == "phi2":
        return ref_F(inside, i, 0, H // 2, tau) and ref_F(inside, j, H // 2, H, tau) and ref_G_out(inside, k, 0, H, tau)
    if name == "phi3":
        return (ref_F(inside, i, 0, H // 3, tau) and ref_F(inside, j, H // 3, 2 * H // 3, tau)
                and ref_F(inside, k, 2 * H // 3, H, tau))
    raise ValueError(name)


def success(text, pos, zones=None, *, tau, radius=R):
    zones = layout(pos.shape[0]) if zones is None else zones
    return task_success(parse(text, signals=COLORS), regions_of(pos, zones, radius), tau=tau).tolist()


# ----- the rewrite ----------------------------------------------------------------------------------
def test_physical_formula_rewrites_predicates_and_scales_bounds():
    phi = parse("F[1,3] (red >= 0.9) & G (black <= 0.2) | !(white > 0.5) U[0,2] (yellow < 0.1) "
                "-> F[2,inf] (red > 0.7)", signals=COLORS)
    out = physical_formula(phi, 7)
    assert str(out) == ("F[7,21] (red > 0.0) & G (black < 0.0) | !(white > 0.0) U[0,14] (yellow < 0.0) "
                        "-> F[14,inf] (red > 0.0)")
    assert out.signals == COLORS and out.horizon == math.inf
    assert physical_formula(make_task("phi2", horizon=24).formula, 100).horizon == 2400
    with pytest.raises(ValueError, match="tau"):
        physical_formula(phi, 0)


def test_physical_formula_of_a_very_deep_formula():
    """No recursion over depth: 20,000 nested operators."""
    from torchrl_stl.stl import Always, Eventually, Interval, Not, Signal

    phi, want = Signal("red") > 0.9, Signal("red") > 0.0
    for d in range(20_000):
        phi = Eventually(phi, Interval(0, 1)) if d % 2 else Not(Always(phi, Interval(1, 2)))
        want = Eventually(want, Interval(0, 3)) if d % 2 else Not(Always(want, Interval(3, 6)))
    out = physical_formula(phi, 3)
    assert out == want and out.horizon == 3 * phi.horizon


# ----- windows --------------------------------------------------------------------------------------
@pytest.mark.parametrize("step, expected", [(9, False), (10, True), (15, True), (20, True), (21, False)])
def test_entering_at_the_window_edges(step, expected):
    """F[2,4] with tau 5 reads low-level steps 10..20: both edges count, one step outside does not."""
    H, tau = 6, 5
    pts = [FAR] * (H * tau + 1)
    pts[step] = at_zone(1)
    pos = trace(pts)
    assert success("F[2,4] (red > 0.9)", pos, tau=tau) == [expected]
    assert ref_F(ref_inside(pos[0], layout()[0]), 1, 2, 4, tau) == expected


def test_leaving_before_the_window_fails():
    H, tau = 6, 5
    pts = [at_zone(1)] * 10 + [FAR] * (H * tau + 1 - 10)  # inside red at steps 0..9, then gone
    pos = trace(pts)
    assert success("F[2,4] (red > 0.9)", pos, tau=tau) == [False]
    assert success("F[0,2] (red > 0.9)", pos, tau=tau) == [True]
    assert success("F[0,1] (red > 0.9)", pos, tau=tau) == [True]
    # G[0,1] needs steps 0..5 inside (true), G[0,2] steps 0..10 (step 10 is outside)
    assert success("G[0,1] (red > 0.9)", pos, tau=tau) == [True]
    assert success("G[0,2] (red > 0.9)", pos, tau=tau) == [False]


def test_tau_scales_every_bound():
    pts = [FAR] * 61
    pts[35] = at_zone(2)
    pos = trace(pts)
    # F[3,4]: tau 10 -> steps 30..40 (hit); tau 5 -> 15..20 (miss); tau 12 -> 36..48 (miss)
    assert success("F[3,4] (white > 0.9)", pos, tau=10) == [True]
    assert success("F[3,4] (white > 0.9)", pos, tau=5) == [False]
    assert success("F[3,4] (white > 0.9)", pos, tau=12) == [False]
    ins = ref_inside(pos[0], layout()[0])
    assert [ref_F(ins, 2, 3, 4, t) for t in (10, 5, 12)] == [True, False, False]


@pytest.mark.parametrize("touch", [None, 0, 17, 30])
def test_one_step_avoid_touch_fails_G(touch):
    H, tau = 3, 10
    pts = [FAR] * (H * tau + 1)
    if touch is not None:
        pts[touch] = at_zone(0, 1)  # black's second zone, for one low-level step
    pos = trace(pts)
    assert success("G[0,3] (black < 0.2)", pos, tau=tau) == [touch is None]
    assert ref_G_out(ref_inside(pos[0], layout()[0]), 0, 0, H, tau) == (touch is None)
    # the avoid window G[1,2] reads steps 10..20 only
    assert success("G[1,2] (black < 0.2)", pos, tau=tau) == [touch != 17]


def test_boundary_distance_equal_to_radius_is_inside():
    zones = torch.zeros(1, 1, 1, 2)
    pos = trace([(0.25, 0.0), (0.0, -0.25), (0.5, 0.0), (0.25 + 1e-6, 0.0)])
    flags = [row[0] for row in ref_inside(pos[0], zones[0], 0.25)]
    assert flags == [True, True, False, False]
    assert ref_dist_inside(pos, zones, 0.25)[0, :, 0].tolist() == flags
    sig = regions_of(pos, zones, 0.25)[0, :, 0]
    assert (sig > 0).tolist() == flags and (sig < 0).tolist() == [not f for f in flags]
    for t, want in enumerate(flags):
        one = regions_of(pos[:, t:t + 1], zones, 0.25)
        assert task_success(parse("F[0,0] (a > 0.9)", signals=("a",)), one, tau=1).tolist() == [want]
        assert task_success(parse("G[0,0] (a < 0.2)", signals=("a",)), one, tau=1).tolist() == [not want]
        # a bool region trace gives the same verdicts
        assert task_success(parse("F[0,0] (a > 0.9)", signals=("a",)), one > 0, tau=1).tolist() == [want]


def test_disc_margin_agrees_with_the_inside_test_on_many_boundary_points():
    g = torch.Generator().manual_seed(0)
    E, T = 8, 50
    zones = (torch.rand(E, 4, 2, 2, generator=g) * 4).round(decimals=1)
    unit = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [0.6, 0.8]])
    pick = torch.randint(0, 4, (E, T), generator=g), torch.randint(0, 2, (E, T), generator=g)
    centre = zones[torch.arange(E)[:, None], pick[0], pick[1]]
    scale = torch.tensor([0.0, 0.5, 1.0, 1.0, 1.0, 1.5])[torch.randint(0, 6, (E, T), generator=g)]
    pos = centre + 0.25 * scale[..., None] * unit[torch.randint(0, 5, (E, T), generator=g)]
    for radius in (0.25, 0.5):
        flags = ref_dist_inside(pos, zones, radius)
        sig = regions_of(pos, zones, radius)
        assert torch.equal(sig > 0, flags) and torch.equal(sig < 0, ~flags)


def test_maniskill_shaped_layout_and_radius():
    """ManiSkill: one disc per colour (``[E, 4, 1, 2]``), radius 0.05, the cube's trail."""
    zones = torch.tensor([[[[-0.2, 0.0]], [[0.0, 0.1]], [[0.05, -0.1]], [[-0.1, 0.15]]]])
    pts = [(-0.1, 0.0)] * 4 + [(-0.16, 0.0)] * 2 + [(0.0, 0.06)] * 6 + [(0.0, 0.0)] * 4  # H 3, tau 5: 16
    pos = trace(pts)
    colors = ("red", "green", "yellow", "blue")
    phi = parse("F[0,1] (red > 0.9) & F[1,3] (green > 0.9) & G[0,3] (blue < 0.7)", signals=colors)
    rho = physical_robustness(phi, regions_of(pos, zones, 0.05), tau=5)
    ins = ref_inside(pos[0], zones[0], 0.05)
    want = ref_F(ins, 0, 0, 1, 5) and ref_F(ins, 1, 1, 3, 5) and ref_G_out(ins, 3, 0, 3, 5)
    assert want and bool(rho[0] > 0) and math.isclose(float(rho[0]), 0.01, abs_tol=1e-6)  # 4 cm from red's centre


# ----- roles and the paper's templates --------------------------------------------------------------
def test_role_templates_bind_different_colours_per_row():
    H, tau = 6, 2
    pts = [FAR] * (H * tau + 1)
    for t in range(3, 5):
        pts[t] = at_zone(1)  # red early
    for t in range(8, 10):
        pts[t] = at_zone(3)  # yellow late
    pos = trace(pts).expand(4, -1, -1).clone()
    task = make_task("phi2", horizon=H)  # F[0,3] i & F[3,6] j & G[0,6] k, with tau 2: steps 0..6, 6..12
    roles = torch.tensor([[1, 3, 0], [3, 1, 0], [1, 3, 2], [1, 0, 3]])
    got = task_success(task.formula, regions_of(pos, layout(4)), tau=tau, roles=roles).tolist()
    ins = ref_inside(pos[0], layout()[0])
    want = [ref_template("phi2", ins, r.tolist(), H, tau) for r in roles]
    assert got == want == [True, False, True, False]
    for b, r in enumerate(roles.tolist()):  # same verdict as the formula instantiated over colours
        phi = task.instantiate(COLORS, dict(zip(ROLES, r)))
        assert bool(task_success(phi, regions_of(pos[b:b + 1], layout(1)), tau=tau)[0]) == want[b]


def test_unused_roles_may_be_minus_one_but_used_ones_may_not():
    task = make_task("phi1", horizon=2)
    regions = regions_of(trace([FAR] * 5), layout())
    assert task_success(task.formula, regions, tau=2, roles=torch.tensor([[0, 1, -1]])).tolist() == [False]
    with pytest.raises(ValueError, match="role 'j'"):
        task_success(task.formula, regions, tau=2, roles=torch.tensor([[0, -1, 2]]))
    with pytest.raises(ValueError, match="roles must be"):
        task_success(task.formula, regions, tau=2, roles=torch.tensor([0, 1, 2]))


@pytest.mark.parametrize("name", ["phi1", "phi2", "phi3"])
def test_paper_templates_against_the_loop_reference(name):
    H, tau, E = 6, 3, 200
    T = H * tau + 1
    g = torch.Generator().manual_seed({"phi1": 1, "phi2": 2, "phi3": 3}[name])
    zones = layout(E)
    pos = torch.empty(E, T, 2)
    roles = torch.stack([torch.randperm(4, generator=g)[:3] for _ in range(E)])
    for e in range(E):
        allowed = torch.randperm(4, generator=g)[: int(torch.randint(1, 4, (1,), generator=g))]
        t = 0
        while t < T:  # hold a zone (or a far point) for 1..4 steps
            n = int(torch.randint(1, 5, (1,), generator=g))
            c = int(allowed[torch.randint(0, len(allowed), (1,), generator=g)])
            p = at_zone(c, int(torch.randint(0, 2, (1,), generator=g))) if torch.rand(1, generator=g) < 0.6 else FAR
            jitter = (torch.rand(2, generator=g) - 0.5) * 0.3  # up to 0.21 from the centre: inside r 0.25
            pos[e, t:t + n] = torch.tensor(p) + jitter
            t += n
    task = make_task(name, horizon=H)
    if name == "phi1":
        roles[:, 2] = -1
    got = task_success(task.formula, regions_of(pos, zones), tau=tau, roles=roles).tolist()
    want = [ref_template(name, ref_inside(pos[e], zones[e]), roles[e].tolist(), H, tau) for e in range(E)]
    assert got == want
    assert 0 < sum(want) < E  # both outcomes are exercised


# ----- verdict agreement ----------------------------------------------------------------------------
def test_verdict_agreement_and_confusion():
    rho = torch.tensor([0.3, 0.0, -0.1, 0.2, -0.5])  # 0.0 is "violated" (satisfied means > 0)
    ok = torch.tensor([True, True, False, False, False])
    assert verdict_agreement(rho, ok) == pytest.approx(3 / 5)
    assert verdict_confusion(rho, ok) == {"satisfied_success": 1, "satisfied_failure": 1,
                                          "violated_success": 1, "violated_failure": 2}
    with pytest.raises(ValueError):
        verdict_agreement(rho, ok[:3])


# ----- the recipes ----------------------------------------------------------------------------------
def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def check_file_against_reference(data, per_episode=None, *, radius=R):
    E, H, tau = data["regions"].shape[0], data["horizon"], data["tau"]
    assert set(data) == set(TRAJECTORY_KEYS)
    assert data["regions"].shape == (E, H * tau + 1, len(data["names"]))
    assert data["position"].shape == (E, H * tau + 1, 2)
    assert data["layout"]["zone_pos"].shape[:2] == (E, len(data["names"])) and data["roles"].shape == (E, 3)
    # the recorded region trace is the zone geometry of the recorded positions (the loop reference)
    for e in range(E):
        want = ref_inside(data["position"][e], data["layout"]["zone_pos"][e], radius)
        assert (data["regions"][e] > 0).tolist() == want
    rescored = trajectories_task_success(data)
    if per_episode is not None:
        assert rescored["task_success"].tolist() == [p["task_success"] for p in per_episode]
        assert rescored["physical_robustness"].tolist() == pytest.approx([p["physical_robustness"] for p in per_episode])
    return rescored


@pytest.mark.parametrize("task", ["phi1", "phi2"])
def test_evaluate_trajectories_round_trip(tmp_path, capsys, task):
    pt, js = tmp_path / "traj.pt", tmp_path / "e.json"
    code, out, _ = run(capsys, "evaluate", "--task", task, "--episodes", "2", "--candidates", "8", "--horizon", "3",
                       "--tau", "5", "--trajectories", str(pt), "--json", str(js))
    assert code == 0 and "task success" in out and "SR = reach regions entered in order" in out
    res = json.loads(js.read_text())
    data = load_trajectories(pt)
    assert (data["tau"], data["horizon"], data["task"], data["env"]) == (5, 3, task, "zones")
    eps = {key: res["config"][key] for key in ("eps_reach", "eps_avoid")}  # the skills' defaults
    assert data["formula"] == res["formula"] == str(make_task(task, horizon=3, **eps).formula)
    assert data["names"] == list(COLORS)
    used = make_task(task).roles
    for e, p in enumerate(res["per_episode"]):  # roles: the episode's colours, -1 for unused roles
        assert data["roles"][e].tolist() == [COLORS.index(p["colors"][r]) if r in used else -1 for r in ROLES]
    check_file_against_reference(data, res["per_episode"])
    for e, p in enumerate(res["per_episode"]):
        ins = ref_inside(data["position"][e], data["layout"]["zone_pos"][e])
        assert p["task_success"] == ref_template(task, ins, data["roles"][e].tolist(), 3, 5)
    n_ok = sum(p["task_success"] for p in res["per_episode"])
    assert res["task_success_rate"] == n_ok / 2 and len(res["task_success_rate_ci95"]) == 2
    pred = [p["predicted_robustness"] for p in res["per_episode"]]
    assert res["verdict_agreement"] == verdict_agreement(pred, [p["task_success"] for p in res["per_episode"]])
    assert sum(res["verdict_confusion"].values()) == 2
    # the start position is sample 0: the trail begins where the env reset the robot
    assert torch.isfinite(data["position"]).all() and torch.isfinite(data["regions"]).all()


def test_plan_trajectories_round_trip(tmp_path, capsys):
    pt, js = tmp_path / "p.pt", tmp_path / "p.json"
    code, out, _ = run(capsys, "plan", "F[0,3] (red > 0.9) & G[0,4] (black < 0.2)", "--candidates", "50",
                       "--tau", "5", "--horizon", "4", "--trajectories", str(pt), "--json", str(js))
    assert code == 0 and "physical trace" in out
    res = json.loads(js.read_text())
    data = load_trajectories(pt)
    assert data["regions"].shape == (1, 21, 4) and data["position"].shape == (1, 21, 2)
    assert data["roles"].tolist() == [[-1, -1, -1]] and data["env"] == "zones"
    assert data["formula"] == res["formula"] and data["tau"] == 5 and data["horizon"] == 4
    rescored = check_file_against_reference(data)
    assert rescored["task_success"].tolist() == [res["task_success"]]
    ins = ref_inside(data["position"][0], data["layout"]["zone_pos"][0])
    assert res["task_success"] == (ref_F(ins, 1, 0, 3, 5) and ref_G_out(ins, 0, 0, 4, 5))


@pytest.mark.parametrize("command", [["evaluate", "--task", "phi1", "--episodes", "100000"],
                                     ["plan", "F[0,3] (red > 0.9)"]])
@pytest.mark.parametrize("where", ["missing", "folder"])
def test_trajectories_into_a_bad_path_fails_before_the_run(tmp_path, capsys, monkeypatch, command, where):
    import torchrl_stl.setup.loading as loading

    def started(*a, **k):
        raise AssertionError("the run started before the output path was checked")

    monkeypatch.setattr(loading, "load_skills", started)
    path = tmp_path / "no_such_dir" / "t.pt" if where == "missing" else tmp_path
    code, _, err = run(capsys, *command, "--trajectories", str(path))
    assert code == 2 and err.count("\n") == 1 and "--trajectories" in err
    assert ("does not exist" if where == "missing" else "is a folder") in err


def _maniskill_error():
    try:
        import mani_skill  # noqa: F401
    except ImportError:
        return "the maniskill extra is not installed"
    try:
        os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
        from torchrl_stl.envs.maniskill import make_maniskill_env

        env = make_maniskill_env(1)
        env.reset(seed=0)
        env.close()
    except Exception as e:  # no mani_skill, or SAPIEN without a usable Vulkan device
        return f"{type(e).__name__}: {e}"
    return None


def test_maniskill_evaluate_trajectories(tmp_path, capsys):
    err = _maniskill_error()
    if err is not None:
        pytest.skip(f"ManiSkill unavailable ({err})")
    pt, js = tmp_path / "m.pt", tmp_path / "m.json"
    code, out, _ = run(capsys, "evaluate", "--env", "maniskill", "--task", "phi2", "--episodes", "2", "--candidates",
                       "8", "--horizon", "3", "--tau", "5", "--trajectories", str(pt), "--json", str(js))
    assert code == 0
    res, data = json.loads(js.read_text()), load_trajectories(pt)
    assert data["env"] == "maniskill" and data["layout"]["zone_pos"].shape == (2, 4, 1, 2)
    assert data["position"].shape == (2, 16, 2) and data["regions"].shape == (2, 16, 4)
    check_file_against_reference(data, res["per_episode"], radius=0.05)  # the cube's trail, 5 cm discs
