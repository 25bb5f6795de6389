"""UNets over RGB-D: one logit per pixel = P(non-navigable) before the sigmoid.

Two architectures, chosen by name (``ARCHS``):

- ``unet-small`` (default, ~0.5 M parameters): four levels of 16/32/64/160
  channels, sized to train at >= 200 samples/s at 96x72 on two CPU cores.
- ``unet-resnet18``: the paper's UNet with a ResNet-18 encoder (He et al. 2016;
  the decoder of segmentation-models-pytorch's ``Unet``), written in plain torch
  and trained from scratch on 4 input channels.

Both take ``(N, 4, H, W)`` float32 = r, g, b in [0, 1] and depth in metres,
normalise it with per-channel statistics held as buffers (so they travel with
the weights in every checkpoint), pad it to a multiple of the network's stride
and crop the logits back, so any input size works.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from l2m.errors import L2MError

from .spec import ARCHS, DEFAULT_ARCH, IN_CHANNELS



class ModelError(L2MError, ValueError):
    """Root exception of ``l2m.models``: an unknown architecture, a bad input or checkpoint."""


def conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    """3x3 convolution, batch norm, ReLU: the building block of both decoders."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class UNetSmall(nn.Module):
    """A four-level UNet, 16/32/64/160 channels, max-pool down, additive skips up.

    Shaped for CPU training speed: one convolution per side at full resolution
    (full-resolution layers dominate the memory traffic), the width at 1/8
    resolution where it is cheap, and LinkNet-style skips (a 1x1 convolution
    to the skip's width, nearest upsampling, a sum) instead of concatenation
    and transposed convolutions, whose backward passes cost as much as the
    convolutions themselves.
    """

    stride = 8  # three 2x poolings: the input is padded to a multiple of 8 px

    def __init__(self, widths: tuple[int, int, int, int] = (16, 32, 64, 160)) -> None:
        super().__init__()
        c0, c1, c2, c3 = widths
        self.enc0 = conv_bn_relu(IN_CHANNELS, c0)
        self.enc1 = nn.Sequential(conv_bn_relu(c0, c1), conv_bn_relu(c1, c1))
        self.enc2 = nn.Sequential(conv_bn_relu(c1, c2), conv_bn_relu(c2, c2))
        self.enc3 = nn.Sequential(conv_bn_relu(c2, c3), conv_bn_relu(c3, c3))
        self.lat2 = nn.Conv2d(c3, c2, 1)
        self.lat1 = nn.Conv2d(c2, c1, 1)
        self.lat0 = nn.Conv2d(c1, c0, 1)
        self.dec2 = nn.Sequential(conv_bn_relu(c2, c2), conv_bn_relu(c2, c2))
        self.dec1 = nn.Sequential(conv_bn_relu(c1, c1), conv_bn_relu(c1, c1))
        self.dec0 = conv_bn_relu(c0, c0)
        self.head = nn.Conv2d(c0, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e0 = self.enc0(x)  # (N, c0, H, W)
        e1 = self.enc1(F.max_pool2d(e0, 2))  # (N, c1, H/2, W/2)
        e2 = self.enc2(F.max_pool2d(e1, 2))  # (N, c2, H/4, W/4)
        e3 = self.enc3(F.max_pool2d(e2, 2))  # (N, c3, H/8, W/8)
        d2 = self.dec2(up2(self.lat2(e3)) + e2)  # (N, c2, H/4, W/4)
        d1 = self.dec1(up2(self.lat1(d2)) + e1)  # (N, c1, H/2, W/2)
        d0 = self.dec0(up2(self.lat0(d1)) + e0)  # (N, c0, H, W)
        return self.head(d0)  # (N, 1, H, W)


def up2(x: torch.Tensor) -> torch.Tensor:
    """Double the spatial size (nearest: its backward is far cheaper on CPU than bilinear's)."""
    return F.interpolate(x, scale_factor=2, mode="nearest")


class BasicBlock(nn.Module):
    """ResNet's two-convolution residual block (He et al. 2016, Fig. 2)."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = F.relu(self.bn1(self.conv1(x)), inplace=True)
        out = self.bn2(self.conv2(out))
        return F.relu(out + identity, inplace=True)


class UNetResNet18(nn.Module):
    """UNet with a ResNet-18 encoder (strides 2..32) and a 256/128/64/32/16 decoder."""

    stride = 32  # five 2x downsamplings

    def __init__(self) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(IN_CHANNELS, 64, 7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(64),
            nn.ReLU(inplace=True),
        )  # stride 2
        self.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))  # stride 4 (after max-pool)
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))  # stride 8
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 2), BasicBlock(256, 256))  # stride 16
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 2), BasicBlock(512, 512))  # stride 32
        skips = (256, 128, 64, 64, 0)
        decoder = (256, 128, 64, 32, 16)
        cins = (512,) + decoder[:-1]
        self.decoder = nn.ModuleList(
            nn.Sequential(conv_bn_relu(cin + skip, cout), conv_bn_relu(cout, cout))
            for cin, skip, cout in zip(cins, skips, decoder)
        )
        self.head = nn.Conv2d(decoder[-1], 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s2 = self.stem(x)  # (N, 64, H/2, W/2)
        s4 = self.layer1(F.max_pool2d(s2, 3, stride=2, padding=1))  # (N, 64, H/4, W/4)
        s8 = self.layer2(s4)  # (N, 128, H/8, W/8)
        s16 = self.layer3(s8)  # (N, 256, H/16, W/16)
        d = self.layer4(s16)  # (N, 512, H/32, W/32)
        for block, skip in zip(self.decoder, (s16, s8, s4, s2, None)):
            d = F.interpolate(d, scale_factor=2, mode="nearest")
            d = block(d if skip is None else torch.cat([d, skip], 1))
        return self.head(d)  # (N, 1, H, W)


class RGBDNet(nn.Module):
    """What every caller holds: normalise, pad to the body's stride, run the body, crop.

    ``arch`` names the body; ``input_mean`` / ``input_std`` are the per-channel
    input statistics (buffers, so they are saved with the weights).
    """

    def __init__(self, arch: str, body: nn.Module, mean: torch.Tensor | None = None, std: torch.Tensor | None = None) -> None:
        super().__init__()
        self.arch = arch
        self.body = body
        self.register_buffer("input_mean", torch.zeros(1, IN_CHANNELS, 1, 1))
        self.register_buffer("input_std", torch.ones(1, IN_CHANNELS, 1, 1))
        if mean is not None or std is not None:
            self.set_normalisation(torch.zeros(IN_CHANNELS) if mean is None else mean, torch.ones(IN_CHANNELS) if std is None else std)

    def set_normalisation(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Store the per-channel input statistics (computed on the training set)."""
        mean = torch.as_tensor(mean, dtype=torch.float32).flatten()
        std = torch.as_tensor(std, dtype=torch.float32).flatten()
        if mean.numel() != IN_CHANNELS or std.numel() != IN_CHANNELS or not bool((std > 0).all()):
            raise ModelError(f"normalisation needs {IN_CHANNELS} means and {IN_CHANNELS} positive stds")
        self.input_mean.copy_(mean.view(1, IN_CHANNELS, 1, 1))
        self.input_std.copy_(std.view(1, IN_CHANNELS, 1, 1))

    def forward(self, rgbd: torch.Tensor) -> torch.Tensor:
        """``(N, 4, H, W)`` RGB-D -> ``(N, 1, H, W)`` logits of P(non-navigable)."""
        if rgbd.dim() != 4 or rgbd.shape[1] != IN_CHANNELS:
            raise ModelError(f"expected input (N, {IN_CHANNELS}, H, W), got {tuple(rgbd.shape)}")
        h, w = rgbd.shape[-2:]
        x = (rgbd - self.input_mean) / self.input_std
        stride = self.body.stride
        pad_h, pad_w = (-h) % stride, (-w) % stride
        if pad_h or pad_w:
            # Zero after normalisation = the training mean: the least surprising border.
            x = F.pad(x, (0, pad_w, 0, pad_h))
        return self.body(x)[..., :h, :w]


def build_model(arch: str = DEFAULT_ARCH, mean: torch.Tensor | None = None, std: torch.Tensor | None = None) -> RGBDNet:
    """Build an untrained network by architecture name (one of ``ARCHS``)."""
    bodies = {"unet-small": UNetSmall, "unet-resnet18": UNetResNet18}
    if arch not in bodies:
        raise ModelError(f"unknown architecture {arch!r}; choose one of {', '.join(ARCHS)}")
    return RGBDNet(arch, bodies[arch](), mean=mean, std=std)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
