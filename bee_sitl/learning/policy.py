"""The paper's network as a stable-baselines3 features extractor and heads.

(MaxPool 4×4 only at 320×240) → Conv 16 ch 5×5 stride 3 → ReLU → MaxPool 2×2 → flatten,
shared by a policy head [64] Tanh → linear(2) and a value head [64] Tanh → linear(1).
Only nn modules, each used once and none in place, so shap.DeepExplainer can attribute
through every layer exactly.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

PAPER_INPUT_POOL_HEIGHT = 240  # the paper pooled 240×320 down to 60×80 before the conv


class PaperCNN(BaseFeaturesExtractor):
    """Conv 16×5×5/3 → ReLU → MaxPool 2 → Flatten (with the 4×4 input pool at 240 rows)."""

    def __init__(self, observation_space: gym.spaces.Box, input_pool: bool | None = None) -> None:
        c, h, w = observation_space.shape
        if input_pool is None:
            input_pool = h >= PAPER_INPUT_POOL_HEIGHT
        layers: list[nn.Module] = [nn.MaxPool2d(4)] if input_pool else []
        layers += [nn.Conv2d(c, 16, kernel_size=5, stride=3), nn.ReLU(), nn.MaxPool2d(2),
                   nn.Flatten()]
        net = nn.Sequential(*layers)
        with torch.no_grad():
            n = net(torch.zeros(1, c, h, w)).shape[1]
        super().__init__(observation_space, features_dim=n)
        self.net = net

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        # Channels-last: the conv's output then stays channels-last, where this torch's CPU
        # max-pool is several times faster than on NCHW (benchmarks/train.py); same values.
        return self.net(observations.contiguous(memory_format=torch.channels_last))


def policy_kwargs() -> dict[str, Any]:
    """SB3 PPO policy_kwargs for the paper's architecture."""
    return {
        "features_extractor_class": PaperCNN,
        "net_arch": {"pi": [64], "vf": [64]},
        "activation_fn": nn.Tanh,
        "share_features_extractor": True,
        "normalize_images": False,
    }


class MeanAction(nn.Module):
    """obs → deterministic (mean) action of an SB3 ActorCriticPolicy, as one nn graph.

    What SHAP explains and what the onboard process runs: the Gaussian's mean, before the
    env's clipping to [-1, 1].
    """

    def __init__(self, policy: Any) -> None:
        super().__init__()
        self.features = policy.features_extractor
        self.body = policy.mlp_extractor.policy_net
        self.head = policy.action_net

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(self.features(obs)))
