"""Episode metrics (SR, NoC, strict SR, mean and interval) and the ground-truth metric against
hand-built traces and references written from the definitions (issue 17).

The traces have several reach and avoid colours, several zones per colour and contacts exactly at
the radius; the references are plain Python over lists (``math.hypot`` distances, the definition of
"visited in order" as the existence of increasing steps, sums by hand), never the code under test.
The metrics read the env contract's region trace; the traces here are ZoneEnv's (the signed disc
margin of :func:`~torchrl_stl.envs.zone_task.disc_margin`, built from the positions).
"""

import itertools
import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from torchrl_stl.envs.zone_task import disc_margin
from torchrl_stl.metrics import (
    episode_metrics,
    mean_ci,
    physical_robustness,
    region_trace,
    steps_inside,
    task_success,
    verdict_agreement,
    verdict_confusion,
    visited_in_order,
)
from torchrl_stl.stl import parse
from torchrl_stl.tasks import make_task

R = 0.25  # ZoneEnv's physical zone radius (docs/zones-env.md)
EPS = 2.0**-12  # a float32-exact step off the boundary near 2.0


# colour c has two zones: (2c, 0) and (2c, 3); every coordinate below is exact in float32
ZONES = torch.tensor([[[2.0 * c, 0.0], [2.0 * c, 3.0]] for c in range(4)])[None]  # [1, 4, 2, 2]


def margins(pos, zones, radius=R):
    """``pos [E, T, 2]``, ``zones [E, C, Z, 2]`` -> ``[E, T, C]``: ZoneEnv's region trace (the signed disc margin)."""
    return disc_margin(pos, zones[:, None].expand(-1, pos.shape[1], -1, -1, -1), radius)


def inside_zones(pos, zones, radius=R):
    """``[E, T, C]`` bool: the regions that hold (margin > 0)."""
    return margins(pos, zones, radius) > 0


def ref_inside(points, zones, radius):
    """``[T][C]`` by explicit loops: some zone of the colour within ``radius`` (boundary inside)."""
    return [[any(math.hypot(x - float(zx), y - float(zy)) <= radius for zx, zy in zones[c].tolist())
             for c in range(zones.shape[0])] for x, y in points]


def ref_in_order(inside, reach):
    """Definition: steps ``t_1 < t_2 < ... < t_m`` with ``inside[t_n][reach_n]`` exist."""
    need = [c for c in reach if c >= 0]
    return any(all(inside[t][c] for t, c in zip(ts, need))
               for ts in itertools.combinations(range(len(inside)), len(need)))


def ref_noc(inside, avoid):
    """Definition: the number of steps inside some zone of some avoid colour."""
    cols = [c for c in avoid if c >= 0]
    return sum(1 for row in inside if any(row[c] for c in cols))


# ----- the disc margin's inside test: the contact radius -------------------------------------------
def test_contacts_exactly_at_the_radius_are_inside_and_just_beyond_are_not():
    pts = [
        (2.0 + R, 0.0),        # colour 1, zone 0: exactly at the radius (right)
        (4.0, 3.0 - R),        # colour 2, zone 1: exactly at the radius (below)
        (2.0 + R + EPS, 0.0),  # colour 1: just beyond
        (0.0, 3.0 + R + EPS),  # colour 0, zone 1: just beyond
        (6.0 - R + EPS, 3.0),  # colour 3, zone 1: just inside
        (1.0, 1.5),            # far from all
    ]
    pos = torch.tensor([pts])
    got = inside_zones(pos, ZONES, R)[0].tolist()
    assert got == ref_inside(pts, ZONES[0], R)
    assert got == [[False, True, False, False], [False, False, True, False], [False] * 4, [False] * 4,
                   [False, False, False, True], [False] * 4]
    # a wider radius (the original evaluation's 0.5) sees more contacts
    wide = inside_zones(pos, ZONES, 0.5)[0].tolist()
    assert wide == ref_inside(pts, ZONES[0], 0.5) and wide[2][1] and wide[3][0]


