"""The fused DDPG update (``torcs_lab.agent.fast_update``) and the soft target update call
torch functions that are not public API. A torch upgrade may rename or drop them; this test
names the function and the place to change, instead of a silent fallback or an obscure
error deep in training.
"""

from __future__ import annotations

import pytest
import torch

import torcs_lab.agent.ddpg as ddpg_module
import torcs_lab.agent.fast_update as fast_update_module

# (how it is reached, the module of ours that uses it)
PRIVATE_TORCH_API = [
    ("torch._fused_adam_", fast_update_module),
    ("torch._foreach_lerp_", ddpg_module),
    ("torch.ops.aten.threshold_backward", fast_update_module),
    ("torch.ops.aten.tanh_backward", fast_update_module),
    ("torch.ops.aten.elu_backward", fast_update_module),
    ("torch.ops.aten.native_layer_norm", fast_update_module),
    ("torch.ops.aten.native_layer_norm_backward", fast_update_module),
]


def _resolve(dotted: str) -> object:
    obj: object = torch
    for part in dotted.split(".")[1:]:
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize(("name", "user"), PRIVATE_TORCH_API, ids=[n for n, _ in PRIVATE_TORCH_API])
def test_private_torch_api_is_there(name: str, user: object) -> None:
    try:
        fn = _resolve(name)
    except (AttributeError, RuntimeError) as e:
        pytest.fail(f"torch {torch.__version__} has no {name} ({e}); {user.__file__} "  # type: ignore[attr-defined]
                    "uses it: port the fused update to the new name, or use the autograd "
                    "reference update (update_impl='autograd') until then")
    assert callable(fn), f"{name} is no longer callable in torch {torch.__version__}"


def test_the_list_is_complete() -> None:
    """Every private torch name our agent code uses is in the list above."""
    import re
    from pathlib import Path

    used: set[str] = set()
    for mod in (ddpg_module, fast_update_module):
        text = Path(mod.__file__).read_text()  # type: ignore[arg-type]
        used |= set(re.findall(r"torch\._[a-z_]+", text))
        used |= {f"torch.ops.aten.{m}" for m in re.findall(r"_aten\.([a-z_]+)", text)}
    assert used == {n for n, _ in PRIVATE_TORCH_API}


def test_fused_adam_kernel_runs_without_fallback() -> None:
    """``FlatAdam`` falls back to a slower formula if the kernel raises; it must not here."""
    p = torch.zeros(10)
    opt = fast_update_module.FlatAdam(p, torch.ones(10), torch.zeros(10), lr=0.1, tau=0.5)
    opt.step()
    assert opt.uses_fused_kernel, "torch._fused_adam_ failed on this build: FlatAdam fell back"
    assert torch.allclose(p, torch.full((10,), -0.1), atol=1e-6)  # Adam's first step: -lr
