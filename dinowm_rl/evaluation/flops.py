"""FLOPs of a piece of work as ``torch.utils.flop_counter`` counts them (matmuls, convolutions,
attention), including the fused CPU attention kernel that the counter does not know.

Used by ``benchmarks/plan_speed.py`` (FLOPs per plan) and ``recipes/planner_comparison.py``
(planning FLOPs per episode).
"""
from __future__ import annotations

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry, register_flop_formula, sdpa_backward_flop_count, sdpa_flop_count

# FlopCounterMode knows the CUDA fused-attention ops but not the CPU ones (forward and backward):
# count them the same way.
if not hasattr(torch.ops.aten._scaled_dot_product_flash_attention_for_cpu, "_dinowm_flops"):
    @register_flop_formula(torch.ops.aten._scaled_dot_product_flash_attention_for_cpu, get_raw=True)
    def _cpu_flash_attention_flops(query, key, value, *args, out_val=None, **kwargs):
        return sdpa_flop_count(query.shape, key.shape, value.shape)

    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu._dinowm_flops = True

if not hasattr(torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward, "_dinowm_flops"):
    @register_flop_formula(torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward, get_raw=True)
    def _cpu_flash_attention_backward_flops(grad_out, query, key, value, *args, out_val=None, **kwargs):
        return sdpa_backward_flop_count(grad_out.shape, query.shape, key.shape, value.shape)

    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward._dinowm_flops = True


class FlopCount(TorchDispatchMode):
    """FlopCounterMode's counting (its formula registry, composite ops decomposed) without its module
    tracker, which fails on modules run under no_grad with inputs that require grad (gd's last scoring)."""

    def __init__(self):
        super().__init__()
        self.total = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        formula = flop_registry.get(func._overloadpacket)
        if formula is None and func is not torch.ops.prim.device.default:
            with self:
                out = func.decompose(*args, **kwargs)
            if out is not NotImplemented:
                return out
        out = func(*args, **kwargs)
        if formula is not None:
            self.total += formula(*args, **kwargs, out_val=out)
        return out


def count_flops(fn) -> int:
    """FLOPs of ``fn()``.

    Examples:
        >>> a = torch.randn(4, 8)
        >>> count_flops(lambda: a @ torch.randn(8, 3))  # 2 * 4 * 8 * 3
        192
    """
    with FlopCount() as counter:
        fn()
    return counter.total