def test_inside_zones_per_episode_layouts():
    zones = torch.stack([ZONES[0], ZONES[0].flip(0)])  # episode 1: colours in reverse order
    pos = torch.tensor([[(0.0, 0.0), (6.0, 3.0)], [(0.0, 0.0), (6.0, 3.0)]])
    got = inside_zones(pos, zones, R)
    for e in range(2):
        assert got[e].tolist() == ref_inside(pos[e].tolist(), zones[e], R)
    assert got[0, 0].tolist() == [True, False, False, False] and got[1, 0].tolist() == [False, False, False, True]


# ----- SR, NoC and strict SR on hand-built traces ---------------------------------------------------
def walk(points):
    return torch.tensor([points]), inside_zones(torch.tensor([points]), ZONES, R)


def test_hand_trace_with_two_reach_and_two_avoid_colours():
    # reach 2 then 0, avoid 1 and 3; the path touches colour 3 exactly at the radius once, and
    # colour 1 twice (one step at the radius), and once both avoid colours in one step
    pts = [(9.0, 9.0), (4.0, R), (3.0, 1.5), (2.0 - R, 0.0), (0.0, 0.0), (6.0 + R, 3.0), (9.0, 9.0),
           (2.0, 3.0)]
    _, inside = walk(pts)
    ref = ref_inside(pts, ZONES[0], R)
    assert inside[0].tolist() == ref
    reach, avoid = torch.tensor([[2, 0]]), torch.tensor([[1, 3]])
    m = episode_metrics(inside, reach, avoid)
    assert m["success"].tolist() == [True]
    assert m["noc"].tolist() == [3] == [ref_noc(ref, [1, 3])]  # steps 3, 5 and 7
    assert m["strict_success"].tolist() == [False]
    # the reverse order was not achieved (colour 0 at step 4, colour 2 only before it)
    assert visited_in_order(inside, torch.tensor([[0, 2]])).tolist() == [False]
    # one avoid colour at a time counts its own steps
    assert steps_inside(inside, torch.tensor([[1]])).tolist() == [2]
    assert steps_inside(inside, torch.tensor([[3]])).tolist() == [1]
    assert steps_inside(inside, torch.tensor([[3, -1]])).tolist() == [1]  # -1 pads, never colour 3 via -1


def test_a_step_inside_two_avoid_colours_counts_once():
    inside = torch.zeros(1, 4, 4, dtype=torch.bool)
    inside[0, 1, 1] = inside[0, 1, 3] = True  # both avoid colours in step 1
    inside[0, 2, 3] = True
    inside[0, 3, 0] = True  # a reach colour, not avoided
    assert steps_inside(inside, torch.tensor([[1, 3]])).tolist() == [2]
    assert steps_inside(inside, torch.tensor([[3, 1, -1]])).tolist() == [2]
    assert steps_inside(inside, torch.tensor([[-1, -1]])).tolist() == [0]  # padding only: nothing avoided
    assert steps_inside(inside, torch.zeros(1, 0, dtype=torch.long)).tolist() == [0]
    assert steps_inside(inside, torch.zeros(1, 0, dtype=torch.long)).dtype == torch.long


def test_padding_minus_one_never_reads_the_last_colour():
    inside = torch.zeros(2, 3, 4, dtype=torch.bool)
    inside[:, :, 3] = True  # always inside colour 3 (the one index -1 would wrap to)
    inside[0, 0, 0] = True
    assert steps_inside(inside, torch.tensor([[0, -1], [-1, -1]])).tolist() == [1, 0]
    assert visited_in_order(inside, torch.tensor([[0, -1], [-1, -1]])).tolist() == [True, True]
    assert visited_in_order(inside, torch.tensor([[1, -1], [1, -1]])).tolist() == [False, False]


