"""Saved assets carry the SHA-256 of their files in their manifest, and loading checks it: a file whose
bytes changed after it was saved (but still loads) is refused in one line naming it, never used."""

from __future__ import annotations

import hashlib
import json
import shutil

import pytest
import torch

from torchrl_stl.assets import asset_path, default_dynamics_path, default_skills_path
from torchrl_stl.cli import main
from torchrl_stl.files import check_sha256
from torchrl_stl.modules import SkillLibrary, VFSDynamics
from torchrl_stl.modules.dynamics import DynamicsCheckpointError
from torchrl_stl.modules.skills import SkillCheckpointError


def _perturb_weights(path, key="state_dict"):
    """Rewrites a checkpoint with one weight changed: it still loads, but is not the file that was saved."""
    data = torch.load(path, map_location="cpu", weights_only=False)
    name = next(k for k, v in data[key].items() if torch.is_floating_point(v))
    data[key][name] = data[key][name] + 1.0
    torch.save(data, path)


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_shipped_default_assets_record_their_digests():
    for folder, name in ((default_skills_path(), "skills.pt"), (default_dynamics_path(), "dynamics.pt")):
        recorded = json.loads((folder / "manifest.json").read_text())["sha256"]
        assert recorded[name] == _sha(folder / name)


def test_a_changed_skill_file_is_refused_by_name(tmp_path):
    shutil.copytree(default_skills_path(), tmp_path / "s")
    SkillLibrary.load(tmp_path / "s")  # the copy loads
    _perturb_weights(tmp_path / "s" / "skills.pt")
    with pytest.raises(SkillCheckpointError, match=r"skills\.pt: its bytes differ from the SHA-256"):
        SkillLibrary.load(tmp_path / "s")


def test_a_changed_dynamics_file_is_refused_by_name(tmp_path):
    shutil.copytree(default_dynamics_path(), tmp_path / "d")
    VFSDynamics.load(tmp_path / "d")
    _perturb_weights(tmp_path / "d" / "dynamics.pt")
    with pytest.raises(DynamicsCheckpointError, match=r"dynamics\.pt: its bytes differ"):
        VFSDynamics.load(tmp_path / "d")


def test_a_changed_ltl2action_policy_is_refused(tmp_path):
    from torchrl_stl.baselines.ltl2action import load_ltl2action

    shutil.copytree(asset_path("zones", "ltl2action"), tmp_path / "p")
    load_ltl2action(tmp_path / "p")
    _perturb_weights(tmp_path / "p" / "policy.pt")
    with pytest.raises(ValueError, match=r"policy\.pt: its bytes differ"):
        load_ltl2action(tmp_path / "p")


def test_plan_with_changed_skills_is_one_line_exit_2(tmp_path, capsys):
    shutil.copytree(default_skills_path(), tmp_path / "s")
    _perturb_weights(tmp_path / "s" / "skills.pt")
    code = main(["plan", "F[0,3] (red > 0.9)", "--skills", str(tmp_path / "s"), "--candidates", "4",
                 "--horizon", "4", "--tau", "5"])
    out, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "its bytes differ from the SHA-256" in err, err
    assert "robustness" not in out


def test_a_listed_file_that_is_gone_is_left_to_its_loader(tmp_path):
    """An optional file (a dynamics model's errors.pt) may be removed on purpose; a required one is
    refused by its loader, which names it."""
    (tmp_path / "a.pt").write_bytes(b"x")
    check_sha256(tmp_path, {"sha256": {"a.pt": _sha(tmp_path / "a.pt"), "b.pt": "0" * 64}}, ValueError)
    with pytest.raises(ValueError, match=r"a\.pt: its bytes differ"):
        check_sha256(tmp_path, {"sha256": {"a.pt": "0" * 64}}, ValueError)


def test_unlisted_files_and_manifests_without_digests_are_not_checked(tmp_path):
    (tmp_path / "a.pt").write_bytes(b"x")
    check_sha256(tmp_path, {}, ValueError)  # saved before manifests carried digests
    check_sha256(tmp_path, {"sha256": {}}, ValueError)
    with pytest.raises(ValueError, match="not a mapping"):
        check_sha256(tmp_path, {"sha256": ["a.pt"]}, ValueError)


def test_saving_records_the_digest_that_loading_checks(tmp_path):
    lib = SkillLibrary.load(default_skills_path())
    lib.save(tmp_path / "s")
    recorded = json.loads((tmp_path / "s" / "manifest.json").read_text())["sha256"]
    assert recorded == {"skills.pt": _sha(tmp_path / "s" / "skills.pt")}
    SkillLibrary.load(tmp_path / "s")
