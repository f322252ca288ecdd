"""The detour around avoided zones (ManiSkill options with avoid sets): the waypoint geometry against
a dense sampling of the straight way, and what the skill env hands the policy."""

import pytest
import torch

from torchrl_stl.envs.zone_task import detour_target

CLEAR, PASS = 0.08, 0.10


def _min_dist_sampled(pos, target, centre, n=4001):
    """Least distance of the straight way ``pos -> target`` to ``centre``, by dense sampling (reference)."""
    s = torch.linspace(0, 1, n, dtype=torch.float64)[:, None]
    pts = pos[None].double() + s * (target - pos)[None].double()
    return float((pts - centre.double()).norm(dim=-1).min())


def test_clear_way_goes_to_the_target():
    pos, target = torch.tensor([[0.0, 0.0]]), torch.tensor([[0.3, 0.0]])
    centres = torch.tensor([[[0.15, 0.09], [0.15, -0.2], [-0.1, 0.0], [0.45, 0.0]]])  # beside, far, behind, beyond
    out = detour_target(pos, target, centres, torch.ones(1, 4), clearance=CLEAR, pass_radius=PASS)
    assert torch.equal(out, target)


def test_unavoided_zone_in_the_way_is_ignored():
    pos, target = torch.tensor([[0.0, 0.0]]), torch.tensor([[0.3, 0.0]])
    centres = torch.tensor([[[0.15, 0.0], [0.0, 0.5]]])
    out = detour_target(pos, target, centres, torch.tensor([[0.0, 1.0]]), clearance=CLEAR, pass_radius=PASS)
    assert torch.equal(out, target)


@pytest.mark.parametrize("offset, side", [(0.03, 1.0), (-0.03, -1.0), (0.0, 1.0)])
def test_blocked_way_passes_on_the_side_the_way_leans_to(offset, side):
    """Way along +x, a zone centre ``offset`` above it: the waypoint is PASS above (or below) the
    centre; through the centre it takes the left (+y) side."""
    pos, target = torch.tensor([[0.0, 0.0]]), torch.tensor([[0.3, 0.0]])
    centres = torch.tensor([[[0.15, -offset]]])  # the way passes ``offset`` above the centre
    out = detour_target(pos, target, centres, torch.ones(1, 1), clearance=CLEAR, pass_radius=PASS)
    assert out[0].tolist() == pytest.approx([0.15, -offset + side * PASS])


def test_first_zone_along_the_way_is_the_one_passed():
    pos, target = torch.tensor([[0.0, 0.0]]), torch.tensor([[0.6, 0.0]])
    centres = torch.tensor([[[0.45, 0.01], [0.2, -0.02]]])
    out = detour_target(pos, target, centres, torch.ones(1, 2), clearance=CLEAR, pass_radius=PASS)
    assert out[0].tolist() == pytest.approx([0.2, -0.02 + PASS])


def test_random_layouts_against_a_sampled_reference():
    """Where the sampled straight way keeps CLEAR from every avoided centre the answer is the
    target; else it lies PASS from an avoided centre that the way comes closer than CLEAR to, on the
    perpendicular through that centre."""
    g = torch.Generator().manual_seed(0)
    B, C = 400, 4
    pos, target = torch.rand(B, 2, generator=g) * 0.5, torch.rand(B, 2, generator=g) * 0.5
    centres = torch.rand(B, C, 2, generator=g) * 0.5
    avoid = (torch.rand(B, C, generator=g) < 0.5).float()
    out = detour_target(pos, target, centres, avoid, clearance=CLEAR, pass_radius=PASS)
    detoured = 0
    for b in range(B):
        u = (target[b] - pos[b]) / (target[b] - pos[b]).norm()
        # zones alongside the way (their foot point strictly between its ends), as documented
        beside = [c for c in range(C) if avoid[b, c] > 0.5
                  and 0 < float(((centres[b, c] - pos[b]) * u).sum()) < float((target[b] - pos[b]).norm())]
        dist = {c: _min_dist_sampled(pos[b], target[b], centres[b, c]) for c in beside}
        close = [c for c in beside if dist[c] < CLEAR - 1e-6]
        if not close:
            if all(dist[c] > CLEAR + 1e-6 for c in beside):
                assert torch.equal(out[b], target[b]), b
            continue
        detoured += 1
        hits = [c for c in close if abs(float((out[b] - centres[b, c]).norm()) - PASS) < 1e-5
                and abs(float(((out[b] - centres[b, c]) * u).sum())) < 1e-5]
        assert hits, b
    assert detoured > 30  # the check is not vacuous