def test_reach_order_needs_distinct_increasing_steps():
    inside = torch.zeros(1, 3, 4, dtype=torch.bool)
    inside[0, 0, 0] = inside[0, 0, 1] = True  # colours 0 and 1 in the same step only
    assert visited_in_order(inside, torch.tensor([[0, 1]])).tolist() == [False]
    assert visited_in_order(inside, torch.tensor([[0]])).tolist() == [True]
    assert visited_in_order(inside, torch.tensor([[1]])).tolist() == [True]
    inside[0, 2, 1] = True
    assert visited_in_order(inside, torch.tensor([[0, 1]])).tolist() == [True]
    assert visited_in_order(inside, torch.tensor([[1, 1]])).tolist() == [True]  # steps 0 and 2
    assert visited_in_order(inside, torch.tensor([[1, 1, 1]])).tolist() == [False]
    assert visited_in_order(inside, torch.tensor([[0, 0]])).tolist() == [False]


def test_the_last_reach_colour_at_the_last_step_counts():
    inside = torch.zeros(1, 5, 4, dtype=torch.bool)
    inside[0, 0, 2] = inside[0, 4, 3] = True
    assert visited_in_order(inside, torch.tensor([[2, 3]])).tolist() == [True]
    assert visited_in_order(inside[:, :4], torch.tensor([[2, 3]])).tolist() == [False]


def test_three_reach_colours_in_order_per_episode():
    inside = torch.zeros(3, 6, 4, dtype=torch.bool)
    for e, seq in enumerate([(0, 1, 2), (2, 1, 0), (1, 0, 2)]):
        for t, c in enumerate(seq):
            inside[e, 2 * t + 1, c] = True
    reach = torch.tensor([[0, 1, 2]] * 3)
    assert visited_in_order(inside, reach).tolist() == [True, False, False]
    avoid = torch.tensor([[3, -1], [0, 3], [-1, 2]])
    m = episode_metrics(inside, reach, avoid)
    assert m["noc"].tolist() == [0, 1, 1]
    assert m["strict_success"].tolist() == [True, False, False]


@given(st.integers(1, 3), st.integers(1, 7), st.data())
def test_metrics_match_the_definitions_on_random_flags(B, T, data):
    C = 4
    flags = data.draw(st.lists(st.lists(st.lists(st.booleans(), min_size=C, max_size=C), min_size=T, max_size=T),
                               min_size=B, max_size=B))
    m = data.draw(st.integers(0, 3))
    reach = data.draw(st.lists(st.lists(st.integers(0, C - 1), min_size=m, max_size=m), min_size=B, max_size=B))
    pads = data.draw(st.lists(st.integers(0, m), min_size=B, max_size=B))
    reach = [r[: m - p] + [-1] * p for r, p in zip(reach, pads)]  # -1 pads shorter tasks at the end
    n = data.draw(st.integers(1, 3))
    avoid = data.draw(st.lists(st.lists(st.integers(-1, C - 1), min_size=n, max_size=n), min_size=B, max_size=B))
    inside = torch.tensor(flags, dtype=torch.bool)
    got = episode_metrics(inside, torch.tensor(reach, dtype=torch.long).reshape(B, m),
                          torch.tensor(avoid, dtype=torch.long))
    for b in range(B):
        ok, noc = ref_in_order(flags[b], reach[b]), ref_noc(flags[b], avoid[b])
        assert bool(got["success"][b]) == ok
        assert int(got["noc"][b]) == noc
        assert bool(got["strict_success"][b]) == (ok and noc == 0)


# ----- mean and interval ---------------------------------------------------------------------------
def test_mean_ci_by_hand():
    mean, lo, hi = mean_ci([1.0, 2.0, 3.0, 4.0])
    half = 1.96 * math.sqrt(((1.5**2) * 2 + (0.5**2) * 2) / 3) / 2  # unbiased std / sqrt(n)
    assert mean == pytest.approx(2.5) and lo == pytest.approx(2.5 - half) and hi == pytest.approx(2.5 + half)
    mean, lo, hi = mean_ci(torch.tensor([0, 0, 1]), z=1.0)
    half = math.sqrt((2 * (1 / 3) ** 2 + (2 / 3) ** 2) / 2) / math.sqrt(3)
    assert (mean, lo, hi) == pytest.approx((1 / 3, 1 / 3 - half, 1 / 3 + half))
    assert mean_ci([0.7]) == (pytest.approx(0.7),) * 3
    m, lo, hi = mean_ci([])
    assert math.isnan(m) and math.isnan(lo) and math.isnan(hi)


