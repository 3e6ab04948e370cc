"""The TriTex network: residual blocks, Sin3DM's triplane-aware UNet, and the colour MLP.

Planes travel through the network as one tensor (B, 3, C, R, R) in `tritex.model.triplane`'s layout:
plane k = PLANE_AXES[k] is an image whose width runs along its first axis and height along its
second, so XY is (C, y, x), XZ is (C, z, x) and YZ is (C, z, y).

    feature triplane (3, Cin, R, R)
      -> `res_blocks` per-plane residual blocks (the first maps Cin -> C)
      -> triplane-aware UNet (1x1 in, full-res level, 2x pooled level, bilinear up, skip concat,
         GroupNorm + SiLU, zero-initialised output conv) -> (3, out_channels, R, R)
    colour at a 3D point = ColorMLP(triplane.sample(planes, point))   (3 * out_channels -> RGB)

`head: source_point` keeps the network and the MLP but returns the query point plus the MLP's 3
values, unsquashed: the point of the source (its normalized frame) the query point corresponds to. Its colour is then the
source's own texel at the closest source surface point (`tritex.transfer.network_field.network_field`), so the
result is copied, not regressed, and stays as sharp as the source.

The zero-initialised convs make every residual branch and the UNet output start at zero, which
keeps the first steps at a high learning rate stable.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from math import gcd

import torch
import torch.nn as nn
import torch.nn.functional as F

from tritex.model import triplane
from tritex.config.settings import CPU
from tritex.config.settings import Model as ModelSection
from tritex.model.heads import HEADS, Head
from tritex.model.triplane import DEFAULT_PE_FREQUENCIES, pe_channels


@dataclass
class ModelConfig:
    """Everything needed to rebuild the network; stored in checkpoints.

    The `model` config keys take their defaults from the settings tree (cpu preset);
    `in_channels`, `res_blocks`, `pe_frequencies` and `padding_mode` are structural.
    """

    in_channels: int  # 2 D + P of the projected feature triplane
    channels: int = CPU.model.channels  # C after the residual blocks
    out_channels: int = CPU.model.out_channels  # per plane, fed to the colour MLP
    unet_channels: tuple[int, int] = CPU.model.unet_channels  # full-res level, half-res level
    groups: int = CPU.model.groups  # GroupNorm groups; must divide every internal channel count
    res_blocks: int = 6
    mlp_hidden: int = CPU.model.mlp_hidden
    pe_frequencies: int = DEFAULT_PE_FREQUENCIES  # of the input triplane, to check what it was built with
    padding_mode: str = "border"  # of `triplane.sample` in `query`
    head: str = CPU.model.head  # what `query` returns at a point: a name of `tritex.model.heads.HEADS`

    def __post_init__(self):
        self.unet_channels = tuple(int(c) for c in self.unet_channels)
        for name in ("in_channels", "channels", "out_channels", "groups", "res_blocks", "mlp_hidden"):
            if int(getattr(self, name)) < (0 if name == "res_blocks" else 1):
                raise ValueError(f"ModelConfig.{name} must be positive, got {getattr(self, name)}")
        if len(self.unet_channels) != 2:
            raise ValueError(f"ModelConfig.unet_channels must be two widths, got {self.unet_channels}")
        p = pe_channels(self.pe_frequencies)
        if self.in_channels < p or (self.in_channels - p) % 2:
            raise ValueError(
                f"ModelConfig.in_channels = {self.in_channels} is not 2 D + {p} "
                f"(pe_frequencies = {self.pe_frequencies})"
            )
        c0, c1 = self.unet_channels
        for what, c in (("channels", self.channels), ("unet_channels[0]", c0), ("unet_channels[1]", c1)):
            check_groups(c, self.groups, f"ModelConfig.{what}")
        if self.head not in HEADS:
            raise ValueError(f"ModelConfig.head must be one of {', '.join(HEADS)}, got {self.head!r}")
        if self.padding_mode not in ("zeros", "border"):
            raise ValueError(f"ModelConfig.padding_mode must be 'zeros' or 'border', got {self.padding_mode!r}")

    @property
    def feature_dims(self) -> int:
        """D, the per-vertex feature width the network expects."""
        return (self.in_channels - pe_channels(self.pe_frequencies)) // 2

    def to_dict(self) -> dict:
        d = asdict(self)
        d["unet_channels"] = list(self.unet_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        return cls(**d)

    @classmethod
    def from_section(cls, section: ModelSection, in_channels: int, pe_frequencies: int = DEFAULT_PE_FREQUENCIES) -> "ModelConfig":
        """The network of a settings-tree `model` section."""
        return cls(in_channels, channels=section.channels, out_channels=section.out_channels,
                   unet_channels=section.unet_channels, groups=section.groups, mlp_hidden=section.mlp_hidden,
                   pe_frequencies=pe_frequencies, head=section.head)


def check_groups(channels: int, groups: int, what: str = "channels") -> None:
    if groups < 1 or channels % groups:
        raise ValueError(f"GroupNorm: {what} = {channels} is not divisible by groups = {groups}")


# ---------------------------------------------------------------------------------------------
# per-plane building blocks (planes as (B, 3, C, H, W))


class PlaneNorm(nn.Module):
    """GroupNorm applied to each plane separately (statistics never mix planes)."""

    def __init__(self, channels: int, groups: int):
        super().__init__()
        check_groups(channels, groups)
        self.norm = nn.GroupNorm(groups, channels)

    def forward(self, x):
        b, p, c, h, w = x.shape
        return self.norm(x.reshape(b * p, c, h, w)).reshape(b, p, c, h, w)


def _conv(cin, cout, k, zero_init):
    conv = nn.Conv2d(cin, cout, k, padding=k // 2)
    if zero_init:
        nn.init.zeros_(conv.weight)
        nn.init.zeros_(conv.bias)
    return conv


def _grouped_conv(convs: nn.ModuleList, x):
    """The three planes' own convs as one grouped conv: (B, 3, Cin, R, R) -> (B, 3, Cout, R, R).

    The same as stacking `convs[k](x[:, k])` (the parameters stay one Conv2d per plane, so
    checkpoints are unchanged), in one kernel instead of three plus a stack: on the CPU, with bf16,
    half the time of a step's convs.
    """
    b, p, c, h, w = x.shape
    first = convs[0]
    weight = torch.cat([conv.weight for conv in convs])
    bias = torch.cat([conv.bias for conv in convs])
    y = F.conv2d(x.reshape(b, p * c, h, w), weight, bias, padding=first.padding, groups=p)
    return y.view(b, p, -1, *y.shape[-2:])


class PlaneConv(nn.Module):
    """One 2D conv per plane; a plane sees only itself."""

    def __init__(self, cin: int, cout: int, kernel_size: int = 3, zero_init: bool = False):
        super().__init__()
        self.convs = nn.ModuleList(_conv(cin, cout, kernel_size, zero_init) for _ in range(3))

    def forward(self, x):
        return _grouped_conv(self.convs, x)


def axis_context(x):
    """For each plane, the other two planes averaged along the axis it lacks, broadcast onto it.

    x: (B, 3, C, R, R) with XY = (C, y, x), XZ = (C, z, x), YZ = (C, z, y).
    Returns three (B, 2C, R, R) tensors:
      XY(x, y) <- [mean_z XZ (a function of x, along W), mean_z YZ (a function of y, along H)]
      XZ(x, z) <- [mean_y XY (a function of x, along W), mean_y YZ (a function of z, along H)]
      YZ(y, z) <- [mean_x XY (a function of y, along W), mean_x XZ (a function of z, along H)]
    """
    xy, xz, yz = x[:, 0], x[:, 1], x[:, 2]
    shape = xy.shape
    for name, plane in (("XZ", xz), ("YZ", yz)):
        if plane.shape != shape:
            raise ValueError(
                f"triplane-aware conv needs equal square planes, XY {tuple(shape)} vs {name} {tuple(plane.shape)}"
            )
    x_from_xz = xz.mean(dim=-2, keepdim=True)  # (C, 1, x)
    y_from_yz = yz.mean(dim=-2, keepdim=True).transpose(-1, -2)  # (C, y, 1)
    x_from_xy = xy.mean(dim=-2, keepdim=True)  # (C, 1, x)
    z_from_yz = yz.mean(dim=-1, keepdim=True)  # (C, z, 1)
    y_from_xy = xy.mean(dim=-1, keepdim=True).transpose(-1, -2)  # (C, 1, y)
    z_from_xz = xz.mean(dim=-1, keepdim=True)  # (C, z, 1)
    return (
        torch.cat([x_from_xz.expand(shape), y_from_yz.expand(shape)], dim=1),
        torch.cat([x_from_xy.expand(shape), z_from_yz.expand(shape)], dim=1),
        torch.cat([y_from_xy.expand(shape), z_from_xz.expand(shape)], dim=1),
    )


class TriplaneConv(nn.Module):
    """Sin3DM's triplane-aware conv: each plane's own conv sees it plus the others' axis means."""

    def __init__(self, cin: int, cout: int, kernel_size: int = 3, zero_init: bool = False):
        super().__init__()
        self.convs = nn.ModuleList(_conv(3 * cin, cout, kernel_size, zero_init) for _ in range(3))

    def forward(self, x):
        return _grouped_conv(self.convs, torch.cat([x, torch.stack(axis_context(x), dim=1)], dim=2))


