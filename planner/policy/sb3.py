"""The §4.3.3 networks plugged into stable-baselines3's SAC, and the Table 4.1 hyper-parameters.

SB3 builds an actor and a critic from one ``features_extractor_class``; the thesis's actor (ConvLSTM +
location LSTM) and critic (3D convs, with the action entering a separate location branch) differ, so this
policy overrides ``make_actor`` / ``make_critic``: the actor gets ``ActorFeatures`` and SB3's own mean/log-std
heads (``net_arch=[]``); the critic is ``BranchCritic``, whose Q-heads take the action in their location
branch instead of SB3's plain concat-MLP. What SB3 still imposes: the twin Q-heads share one frame encoder
(SB3's ContinuousCritic shares its features extractor), and log-std is clipped to [−20, 2] by SB3.
"""

from __future__ import annotations

from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import Actor, MultiInputPolicy

from planner.policy.networks import ActorEncoder, CriticFrameEncoder, QHead

# Table 4.1 (buffer: 10⁶ requested, capped by the trainer to what fits the memory budget)
TABLE_4_1: dict[str, Any] = {"batch_size": 8, "learning_rate": 5e-4, "ent_coef": 0.2, "target_update_interval": 20,
                             "buffer_size": 1_000_000, "tau": 0.01, "gamma": 0.99}


def _memory_dim(space: spaces.Dict) -> int:
    return int(space["memory"].shape[0]) if "memory" in space.spaces else 0


def _frames_size(space: spaces.Dict) -> tuple[int, int]:
    t, h, _ = space["frames"].shape
    return t, h


class ActorFeatures(BaseFeaturesExtractor):
    def __init__(self, observation_space: spaces.Dict, convlstm_hidden: int = 4) -> None:
        super().__init__(observation_space, ActorEncoder.out_dim)
        _, size = _frames_size(observation_space)
        self.net = ActorEncoder(size, convlstm_hidden, _memory_dim(observation_space))

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        # frames already /255 by SB3's preprocess_obs
        return self.net(obs["frames"], obs["locations"], obs.get("memory"))


class CriticFeatures(BaseFeaturesExtractor):
    """Frame code (128) followed by the flattened locations; BranchCritic splits them again."""

    def __init__(self, observation_space: spaces.Dict) -> None:
        t, size = _frames_size(observation_space)
        # the memory vector joins the locations in the Q-heads' location branch
        self.loc_dim = int(observation_space["locations"].shape[0] * observation_space["locations"].shape[1]
                           + _memory_dim(observation_space))
        super().__init__(observation_space, CriticFrameEncoder.out_dim + self.loc_dim)
        self.net = CriticFrameEncoder(t, size)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        parts = [self.net(obs["frames"]), obs["locations"].flatten(1)]
        if "memory" in obs:
            parts.append(obs["memory"])
        return torch.cat(parts, dim=1)


class BranchCritic(ContinuousCritic):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        loc_dim = self.features_extractor.loc_dim
        act_dim = int(self.action_space.shape[0])
        for i in range(self.n_critics):  # replace SB3's concat-MLPs with the thesis's branch heads
            delattr(self, f"qf{i}")
        self.q_networks = []
        for i in range(self.n_critics):
            head = QHead(loc_dim + act_dim)
            self.add_module(f"qf{i}", head)
            self.q_networks.append(head)

    def _split(self, obs: Any, actions: torch.Tensor, grad: bool) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.set_grad_enabled(grad):
            feats = self.extract_features(obs, self.features_extractor)
        code, loc = feats[:, :CriticFrameEncoder.out_dim], feats[:, CriticFrameEncoder.out_dim:]
        return code, torch.cat([loc, actions], dim=1)

    def forward(self, obs: Any, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        code, la = self._split(obs, actions, not self.share_features_extractor)
        return tuple(q(code, la) for q in self.q_networks)

    def q1_forward(self, obs: Any, actions: torch.Tensor) -> torch.Tensor:
        code, la = self._split(obs, actions, False)
        return self.q_networks[0](code, la)


class ThesisSACPolicy(MultiInputPolicy):
    """SB3 SAC policy with the §4.3.3 actor and critic (``policy_kwargs`` need nothing extra)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("net_arch", {"pi": [], "qf": []})
        kwargs["share_features_extractor"] = False
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> Actor:
        kw = self.actor_kwargs.copy()
        fe = features_extractor or ActorFeatures(self.observation_space).to(self.device)
        kw.update(features_extractor=fe, features_dim=fe.features_dim, net_arch=[])
        return Actor(**kw).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> ContinuousCritic:
        kw = self.critic_kwargs.copy()
        fe = CriticFeatures(self.observation_space).to(self.device)
        kw.update(features_extractor=fe, features_dim=fe.features_dim, net_arch=[])
        return BranchCritic(**kw).to(self.device)