# ----- ground truth --------------------------------------------------------------------------------
def test_disc_margin_values_by_hand():
    pts = [(2.0 + R, 0.0), (0.5, 0.0), (6.0, 3.1), (9.0, 9.0)]
    sig = margins(torch.tensor([pts]), ZONES, R)[0]
    for t, (x, y) in enumerate(pts):
        for c in range(4):
            d = min(math.hypot(x - 2 * c, y), math.hypot(x - 2 * c, y - 3))
            want = R - d
            if d <= R:
                assert sig[t, c] > 0 and sig[t, c] == pytest.approx(max(want, 0.0), abs=1e-6)
            else:
                assert sig[t, c] < 0 and sig[t, c] == pytest.approx(want, abs=1e-6)
    assert sig[0, 1] == torch.finfo(torch.float32).tiny  # at the radius: the smallest positive margin
    assert sig.dtype == torch.float32
    sig64 = margins(torch.tensor([pts], dtype=torch.float64), ZONES, R)
    assert sig64.dtype == torch.float64 and sig64[0, 0, 1] == torch.finfo(torch.float64).tiny
    mixed = margins(torch.tensor([pts]), ZONES.double(), R)  # the layout follows pos' dtype
    assert mixed.dtype == torch.float32 and torch.equal(mixed, sig[None])
    ints = margins(torch.tensor([[[2, 0], [9, 9]]]), ZONES, R)  # integer positions are cast
    assert ints.is_floating_point() and ints[0, 0, 1] > 0 and (ints[0, 1] < 0).all()
    # one position and its layout, no batch dimension
    one = disc_margin(torch.tensor(pts[0]), ZONES[0], R)
    assert one.shape == (4,) and torch.equal(one, sig[0])


def test_disc_margin_rejects_bad_shapes():
    with pytest.raises(ValueError):
        disc_margin(torch.zeros(2, 3), ZONES[0], R)  # positions are not 2-D
    with pytest.raises(ValueError):
        disc_margin(torch.zeros(2, 2), ZONES, R)  # 2 positions, 1 layout
    with pytest.raises(ValueError):
        disc_margin(torch.zeros(1, 2), ZONES[0], R)  # the layout has no batch dimension
    with pytest.raises(ValueError):
        disc_margin(torch.zeros(1, 2), torch.zeros(1, 4, 2, 3), R)  # zone centres are not 2-D
    with pytest.raises(ValueError):
        disc_margin(torch.zeros(1, 2), torch.zeros(1, 4, 2), R)  # no Z (zones per colour) dimension


def test_region_trace_of_bool_and_float_signals():
    holds = torch.tensor([[[True, False], [False, True]]])
    assert region_trace(holds).tolist() == [[[1.0, -1.0], [-1.0, 1.0]]]
    margin = torch.tensor([[[0.2, -0.1]]], dtype=torch.float64)
    assert region_trace(margin) is margin  # a floating signal is kept as it is
    ints = region_trace(torch.tensor([[[1, -1]]]))
    assert ints.is_floating_point() and ints.tolist() == [[[1.0, -1.0]]]
    for bad in (torch.zeros(3, 2), torch.zeros(1, 2, 3, 4)):
        with pytest.raises(ValueError):
            region_trace(bad)