class ResBlock(nn.Module):
    """Norm -> SiLU -> conv -> Norm -> SiLU -> zero-init conv, plus a (1x1 when widths differ) skip.

    `conv` is PlaneConv (the feature-reduction blocks) or TriplaneConv (inside the UNet).
    """

    def __init__(self, cin: int, cout: int, groups: int, conv=PlaneConv, in_groups: int | None = None):
        super().__init__()
        self.norm1 = PlaneNorm(cin, groups if in_groups is None else in_groups)
        self.conv1 = conv(cin, cout, 3)
        self.norm2 = PlaneNorm(cout, groups)
        self.conv2 = conv(cout, cout, 3, zero_init=True)
        self.skip = nn.Identity() if cin == cout else PlaneConv(cin, cout, 1)

    def forward(self, x):
        h = self.conv1(F.silu(self.norm1(x)))
        h = self.conv2(F.silu(self.norm2(h)))
        return self.skip(x) + h


def _pool(x):
    b, p, c, h, w = x.shape
    y = F.avg_pool2d(x.reshape(b * p, c, h, w), 2)
    return y.reshape(b, p, c, *y.shape[-2:])


def _upsample(x, size):
    b, p, c, h, w = x.shape
    y = F.interpolate(x.reshape(b * p, c, h, w), size=size, mode="bilinear", align_corners=False)
    return y.reshape(b, p, c, *size)


