"""BatchNorm statistics over every process of a DDP run (``runtime.sync_batchnorm``).

With one or two images per GPU, a BatchNorm layer's batch statistics are noisy and differ from those
of one process with the combined batch. ``synchronise_batchnorm`` swaps every BatchNorm layer for one
whose training-mode mean and variance are taken over the global batch: torch's ``SyncBatchNorm`` on
CUDA, ``GlobalBatchNorm`` on other devices (torch's runs on accelerators only; gloo runs on CPU). Both
keep the parameter and buffer names, so checkpoints load either way, and both behave like BatchNorm
in eval mode and in a run of one process.
"""

from __future__ import annotations

import torch
import torch.distributed as dist
import torch.distributed.nn.functional as dist_autograd
from torch import Tensor, nn
from torch.nn.modules.batchnorm import _BatchNorm


def _distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


class GlobalBatchNorm(_BatchNorm):
    """BatchNorm over the batch of all processes, through differentiable all-reduces (any device, any backend).

    Two passes, as one process computes them: the global mean, then the global mean squared deviation
    from it. The backward of each all-reduce sums the gradients of every process's loss, as the gradient
    of the combined batch has them.
    """

    def _check_input_dim(self, input: Tensor) -> None:
        if input.dim() < 2:
            raise ValueError(f"GlobalBatchNorm expects [N, C, ...] input, got {input.dim()} dimensions")

    def forward(self, input: Tensor) -> Tensor:
        if not (self.training and _distributed()):
            return super().forward(input)
        self._check_input_dim(input)
        x = input.float()  # [N, C, ...]
        dims = [0, *range(2, x.dim())]
        shape = [1, -1] + [1] * (x.dim() - 2)
        count = x.new_tensor([x.numel() / x.shape[1]])
        sums = dist_autograd.all_reduce(torch.cat([x.sum(dims), count]))  # [C + 1]: every process's sums
        total = sums[-1]
        mean = sums[:-1] / total
        centred = x - mean.view(shape)
        var = dist_autograd.all_reduce((centred * centred).sum(dims)) / total  # biased, as normalisation uses
        if self.track_running_stats and self.running_mean is not None and self.running_var is not None:
            self._update_running(mean.detach(), var.detach() * total / (total - 1).clamp(min=1))
        out = centred * torch.rsqrt(var + self.eps).view(shape)
        if self.affine:
            out = out * self.weight.view(shape) + self.bias.view(shape)
        return out.to(input.dtype)

    @torch.no_grad()
    def _update_running(self, mean: Tensor, unbiased_var: Tensor) -> None:
        """BatchNorm's update: an exponential average by ``momentum``, a cumulative one when it is None."""
        assert self.num_batches_tracked is not None
        self.num_batches_tracked.add_(1)
        factor = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
        self.running_mean.lerp_(mean.to(self.running_mean.dtype), factor)
        self.running_var.lerp_(unbiased_var.to(self.running_var.dtype), factor)


def _global_copy(layer: _BatchNorm) -> GlobalBatchNorm:
    """A GlobalBatchNorm holding ``layer``'s own parameters and buffers (the same tensors, not copies)."""
    swapped = GlobalBatchNorm(layer.num_features, layer.eps, layer.momentum, layer.affine, layer.track_running_stats)
    for name, param in layer.named_parameters(recurse=False):
        setattr(swapped, name, param)
    for name, buffer in layer.named_buffers(recurse=False):
        setattr(swapped, name, buffer)
    swapped.train(layer.training)
    return swapped


def _swap_children(module: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, _BatchNorm) and not isinstance(child, (GlobalBatchNorm, nn.SyncBatchNorm)):
            module.add_module(name, _global_copy(child))
        else:
            _swap_children(child)


def synchronise_batchnorm(module: nn.Module, device: torch.device) -> nn.Module:
    """``module`` with every BatchNorm layer synchronised over the process group (call before DDP wraps it)."""
    if device.type == "cuda":
        return nn.SyncBatchNorm.convert_sync_batchnorm(module)
    if isinstance(module, _BatchNorm) and not isinstance(module, GlobalBatchNorm):
        return _global_copy(module)
    _swap_children(module)
    return module
