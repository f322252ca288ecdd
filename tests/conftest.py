import os

import matplotlib
import pytest
import torch
from hypothesis import Phase, settings

matplotlib.use("Agg")
torch.set_num_threads(1)

# One fixed, deterministic profile locally and in CI (issue 17): the examples are drawn from a
# seed derived from each test, not from a random one, and no example database is read or written,
# so a failing case fails again on every machine and every run (and a mutation run's verdicts do
# not depend on luck). HYPOTHESIS_PROFILE=explore draws fresh random examples, to look for new
# failures by hand.
settings.register_profile("deterministic", deadline=None, print_blob=True, derandomize=True, database=None)
# tools/mutation.py: the same examples, but a failure is not shrunk (only pass / fail counts there)
settings.register_profile("mutation", parent=settings.get_profile("deterministic"),
                          phases=[Phase.explicit, Phase.reuse, Phase.generate])
settings.register_profile("explore", deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))


@pytest.fixture(autouse=True)
def _one_thread():
    """Each test starts on one torch thread: the CLI sets a command's own count for the process
    (``train-skills`` and ``train-dynamics`` use their configs' ``threads``)."""
    torch.set_num_threads(1)
    yield


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    """An untrained LTL2Action policy folder (the LTL2Action tests' policy)."""
    from torchrl_stl.envs import ZoneEnv
    from torchrl_stl.ltl import LTLVocabulary
    from torchrl_stl.modules.ltl2action import make_ltl2action_modules
    from torchrl_stl.recipes.train_ltl2action import save_ltl2action

    folder = tmp_path_factory.mktemp("l2a")
    base = ZoneEnv([1])
    meta = {"props": list(base.colors), "max_props": 13, "max_nodes": 32, "obs_dim": base.obs_dim, "action_dim": 2,
            "encoder": "rgcn", "impl": "scatter", "env": {}, "sampler": "until"}
    torch.manual_seed(0)
    av, _, _ = make_ltl2action_modules(base.obs_dim, LTLVocabulary(base.colors).size, base.action_spec_unbatched)
    save_ltl2action(folder, av, meta, {"frames": 0, "status": "untrained (test)"})
    return folder
