"""The env contract and its registry: validation, lookup by name and by entry point, and the
one-line errors (exit code 2 on the CLI) for what is unknown or malformed."""

import json
import textwrap

import pytest
import torch
from tensordict import TensorDict

from torchrl_stl.cli import main
from torchrl_stl.envs import (
    EnvContract,
    EnvContractError,
    ZoneEnv,
    contract_of,
    env_names,
    env_reference,
    get_env,
    register_env,
    unregister_env,
)
from torchrl_stl.errors import UserError
from torchrl_stl.modules import SkillLibrary


def _make(batch, *, seed, device="cpu"):
    return ZoneEnv([batch], goal=None, max_steps=None, seed=seed)


def toy(**changes):
    kw = dict(name="toy", regions=("a", "b"), make_env=_make, region_signal="inside")
    kw.update(changes)
    return EnvContract(**kw)


@pytest.fixture
def cleanup():
    yield
    for name in ("toy", "toy2", "entry_toy"):
        unregister_env(name)


def test_builtins_are_registered_and_their_regions_are_the_colours():
    assert env_names()[:2] == ["zones", "maniskill"]
    assert get_env("zones").regions == ("black", "red", "white", "yellow")
    assert get_env("maniskill").regions == ("red", "green", "yellow", "blue")
    assert get_env("maniskill").settings["on_reach"] == "hold" and get_env("zones").settings["tau"] == 100


@pytest.mark.parametrize("changes, words", [
    (dict(name=""), "name"), (dict(regions=()), "regions"), (dict(regions=("a", "a")), "regions"),
    (dict(regions="ab"), "regions"), (dict(make_env=3), "make_env"), (dict(region_signal=None), "region_signal"),
    (dict(region_signal=3), "region_signal"), (dict(hold_action=3), "hold_action"),
    (dict(defaults={"taus": 3}), "unknown settings"), (dict(defaults={"on_reach": "stay"}), "on_reach"),
    (dict(defaults={"on_reach": "hold"}), "hold_action"), (dict(skill_algo="sac"), "skill_algo"),
])
def test_a_malformed_contract_is_a_one_line_user_error(changes, words):
    with pytest.raises(EnvContractError, match=words) as e:
        toy(**changes)
    assert isinstance(e.value, UserError) and "\n" not in str(e.value)


def test_register_lookup_and_duplicates(cleanup):
    c = toy()
    register_env(c)
    assert get_env("toy") is c and get_env(c) is c and env_reference(c) == "toy"
    with pytest.raises(EnvContractError, match="registered already"):
        register_env(toy())
    register_env(toy(regions=("a", "b", "c")), overwrite=True)
    assert get_env("toy").regions == ("a", "b", "c")
    with pytest.raises(EnvContractError, match="':'"):
        register_env(toy(), name="a:b")
    register_env(lambda: toy(name="toy2"), name="toy2")  # built when first asked for
    assert get_env("toy2").name == "toy2"
    with pytest.raises(EnvContractError, match="unknown env 'nope'; registered: zones, maniskill"):
        get_env("nope")
    with pytest.raises(EnvContractError, match="not registered"):
        env_reference(toy(name="loose"))


def test_entry_points(tmp_path, monkeypatch, cleanup):
    (tmp_path / "my_envs.py").write_text(textwrap.dedent("""
        from torchrl_stl.envs import EnvContract, ZoneEnv

        def make(batch, *, seed, device="cpu"):
            return ZoneEnv([batch], goal=None, max_steps=None, seed=seed)

        contract = EnvContract("entry_toy", ("black", "red", "white", "yellow"), make_env=make,
                               region_signal="inside")
        def factory():
            return contract
        not_a_contract = 3
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    c = get_env("my_envs:contract")
    assert c.name == "entry_toy" and get_env("my_envs:factory") is c
    assert env_reference("my_envs:contract") == "my_envs:contract" and env_reference(c) == "my_envs:contract"
    for text, words in (("my_envs:nothing", "no attribute"), ("no_such_module:contract", "cannot import"),
                        ("my_envs:not_a_contract", "not an EnvContract"), (":x", "package.module:attribute")):
        with pytest.raises(EnvContractError, match=words):
            get_env(text)


def test_the_signal_is_checked_and_bool_becomes_plus_minus_one():
    c = toy()
    td = TensorDict(inside=torch.tensor([[True, False]]), batch_size=[1])
    assert c.signal(td).tolist() == [[1.0, -1.0]]
    assert c.signal(td, torch.tensor([1])).tolist() == [[-1.0]]
    with pytest.raises(EnvContractError, match="gave 3 regions"):
        c.signal(TensorDict(inside=torch.zeros(1, 3, dtype=torch.bool), batch_size=[1]))
    with pytest.raises(EnvContractError, match="bool or floating"):
        c.signal(TensorDict(inside=torch.zeros(1, 2, dtype=torch.long), batch_size=[1]))
    with pytest.raises(EnvContractError, match="no region named 'c'"):
        c.indices_of(["a", "c"])
    with pytest.raises(EnvContractError, match=r"batch size \(3,\), expected \(2,\)"):
        toy(make_env=lambda batch, *, seed, device="cpu": _make(3, seed=seed)).make(2, seed=0)


def test_skills_must_say_or_be_told_their_env():
    lib = SkillLibrary(("black", "red", "white", "yellow"), 45)
    with pytest.raises(EnvContractError, match="do not say which env"):
        contract_of(lib)
    assert contract_of(lib, "zones").name == "zones"
    lib.meta["env_name"] = "gone_env"
    with pytest.raises(EnvContractError, match="trained on env 'gone_env', which is not available here"):
        contract_of(lib)
    lib.meta["env_name"] = "maniskill"  # its goals are not the maniskill discs
    with pytest.raises(EnvContractError, match="no region named 'black'"):
        contract_of(lib)


def test_cli_unknown_env_is_one_line_exit_2(capsys):
    assert main(["plan", "F[0,2] (red > 0.9)", "--env", "nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "unknown env 'nope'" in err and "zones, maniskill" in err
    assert main(["evaluate", "--env", "no_such_module:contract"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "cannot import 'no_such_module'" in err


def test_cli_help_lists_the_registered_envs(capsys):
    assert main(["plan", "--help"]) == 0
    out = capsys.readouterr().out
    assert "zones | maniskill" in " ".join(out.split())


def test_skills_whose_env_is_not_registered_are_one_line_exit_2(tmp_path, capsys):
    lib = SkillLibrary(("black", "red", "white", "yellow"), 45)
    lib.meta["env_name"] = "someone_elses_env"
    lib.save(tmp_path / "skills")
    assert main(["plan", "F[0,2] (red > 0.9)", "--skills", str(tmp_path / "skills")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "someone_elses_env" in err and "not available here" in err
    man = json.loads((tmp_path / "skills" / "manifest.json").read_text())
    assert man["meta"]["env_name"] == "someone_elses_env"
