"""Single-view sparse autoencoder (SAE) and multi-view VAE of thesis §2.3.1–2.3.2: views → 64³ occupancy.

Reading of the thesis's VAE where its text is ambiguous (docs/voxel.md lists each choice):
- the 10 views are stacked as a depth axis, input (B, 1, 10, 32, 32), so the "3×3" kernels are 3×3×3 and
  the 1×3×3 max-pool pools within views only; convolutions are unpadded (Keras' default "valid");
- "the vector is reshaped to the target grid size" cannot mean 128 numbers → 64³ directly: a dense layer maps
  the 128-D sample to a coarse grid (``seed_channels`` × 8³) and the three 3×3×3 transposed convolutions
  (128, 64, 1 channels) each upsample ×2 (stride 2), 8³ → 16³ → 32³ → 64³, sigmoid on the last;
- loss = mean BCE over voxels (eq. 2.3) + ``kl_weight`` × KL to N(0, 1) (eq. 2.4, the usual ½Σ(σ²+μ²−log σ²−1)
  form, summed over features, averaged over the batch); the thesis gives no weight, and at weight 1 a sum over
  128 features swamps a per-voxel mean BCE (posterior collapse), so ``kl_weight`` = 1e-4.
The SAE (architecture not given in the thesis) encodes one 32×32 view with a small 2D CNN into a sigmoid code
with a KL sparsity penalty (the classic sparse-autoencoder regulariser) and decodes with the same decoder shape,
narrower (64/32/1) so it trains on this CPU.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

GRID = 64
VIEW = 32
N_VIEWS = 10
LATENT = 128


class VoxelDecoder(nn.Module):
    """latent (B, L) → occupancy probability (B, 64, 64, 64)."""

    def __init__(self, latent: int = LATENT, channels: tuple[int, int] = (128, 64), seed_channels: int = 32,
                 grid: int = GRID) -> None:
        super().__init__()
        if grid % 8:
            raise ValueError(f"grid must be a multiple of 8, got {grid}")
        self.seed_channels, self.seed = seed_channels, grid // 8
        self.fc = nn.Linear(latent, seed_channels * self.seed ** 3)
        c1, c2 = channels
        # output_padding=1 makes each stride-2, k=3, pad=1 transposed conv exactly double the size
        self.up1 = nn.ConvTranspose3d(seed_channels, c1, 3, stride=2, padding=1, output_padding=1)
        self.up2 = nn.ConvTranspose3d(c1, c2, 3, stride=2, padding=1, output_padding=1)
        self.up3 = nn.ConvTranspose3d(c2, 1, 3, stride=2, padding=1, output_padding=1)
        # start at the typical occupancy (~8%) rather than 50%: saves the first epochs of a short CPU budget
        nn.init.constant_(self.up3.bias, -2.5)

    def logits(self, z: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.fc(z)).view(-1, self.seed_channels, self.seed, self.seed, self.seed)
        x = F.relu(self.up1(x))
        x = F.relu(self.up2(x))
        return self.up3(x).squeeze(1)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(z))


class MultiViewVAE(nn.Module):
    """(B, 10, 32, 32) grayscale views in [0, 1] → (probabilities (B, 64³), mu, logvar)."""

    def __init__(self, n_views: int = N_VIEWS, latent: int = LATENT, grid: int = GRID) -> None:
        super().__init__()
        self.n_views, self.grid = n_views, grid
        self.conv1 = nn.Conv3d(1, 64, 3)
        self.bn1 = nn.BatchNorm3d(64)
        self.conv2 = nn.Conv3d(64, 32, 3)
        self.pool = nn.MaxPool3d((1, 3, 3))
        self.conv3 = nn.Conv3d(32, 32, 3)
        d, h = n_views - 6, ((VIEW - 4) // 3) - 2  # three valid convs on the view axis; pool ÷3 in-plane
        if d < 1:
            raise ValueError(f"need at least 7 views for three 3×3×3 valid convolutions, got {n_views}")
        self.flat = 32 * d * h * h
        self.mu = nn.Linear(self.flat, latent)
        self.logvar = nn.Linear(self.flat, latent)
        self.decoder = VoxelDecoder(latent, (128, 64), 32, grid)

    def encode(self, views: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = views.unsqueeze(1)
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.conv2(x))
        x = self.pool(x)
        x = F.relu(self.conv3(x)).flatten(1)
        return self.mu(x), self.logvar(x)

    def forward(self, views: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        mu, logvar = self.encode(views)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if self.training else mu
        return self.decoder.logits(z), mu, logvar


class SingleViewSAE(nn.Module):
    """(B, 32, 32) one view → (occupancy logits (B, 64³), sigmoid code (B, L))."""

    def __init__(self, latent: int = LATENT, grid: int = GRID) -> None:
        super().__init__()
        self.grid = grid
        self.enc = nn.Sequential(
            nn.Conv2d(1, 32, 3, stride=2, padding=1), nn.BatchNorm2d(32), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.BatchNorm2d(64), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(), nn.Linear(64 * 4 * 4, latent),
        )
        self.decoder = VoxelDecoder(latent, (64, 32), 16, grid)

    def forward(self, view: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        code = torch.sigmoid(self.enc(view.unsqueeze(1)))
        return self.decoder.logits(code), code


def vae_loss(logits: torch.Tensor, target: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor,
             kl_weight: float = 1e-4, pos_weight: float = 1.0) -> tuple[torch.Tensor, dict[str, float]]:
    """BCE (eq. 2.3, mean over voxels) + kl_weight × KL(q(z|x) ‖ N(0, I)) (eq. 2.4, summed over features)."""
    pw = torch.tensor(pos_weight, dtype=logits.dtype)
    bce = F.binary_cross_entropy_with_logits(logits, target, pos_weight=pw)
    kl = 0.5 * torch.mean(torch.sum(logvar.exp() + mu ** 2 - logvar - 1.0, dim=1))
    return bce + kl_weight * kl, {"bce": bce.item(), "kl": kl.item()}


def sae_loss(logits: torch.Tensor, target: torch.Tensor, code: torch.Tensor, rho: float = 0.05,
             sparsity_weight: float = 1e-3, pos_weight: float = 1.0) -> tuple[torch.Tensor, dict[str, float]]:
    """BCE + sparsity_weight × Σ KL(ρ ‖ ρ̂_j), ρ̂_j the mean activation of code unit j over the batch."""
    pw = torch.tensor(pos_weight, dtype=logits.dtype)
    bce = F.binary_cross_entropy_with_logits(logits, target, pos_weight=pw)
    rho_hat = code.mean(0).clamp(1e-6, 1 - 1e-6)
    kl = torch.sum(rho * torch.log(rho / rho_hat) + (1 - rho) * torch.log((1 - rho) / (1 - rho_hat)))
    return bce + sparsity_weight * kl, {"bce": bce.item(), "sparsity": kl.item()}


def iou(prob: torch.Tensor | object, target: torch.Tensor | object, theta: float = 0.5) -> float | list:
    """Eq. 2.7 read as the standard voxel IoU |P ∩ Y| / |P ∪ Y| (the printed denominator, Σ I(p>θ) + I(y),
    would be the Dice-style sum; 3D-R2N2's Table-2.1 numbers are intersection over union)."""
    import numpy as np

    p = np.asarray(prob) > theta
    y = np.asarray(target) > 0.5
    axes = tuple(range(p.ndim - 3, p.ndim))
    inter = np.logical_and(p, y).sum(axis=axes)
    union = np.logical_or(p, y).sum(axis=axes)
    out = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    return float(out) if out.ndim == 0 else out.tolist()
