"""Actor and critic networks of thesis §4.3.3.

Actor (observation → features): a 3-layer ConvLSTM over the 5-frame window → three 3×3 conv2d (32, 32, 3
channels) each with BatchNorm + ReLU → FC 256 → FC 128; location branch: a 3-layer LSTM (hidden 128) over the 5
locations → FC 128 → FC 128; concat → FC 128. SB3's Actor then adds the mean and log-std heads (3 each).

Critic: the frame window as a 1-channel 3D volume (time × H × W) through 3D convs with BatchNorm3d + ReLU →
FC 128 → FC 128 (shared by the twin Q-heads, as SB3's ContinuousCritic shares its extractor); per Q-head:
locations + action → FC 64 → FC 128; concat with the frame code → FC 128 → scalar Q (the thesis prints a
3-wide output; SAC's Q is a scalar).

Unstated in the thesis and chosen here: ConvLSTM hidden channels (4 per layer: CPU training cost), strides (2, 2, 1 in the conv
stack and (1, 2, 2) in the 3D convs, to keep the FC layers small), ReLU after every FC layer.
"""

from __future__ import annotations

import torch
from torch import nn


class ConvLSTMCell(nn.Module):
    """One ConvLSTM cell (Shi et al. 2015): torch has no convolutional LSTM, so it is written here."""

    def __init__(self, in_ch: int, hidden: int, kernel: int = 3) -> None:
        super().__init__()
        self.hidden = hidden
        self.gates = nn.Conv2d(in_ch + hidden, 4 * hidden, kernel, padding=kernel // 2)

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]
                ) -> tuple[torch.Tensor, torch.Tensor]:
        h, c = state
        i, f, o, g = torch.chunk(self.gates(torch.cat([x, h], dim=1)), 4, dim=1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, c


class ConvLSTM(nn.Module):
    """Stacked ConvLSTM over a (B, T, C, H, W) sequence; returns the last layer's final hidden state."""

    def __init__(self, in_ch: int, hidden: int = 8, layers: int = 3) -> None:
        super().__init__()
        self.cells = nn.ModuleList(ConvLSTMCell(in_ch if i == 0 else hidden, hidden) for i in range(layers))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, _, h, w = x.shape
        states = [(x.new_zeros(b, c.hidden, h, w), x.new_zeros(b, c.hidden, h, w)) for c in self.cells]
        for k in range(t):
            inp = x[:, k]
            for j, cell in enumerate(self.cells):
                states[j] = cell(inp, states[j])
                inp = states[j][0]
        return states[-1][0]


def _conv_bn(in_ch: int, out_ch: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1), nn.BatchNorm2d(out_ch), nn.ReLU())


class ActorEncoder(nn.Module):
    """frames (B, T, H, W) in [0, 1], locations (B, T, 3) → 128-d state code."""

    out_dim = 128

    def __init__(self, frame_size: int, hidden: int = 4, memory_dim: int = 0) -> None:
        super().__init__()
        self.memory_dim = int(memory_dim)
        self.convlstm = ConvLSTM(1, hidden, 3)
        self.convs = nn.Sequential(_conv_bn(hidden, 32, 2), _conv_bn(32, 32, 2), _conv_bn(32, 3, 1))
        side = (frame_size + 3) // 4
        self.obs_fc = nn.Sequential(nn.Flatten(), nn.Linear(3 * side * side, 256), nn.ReLU(),
                                    nn.Linear(256, 128), nn.ReLU())
        self.loc_lstm = nn.LSTM(3, 128, num_layers=3, batch_first=True)
        self.loc_fc = nn.Sequential(nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU())
        if self.memory_dim:  # the mission memory (planner.policy.memory): every view so far, not just the window
            self.mem_fc = nn.Sequential(nn.Linear(self.memory_dim, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU())
        self.joint = nn.Sequential(nn.Linear(256 + (128 if self.memory_dim else 0), 128), nn.ReLU())

    def forward(self, frames: torch.Tensor, locations: torch.Tensor,
                memory: torch.Tensor | None = None) -> torch.Tensor:
        o = self.obs_fc(self.convs(self.convlstm(frames.unsqueeze(2))))
        seq, _ = self.loc_lstm(locations)
        loc = self.loc_fc(seq[:, -1])
        parts = [o, loc] + ([self.mem_fc(memory)] if self.memory_dim else [])
        return self.joint(torch.cat(parts, dim=1))


class CriticFrameEncoder(nn.Module):
    """frames (B, T, H, W) in [0, 1] → 128-d code through 3D convs over (time, H, W)."""

    out_dim = 128

    def __init__(self, n_frames: int, frame_size: int) -> None:
        super().__init__()

        def c3(i: int, o: int, stride: tuple[int, int, int]) -> nn.Sequential:
            return nn.Sequential(nn.Conv3d(i, o, 3, stride=stride, padding=1), nn.BatchNorm3d(o), nn.ReLU())

        self.convs = nn.Sequential(c3(1, 16, (1, 2, 2)), c3(16, 32, (1, 2, 2)), c3(32, 8, (2, 2, 2)))
        with torch.no_grad():
            n = self.convs(torch.zeros(1, 1, n_frames, frame_size, frame_size)).numel()
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(n, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU())

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.fc(self.convs(frames.unsqueeze(1)))


class QHead(nn.Module):
    """(frame code 128, locations+action) → scalar Q: loc+action → FC 64 → FC 128; concat → FC 128 → 1."""

    def __init__(self, loc_action_dim: int) -> None:
        super().__init__()
        self.loc = nn.Sequential(nn.Linear(loc_action_dim, 64), nn.ReLU(), nn.Linear(64, 128), nn.ReLU())
        self.out = nn.Sequential(nn.Linear(256, 128), nn.ReLU(), nn.Linear(128, 1))

    def forward(self, frame_code: torch.Tensor, loc_action: torch.Tensor) -> torch.Tensor:
        return self.out(torch.cat([frame_code, self.loc(loc_action)], dim=1))
