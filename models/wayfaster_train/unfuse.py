"""Weights back from an exported model: fine-tuning can start from an ``.onnx`` file when its
PyTorch checkpoint is gone.

The exporter (which traces ``export_form.py``'s rewrite of the network, whose tensors
``export_form.training_tensors`` renames and reshapes back) folds each BatchNorm into the convolution before it: the file holds ``P.weight``
(the folded kernel) and ``P.weight_bias`` (the folded bias) for a convolution ``P`` that had a
BatchNorm, and ``P.weight`` / ``P.bias`` as they were for one that had none. :func:`load_onnx`
puts the folded kernel back into ``P`` and makes its BatchNorm an exact "add the bias" in eval
mode. That alone would change the network in training mode, where a BatchNorm divides by its
batch's statistics, so :func:`match_batch_norm` then measures each BatchNorm's input statistics
(mean m, variance v per channel) over a few batches and sets running (m, v), weight √(v + ε)
and bias m + b: the eval-mode function is unchanged, and in training mode a batch with those
statistics also passes through unchanged.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

import torch
from torch import nn

_BN = nn.modules.batchnorm._BatchNorm


def conv_batch_norms(net: nn.Module) -> dict[str, str]:
    """Each convolution's name → the name of the BatchNorm that follows it (the next
    BatchNorm registered after it with as many features, before any other convolution)."""
    out, pending = {}, None
    for name, m in net.named_modules():
        if isinstance(m, nn.modules.conv._ConvNd):
            pending = (name, m.out_channels)
        elif isinstance(m, _BN) and pending is not None and pending[1] == m.num_features:
            out[pending[0]] = name
            pending = None
    return out


@torch.no_grad()
def load_onnx(net: nn.Module, path: Path) -> int:
    """Loads the weights of the exported model at ``path`` into ``net`` (built with the same
    config); returns the tensors loaded. Raises ValueError naming what does not fit."""
    import onnx
    from onnx import numpy_helper

    from .export_form import training_tensors

    inits = {i.name: numpy_helper.to_array(i).copy() for i in onnx.load(str(path)).graph.initializer}
    inits = training_tensors(inits, net)
    modules = dict(net.named_modules())
    params = dict(net.named_parameters())
    buffers = dict(net.named_buffers())
    bn_of = conv_batch_norms(net)
    loaded, missing = 0, []

    def put(target: torch.Tensor, name: str, value) -> None:
        v = torch.as_tensor(value, dtype=target.dtype)
        if tuple(v.shape) != tuple(target.shape):
            raise ValueError(f"{path}: {name} has shape {tuple(v.shape)}, the network wants {tuple(target.shape)}")
        target.copy_(v)

    for name, p in params.items():
        owner = name.rsplit(".", 1)[0]
        if owner in bn_of.values():
            continue  # set from the folded bias below
        if name in inits:
            put(p, name, inits[name])
            loaded += 1
        else:
            missing.append(name)
    for conv, bn_name in bn_of.items():
        bias = inits.get(f"{conv}.weight_bias")
        if bias is None:
            missing.append(f"{conv}.weight_bias")
            continue
        bn = modules[bn_name]
        put(bn.bias, f"{conv}.weight_bias", bias)
        bn.running_mean.zero_()
        bn.running_var.fill_(1.0)
        bn.weight.fill_(float(torch.sqrt(torch.tensor(1.0 + bn.eps))))
        loaded += 1
    for name, b in buffers.items():
        if name in inits and tuple(inits[name].shape) == tuple(b.shape):
            put(b, name, inits[name])
    if missing:
        raise ValueError(f"{path}: not an export of this network ({len(missing)} tensors missing, e.g. {missing[0]})")
    return loaded


@torch.no_grad()
def match_batch_norm(net: nn.Module, batches: Iterable, run: Callable[[nn.Module, object], object]) -> int:
    """Sets every BatchNorm (as :func:`load_onnx` left it) so that training mode sees what eval
    mode computes: running statistics from ``run(net, batch)`` over ``batches`` in eval mode,
    weight √(v + ε) and bias m + b. Returns the batches used."""
    bns = [m for m in net.modules() if isinstance(m, _BN)]
    sums: dict[int, list] = {id(m): [0.0, 0.0, 0] for m in bns}

    def hook(m, args):
        x = args[0].detach().double()
        dims = [d for d in range(x.dim()) if d != 1]
        s = sums[id(m)]
        s[0] = s[0] + x.sum(dims)
        s[1] = s[1] + (x * x).sum(dims)
        s[2] += x.numel() // x.shape[1]

    handles = [m.register_forward_pre_hook(hook) for m in bns]
    was_training = net.training
    net.eval()
    n = 0
    try:
        for batch in batches:
            run(net, batch)
            n += 1
    finally:
        for h in handles:
            h.remove()
        net.train(was_training)
    if n == 0:
        raise ValueError("no batches to measure the BatchNorm statistics on")
    for m in bns:
        s0, s1, count = sums[id(m)]
        mean = s0 / count
        var = (s1 / count - mean * mean).clamp_min(0.0)
        # Eval mode before: x/√(1+ε)·√(1+ε) + b; after: (x − m)/√(v+ε)·√(v+ε) + m + b.
        m.bias.add_(mean.to(m.bias.dtype))
        m.weight.copy_(torch.sqrt(var + m.eps).to(m.weight.dtype))
        m.running_mean.copy_(mean.to(m.running_mean.dtype))
        m.running_var.copy_(var.to(m.running_var.dtype))
    return n