def test_task_success_with_a_contact_exactly_at_the_radius():
    colors = ("black", "red", "white", "yellow")
    tau = 2
    phi = parse("F[0,2] (red > 0.9) & G[0,2] (yellow < 0.2)", signals=colors)
    reach_at_r = [(9.0, 9.0), (9.0, 9.0), (2.0 + R, 0.0), (9.0, 9.0), (9.0, 9.0)]  # red exactly at the radius
    touch_avoid = [(9.0, 9.0), (2.0, 0.0), (9.0, 9.0), (6.0, 3.0 + R), (9.0, 9.0)]  # yellow exactly at R
    beyond = [(9.0, 9.0), (2.0 + R + EPS, 0.0), (9.0, 9.0), (9.0, 9.0), (9.0, 9.0)]
    pos = torch.tensor([reach_at_r, touch_avoid, beyond])
    zones = ZONES.expand(3, -1, -1, -1)
    regions = margins(pos, zones)
    assert task_success(phi, regions, tau=tau).tolist() == [True, False, False]
    rho = physical_robustness(phi, regions, tau=tau)
    assert rho[0] == torch.finfo(torch.float32).tiny  # min(margin at the radius, the avoid margin)
    assert rho[1] < 0 and rho[2] == pytest.approx(-EPS, rel=1e-3)
    # the same trace as bool flags: the verdicts agree, the robustness is +-1
    assert task_success(phi, regions > 0, tau=tau).tolist() == [True, False, False]
    assert physical_robustness(phi, regions > 0, tau=tau).tolist() == [1.0, -1.0, -1.0]
    # the time bound is scaled by tau: F[0,1] covers low-level steps 0..2 only
    late = parse("F[0,1] (red > 0.9)", signals=colors)
    pos2 = torch.tensor([[(9.0, 9.0)] * 3 + [(2.0, 0.0), (9.0, 9.0)]])
    assert task_success(late, margins(pos2, ZONES), tau=2).tolist() == [False]
    assert task_success(late, margins(pos2, ZONES), tau=3).tolist() == [True]
    # signals= binds an unbound colour formula to the zone order
    unbound = parse("F[0,2] (white > 0.9)")
    pos3 = torch.tensor([[(9.0, 9.0), (4.0, 3.0), (9.0, 9.0)]])
    assert task_success(unbound, margins(pos3, ZONES), tau=1, signals=colors).tolist() == [True]
    assert task_success(unbound, margins(pos3, ZONES), tau=1, signals=colors[::-1]).tolist() == [False]


def test_role_bound_ground_truth_per_episode():
    task = make_task("phi2", horizon=2)  # F[0,1] i & F[1,2] j & G[0,2] !k, tau 1: 3 samples
    path = [(0.0, 0.0), (2.0, 3.0), (9.0, 9.0)]  # colour 0 then colour 1, never 2 or 3
    pos = torch.tensor([path] * 4)
    zones = ZONES.expand(4, -1, -1, -1)
    regions = margins(pos, zones)
    roles = torch.tensor([[0, 1, 2], [1, 0, 2], [0, 1, 3], [0, 1, 0]])
    assert task_success(task.formula, regions, tau=1, roles=roles).tolist() == [True, False, True, False]
    with pytest.raises(ValueError):
        task_success(task.formula, regions, tau=1, roles=roles[:, :2])
    with pytest.raises(ValueError):
        task_success(task.formula, regions, tau=1, roles=torch.tensor([[0, 1, 4]] * 4))
    with pytest.raises(ValueError):
        task_success(task.formula, regions, tau=1, roles=torch.tensor([[0, -1, 2]] * 4))
    phi1 = make_task("phi1", horizon=2)  # reads i and j only: k may be -1
    roles1 = torch.tensor([[0, 3, -1]] * 4)
    assert task_success(phi1.formula, regions, tau=1, roles=roles1).tolist() == [True] * 4


@pytest.mark.parametrize("tau", [0, -1, 1.5, True])
def test_tau_must_be_a_positive_integer(tau):
    with pytest.raises(ValueError):
        task_success(parse("F[0,1] (a > 0.5)", signals=("a",)), torch.zeros(1, 3, 1), tau=tau)


def test_verdicts_by_hand():
    rho = [0.0, 1e-9, -1e-9, 2.0, -3.0, 0.4]  # 0 is not satisfied
    ok = [False, True, True, False, False, True]
    # sat: F T F T F T; agree: T T F F T T
    assert verdict_agreement(rho, ok) == pytest.approx(4 / 6)
    assert verdict_confusion(rho, ok) == {"satisfied_success": 2, "satisfied_failure": 1, "violated_success": 1,
                                          "violated_failure": 2}
    assert verdict_agreement(torch.tensor([[0.5], [-0.5]]), torch.tensor([True, False])) == 1.0
    assert math.isnan(verdict_agreement([], []))
    assert verdict_confusion([], []) == dict.fromkeys(
        ("satisfied_success", "satisfied_failure", "violated_success", "violated_failure"), 0)
    with pytest.raises(ValueError):
        verdict_agreement([0.1, 0.2], [True])
    with pytest.raises(ValueError):
        verdict_confusion([0.1], [True, False])


