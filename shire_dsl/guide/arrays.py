"""numpy views of rollout tensors, for the bookkeeping trust does once per rollout.

That bookkeeping is a few dozen operations on arrays of a rollout's length, where each torch
call would cost several times its arithmetic; so it runs in numpy on the CPU, whatever device
the rollout's tensors are on.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


def as_numpy(x: torch.Tensor | np.ndarray, dtype: Any = None) -> np.ndarray:
    """A CPU numpy view (or copy, where it must move or convert) of a rollout tensor."""
    if isinstance(x, torch.Tensor):
        x = x.detach()
        if x.device.type != "cpu":
            x = x.cpu()
        x = x.numpy()
    return x if dtype is None else x.astype(dtype, copy=False)
