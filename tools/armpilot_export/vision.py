"""The VAE-GAN's picture networks: the ``Encoder`` shared with the controller (its mean
is the bundle's ``encoder.onnx``, through ``EncoderMean``) and the ``Generator`` (training only).
Their sizes and options are ``Config``'s."""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import Config

KP_START_SHARPNESS = 10.0  # the keypoints' softmax temperature at initialisation (learnt)


# --------------------------------------------------------------------------- encoder


class Encoder(nn.Module):
    """conv 4x4/2 3->16 (leaky ReLU 0.2), then 16->32, 32->64, 64->128 each with
    BatchNorm and leaky ReLU; flatten (128*8*8 = 8192); linear heads to mean / logvar.

    ``cfg.coord_conv``: the first convolution reads 5 channels, the picture's and each
    pixel's x, y (a constant buffer, not in the state). ``cfg.keypoints`` K: the second
    stage's maps also go through ``expected_xy``, and the mean is the head's
    ``latent_size - 2K`` values followed by those 2K."""

    def __init__(self, cfg: Config = Config()):
        super().__init__()
        layers: list[nn.Module] = []
        cin = 5 if cfg.coord_conv else 3
        if cfg.coord_conv:
            self.register_buffer("coords", _grid(cfg.image_size).T.reshape(1, 2, cfg.image_size, cfg.image_size),
                                 persistent=False)
        for i, cout in enumerate(cfg.conv_channels):
            layers.append(nn.Conv2d(cin, cout, 4, stride=2, padding=1, bias=(i == 0)))
            if i > 0:
                layers.append(nn.BatchNorm2d(cout))
            layers.append(nn.LeakyReLU(0.2))
            cin = cout
        self.conv = nn.Sequential(*layers)
        self.keypoints = cfg.keypoints
        if cfg.keypoints:
            side = cfg.image_size // 2 ** Config.KEYPOINT_STAGE
            self.kp = nn.Conv2d(cfg.conv_channels[Config.KEYPOINT_STAGE - 1], cfg.keypoints, 1)
            # the softmax's sharpness, learnt (log scale); it starts sharp (x10), where a
            # flat softmax would leave every keypoint in the middle, moving with nothing
            self.kp_log_temp = nn.Parameter(torch.full((1,), math.log(KP_START_SHARPNESS)))
            self.register_buffer("kp_grid", _grid(side), persistent=False)
        # with keypoints, the latent's last 2K values are theirs: the mean head gives the rest
        self.mean = nn.Linear(cfg.conv_out, cfg.latent_size - 2 * cfg.keypoints)
        self.logvar = nn.Linear(cfg.conv_out, cfg.latent_size)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = image
        if hasattr(self, "coords"):
            x = torch.cat([x, self.coords.expand(x.shape[0], -1, -1, -1).to(x)], dim=1)
        kp = None
        stage = 0
        for m in self.conv:
            x = m(x)
            if isinstance(m, nn.LeakyReLU):
                stage += 1
                if stage == Config.KEYPOINT_STAGE and self.keypoints:
                    kp = self.expected_xy(x)
        x = torch.flatten(x, 1)
        mean = self.mean(x) if kp is None else torch.cat([self.mean(x), kp], dim=1)
        return mean, self.logvar(x)

    def expected_xy(self, maps: torch.Tensor) -> torch.Tensor:
        """Each keypoint map's softmax over its pixels, and the expected x, y under it:
        (batch, 2K), x then y per keypoint, -1..1 across the picture."""
        k = self.kp(maps)
        n, kk, h, w = k.shape
        logits = k.reshape(n, kk, h * w) * torch.exp(self.kp_log_temp)
        xy = torch.matmul(torch.softmax(logits, dim=-1), self.kp_grid.to(k))  # (n, K, 2)
        return xy.reshape(n, 2 * kk)

    @staticmethod
    def sample(mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        """Reparameterised z ~ q(z|x) (training only; the runtime uses the mean)."""
        return mean + torch.randn_like(mean) * torch.exp(0.5 * logvar)


def _grid(side: int) -> torch.Tensor:
    """(side*side, 2): each pixel's x and y, -1..1 at the pixel centres, row by row."""
    t = (torch.arange(side, dtype=torch.float32) + 0.5) / side * 2.0 - 1.0
    y, x = torch.meshgrid(t, t, indexing="ij")
    return torch.stack([x.reshape(-1), y.reshape(-1)], dim=1)


class EncoderMean(nn.Module):
    """Export wrapper: image -> latent mean only."""

    def __init__(self, encoder: Encoder):
        super().__init__()
        self.encoder = encoder

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.encoder(image)[0]


# --------------------------------------------------------------------------- generator


class Generator(nn.Module):
    """VAE-GAN decoder: latent -> 128x128 image in [-1, 1] (mirror of the encoder)."""

    def __init__(self, cfg: Config = Config()):
        super().__init__()
        ch = list(cfg.conv_channels)[::-1]  # 128, 64, 32, 16
        self.side = cfg.image_size // (2 ** len(ch))
        self.ch0 = ch[0] * 2
        self.fc = nn.Sequential(
            nn.Linear(cfg.latent_size, self.ch0 * self.side * self.side, bias=False),
            nn.BatchNorm1d(self.ch0 * self.side * self.side),
            nn.ReLU(),
        )
        layers: list[nn.Module] = []
        cin = self.ch0
        for cout in ch:
            layers += [
                nn.ConvTranspose2d(cin, cout, 4, stride=2, padding=1, bias=False),
                nn.BatchNorm2d(cout),
                nn.ReLU(),
            ]
            cin = cout
        layers += [nn.Conv2d(cin, 3, 3, padding=1), nn.Tanh()]
        self.deconv = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        x = self.fc(z).view(z.shape[0], self.ch0, self.side, self.side)
        return self.deconv(x)
