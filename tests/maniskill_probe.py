"""Whether SAPIEN can simulate here: the ManiSkill test modules' shared skip mark (probed once per session)."""

import functools

import pytest


@functools.lru_cache(maxsize=None)
def vulkan_error() -> str | None:
    """``None`` if a ManiSkill env builds and resets, else the error (SAPIEN needs a Vulkan device)."""
    try:
        from torchrl_stl.envs.maniskill import make_maniskill_env

        env = make_maniskill_env(1)
        env.reset(seed=0)
        env.close()
    except Exception as e:  # SAPIEN raises RuntimeError without a usable Vulkan device
        return f"{type(e).__name__}: {e}"
    return None


def requires_vulkan():
    """A ``pytestmark`` that skips the module, with the reason, where :func:`vulkan_error` is set."""
    err = vulkan_error()
    return pytest.mark.skipif(err is not None, reason=f"no usable Vulkan device for SAPIEN ({err}); "
                                                      "run .ci/install-vulkan.sh as root")