class TriplaneUNet(nn.Module):
    """Sin3DM's small triplane UNet: two levels of triplane-aware residual blocks."""

    def __init__(self, cin: int, cout: int, channels: tuple[int, int], groups: int):
        super().__init__()
        c0, c1 = channels
        check_groups(c0 + c1, groups, "UNet skip concat channels")
        self.inp = PlaneConv(cin, c0, 1)
        self.enc0 = ResBlock(c0, c0, groups, conv=TriplaneConv)
        self.enc1 = ResBlock(c0, c1, groups, conv=TriplaneConv)
        self.dec0 = ResBlock(c1 + c0, c0, groups, conv=TriplaneConv)
        self.out_norm = PlaneNorm(c0, groups)
        self.out = TriplaneConv(c0, cout, 3, zero_init=True)

    def forward(self, x):
        h0 = self.enc0(self.inp(x))
        h1 = self.enc1(_pool(h0))
        h = self.dec0(torch.cat([_upsample(h1, h0.shape[-2:]), h0], dim=2))
        return self.out(F.silu(self.out_norm(h)))


class ColorMLP(nn.Module):
    """Sampled triplane features (3 * out_channels) -> hidden -> 3 raw values, which the head turns
    into its output (`tritex.model.heads.Head.output`)."""

    def __init__(self, in_features: int, hidden: int, head: Head):
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden)
        self.fc2 = nn.Linear(hidden, 3)
        head.init_last_layer(self.fc2)

    def forward(self, x):
        return self.fc2(F.silu(self.fc1(x)))


class TriTexNet(nn.Module):
    """Feature triplane -> colour triplane; `query` turns the colour triplane into RGB at points."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        blocks = []
        cin = cfg.in_channels
        for i in range(cfg.res_blocks):
            # The raw input width 2D + P is set by the data, not the config: its first norm uses
            # the largest group count <= groups that divides it.
            in_groups = gcd(cin, cfg.groups) if i == 0 else None
            blocks.append(ResBlock(cin, cfg.channels, cfg.groups, conv=PlaneConv, in_groups=in_groups))
            cin = cfg.channels
        self.blocks = nn.Sequential(*blocks)
        self.unet = TriplaneUNet(cin, cfg.out_channels, cfg.unet_channels, cfg.groups)
        self.head = HEADS[cfg.head]
        self.mlp = ColorMLP(3 * cfg.out_channels, cfg.mlp_hidden, self.head)

    def forward(self, feature_triplane):
        """(3, Cin, R, R) -> (3, out_channels, R, R); batched (B, 3, Cin, R, R) -> (B, 3, out, R, R)."""
        x = feature_triplane
        batched = x.dim() == 5
        if not batched:
            x = x.unsqueeze(0)
        if x.dim() != 5 or x.shape[1] != 3 or x.shape[2] != self.cfg.in_channels:
            raise ValueError(
                f"expected a (3, {self.cfg.in_channels}, R, R) triplane, got {tuple(feature_triplane.shape)}"
            )
        if x.shape[-1] != x.shape[-2]:
            raise ValueError(f"planes must be square, got {tuple(x.shape[-2:])}")
        out = self.unet(self.blocks(x))
        return out if batched else out[0]

    def query(self, planes, points):
        """The head at 3D points: planes (3, out, R, R) and points (N, 3) -> (N, 3) (batched alike):
        RGB in [0, 1] (colour head) or points in the source's normalized frame (source-point head).

        The source-point head predicts an offset from the query point: a target of the category
        shares its source's orientation and normalized frame, so "the same place" is the prior
        (the nearest-point map), and the network learns where and how far the source part lies
        elsewhere. Its zero-initialised last layer starts it at that prior.
        """
        return self.head.output(self.mlp(triplane.sample(planes, points, padding_mode=self.cfg.padding_mode)), points)


def param_groups(model: TriTexNet, lr_network: float = CPU.train.lr_network, lr_mlp: float = CPU.train.lr_mlp) -> list[dict]:
    """Adam parameter groups: the triplane network at `lr_network`, the colour MLP at `lr_mlp`."""
    mlp = {id(p) for p in model.mlp.parameters()}
    network = [p for p in model.parameters() if id(p) not in mlp]
    return [
        {"params": network, "lr": lr_network, "name": "network"},
        {"params": list(model.mlp.parameters()), "lr": lr_mlp, "name": "mlp"},
    ]