def test_a_task_with_nothing_to_reach_succeeds_vacuously():
    """A pure avoid task (``evaluate --task "G[0,3] (i < 0.2)"``) has ``reach [B, 0]``: SR is vacuous,
    strict SR is "no contact" (this crashed with an index error before issue 17)."""
    inside = torch.zeros(2, 3, 4, dtype=torch.bool)
    inside[1, 2, 0] = True
    m = episode_metrics(inside, torch.zeros(2, 0, dtype=torch.long), torch.tensor([[0], [0]]))
    assert m["success"].tolist() == [True, True]
    assert m["noc"].tolist() == [0, 1] and m["strict_success"].tolist() == [True, False]


def test_metrics_stay_on_the_device_of_their_inputs():
    """The evaluation runs on the env's device: every tensor the metrics make must be made there
    (``meta`` stands in for an accelerator: it fails on any mix with CPU tensors)."""
    dev = torch.device("meta")
    inside = torch.zeros(2, 3, 4, dtype=torch.bool, device=dev)
    reach = torch.tensor([[0, 1], [1, -1]], device=dev)
    for out in episode_metrics(inside, reach, reach).values():
        assert out.device == dev and out.shape == (2,)
    assert steps_inside(inside, torch.zeros(2, 0, dtype=torch.long, device=dev)).device == dev
    assert visited_in_order(inside, torch.zeros(2, 0, dtype=torch.long, device=dev)).device == dev
    assert disc_margin(torch.zeros(2, 3, 2, device=dev), torch.zeros(2, 3, 4, 2, 2, device=dev), R).device == dev
    assert region_trace(inside).device == dev


def test_mean_ci_of_two_values():
    mean, lo, hi = mean_ci([1.0, 3.0])
    half = 1.96 * math.sqrt(2.0) / math.sqrt(2.0)  # unbiased std of (1, 3) is sqrt(2)
    assert (mean, lo, hi) == pytest.approx((2.0, 2.0 - half, 2.0 + half))


def test_verdicts_of_integer_outcomes():
    """Outcomes read back as 0 / 1 (e.g. from JSON) are booleans, not integers to negate bitwise."""
    rho, ok = [0.5, 0.5, -0.5, -0.5], [1, 0, 1, 0]
    assert verdict_confusion(rho, ok) == {"satisfied_success": 1, "satisfied_failure": 1, "violated_success": 1,
                                          "violated_failure": 1}
    assert verdict_confusion(rho, torch.tensor(ok)) == verdict_confusion(rho, [bool(x) for x in ok])
    assert verdict_agreement(rho, ok) == 0.5


def test_role_indices_against_the_colour_count_not_the_trace_length():
    """Six samples, four colours: a role bound to colour 4 or 5 is outside the layout; an unused role
    may hold anything (it is never read); roles given as a float array are indices all the same."""
    task = make_task("phi1", horizon=5)  # reads i and j
    pos = torch.tensor([[(9.0, 9.0), (2.0, 0.0), (9.0, 9.0), (9.0, 9.0), (9.0, 9.0), (9.0, 9.0)]])
    regions = margins(pos, ZONES)
    for bad in ([[0, 4, -1]], [[5, 1, -1]]):
        with pytest.raises(ValueError):
            task_success(task.formula, regions, tau=1, roles=torch.tensor(bad))
    assert task_success(task.formula, regions, tau=1, roles=torch.tensor([[1, 0, 9]])).tolist() == [True]
    assert task_success(task.formula, regions, tau=1, roles=torch.tensor([[0, 1, 9]])).tolist() == [False]
    as_float = task_success(task.formula, regions, tau=1, roles=torch.tensor([[1.0, 0.0, -1.0]]))
    assert as_float.tolist() == [True]
