"""A flow law's attention: its analytic weights applied to the frames, where the agents get SHAP.

A law is a few lines of flow arithmetic, so what drives its command needs no estimate: the
gradient of its drive (``CentringLaw.drive``: the change of target velocity a frame asks
for, before limits) with respect to each pixel is the law's weight there, and gradient × input
is the share of the command each pixel makes (exact for the law's linear parts, the
first-order share for its ratios). The result has the keys of an agent's SHAP job, so
``bee-sitl analyse`` maps, measures and draws laws and agents alike; a law has no SHAP
background, so its expected value is 0 and additivity does not apply (0).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bee_sitl.attention.engine import attention_map, attribution_shares


def weights(law: Any, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """∂drive/∂obs, (N, 2, C, H, W): each frame's weight on every pixel and channel; and the
    drive itself, (N, 2), from the same forward pass."""
    import torch

    x = torch.as_tensor(np.ascontiguousarray(frames, np.float32)).requires_grad_(True)
    drive = law.drive(x)
    out = []
    for o in range(drive.shape[1]):  # a frame's drive depends on that frame only
        (g,) = torch.autograd.grad(drive[:, o].sum(), x, retain_graph=o + 1 < drive.shape[1])
        out.append(g.numpy())
    return np.stack(out, axis=1), drive.detach().numpy()


def law_job(spec: str, frames: np.ndarray, sigma: float) -> dict[str, Any]:
    """What ``attention.agents`` keeps of an agent's explanation, for a law."""
    from bee_sitl.learning.actors import load_actor

    grad, outputs = weights(load_actor(spec).net, frames)
    sv = grad * frames[:, None]  # gradient x input
    return {"map": attention_map(sv, sigma), "expected_value": np.zeros(2, np.float32),
            "outputs": outputs, "additivity_error": 0.0, **attribution_shares(sv, floor=1e-30)}
