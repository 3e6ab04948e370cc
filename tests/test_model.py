"""TriTex network: plane coupling, zero init, GroupNorm validation, shapes, and that it trains."""

import pytest
import torch

from tritex.config.settings import CPU, PAPER
from tritex.model import triplane as tp
from tritex.model.network import (
    ModelConfig,
    PlaneConv,
    TriplaneConv,
    TriTexNet,
    axis_context,
    param_groups,
)

torch.set_num_threads(1)


def tiny_config(**kw):
    base = dict(
        in_channels=2 * 3 + 4, channels=8, out_channels=4, unet_channels=(8, 8), groups=4, res_blocks=2,
        mlp_hidden=16, pe_frequencies=1,
    )
    base.update(kw)
    return ModelConfig(**base)


def randomise(module, seed=0):
    """Give zero-initialised convs random weights so that every path carries signal."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.3)
    return module


def test_triplane_conv_couples_planes_and_plane_conv_does_not():
    torch.manual_seed(0)
    x = torch.randn(1, 3, 4, 10, 10)
    bumped = x.clone()
    bumped[0, 0] += torch.randn(4, 10, 10)
    aware, plain = randomise(TriplaneConv(4, 5, 3)), randomise(PlaneConv(4, 5, 3))
    with torch.no_grad():
        da = (aware(bumped) - aware(x)).abs().amax(dim=(0, 2, 3, 4))
        dp = (plain(bumped) - plain(x)).abs().amax(dim=(0, 2, 3, 4))
    assert da[1] > 1e-3 and da[2] > 1e-3
    assert dp[0] > 1e-3 and dp[1] == 0 and dp[2] == 0


@pytest.mark.parametrize(
    "plane, pixel, expect",
    [
        # XY pixel (row y=2, col x=7): XZ sees it in column x=7, YZ in column y=2.
        (0, (2, 7), {1: ("col", 7), 2: ("col", 2)}),
        # XZ pixel (row z=3, col x=6): XY sees it in column x=6, YZ in row z=3.
        (1, (3, 6), {0: ("col", 6), 2: ("row", 3)}),
        # YZ pixel (row z=5, col y=1): XY sees it in row y=1, XZ in row z=5.
        (2, (5, 1), {0: ("row", 1), 1: ("row", 5)}),
    ],
)
def test_axis_context_broadcasts_along_the_shared_axis(plane, pixel, expect):
    """A change at one pixel reaches another plane only along the axis the two planes share."""
    x = torch.zeros(1, 3, 2, 9, 9)
    x[0, plane, :, pixel[0], pixel[1]] = 1.0
    context = axis_context(x)
    for other, (kind, index) in expect.items():
        changed = context[other][0].abs().sum(dim=0) > 0
        want = torch.zeros(9, 9, dtype=torch.bool)
        if kind == "row":
            want[index, :] = True
        else:
            want[:, index] = True
        assert torch.equal(changed, want), (plane, other)
    assert context[plane].abs().sum() == 0


def test_axis_context_matches_a_function_of_3d_space():
    """Planes of separable functions a(x) + b(y), a(x) + c(z), b(y) + c(z): the context is the axis mean."""
    R = 8
    c = torch.from_numpy(tp.pixel_centres(R)).float()
    a, b, cc = (torch.sin(3 * c) + 2), torch.cos(2 * c), c**2  # separable pieces per axis
    # XY(x, y) stored (y, x); XZ stored (z, x); YZ stored (z, y)
    xy = (a.view(1, R) + b.view(R, 1))[None]
    xz = (a.view(1, R) + cc.view(R, 1))[None]
    yz = (b.view(1, R) + cc.view(R, 1))[None]
    x = torch.stack([xy, xz, yz])[None]  # (1, 3, 1, R, R)
    ctx_xy, ctx_xz, ctx_yz = axis_context(x)
    m = cc.mean()
    torch.testing.assert_close(ctx_xy[0, 0], (a.view(1, R) + m).expand(R, R))  # mean_z XZ -> f(x)
    torch.testing.assert_close(ctx_xy[0, 1], (b.view(R, 1) + m).expand(R, R))  # mean_z YZ -> f(y)
    torch.testing.assert_close(ctx_xz[0, 1], (b.mean() + cc.view(R, 1)).expand(R, R))  # mean_y YZ -> f(z)
    torch.testing.assert_close(ctx_yz[0, 0], (b.view(1, R) + a.mean()).expand(R, R))  # mean_x XY -> f(y)


def test_network_couples_planes_end_to_end():
    net = randomise(TriTexNet(tiny_config()))
    x = torch.randn(3, 10, 12, 12)
    bumped = x.clone()
    bumped[0] += torch.randn(10, 12, 12)
    with torch.no_grad():
        d = (net(bumped) - net(x)).abs().amax(dim=(1, 2, 3))
    assert (d > 1e-4).all()


def test_zero_init_output_and_shapes():
    cfg = tiny_config()
    net = TriTexNet(cfg)
    x = torch.randn(3, cfg.in_channels, 16, 16)
    planes = net(x)
    assert planes.shape == (3, 4, 16, 16)
    assert planes.abs().max() == 0
    assert net(x[None].expand(2, -1, -1, -1, -1)).shape == (2, 3, 4, 16, 16)
    assert net(torch.randn(3, cfg.in_channels, 10, 10)).shape == (3, 4, 10, 10)  # odd half-res level
    rgb = net.query(planes, torch.rand(50, 3) * 2 - 1)
    assert rgb.shape == (50, 3) and rgb.min() >= 0 and rgb.max() <= 1
    with pytest.raises(ValueError, match="triplane"):
        net(torch.randn(3, cfg.in_channels + 1, 16, 16))


def test_groupnorm_group_count_is_validated():
    with pytest.raises(ValueError, match="not divisible by groups = 5"):
        tiny_config(groups=5)
    with pytest.raises(ValueError, match="unet_channels"):
        tiny_config(unet_channels=(8, 6))
    with pytest.raises(ValueError, match="in_channels"):
        tiny_config(in_channels=9)  # 9 - 4 PE channels is odd
    # The raw input width need not be divisible: 2 * 5 + 4 = 14 with groups 4 builds and runs.
    net = TriTexNet(tiny_config(in_channels=14))
    assert net(torch.randn(3, 14, 8, 8)).shape == (3, 4, 8, 8)


def test_presets():
    cpu = ModelConfig.from_section(CPU.model, 48)
    assert (cpu.channels, cpu.out_channels, cpu.unet_channels, cpu.groups, cpu.res_blocks) == (32, 12, (32, 64), 8, 6)
    paper = ModelConfig.from_section(PAPER.model, 2 * 64 + 16)
    assert (paper.channels, paper.unet_channels, paper.groups, paper.feature_dims) == (64, (64, 128), 32, 64)
    assert (cpu.mlp_hidden, paper.mlp_hidden) == (64, 128)  # as the presets say
    assert ModelConfig.from_dict(cpu.to_dict()) == cpu
    net = TriTexNet(cpu)
    assert net.mlp.fc1.in_features == 36


def test_param_groups_split_network_and_mlp():
    net = TriTexNet(tiny_config())
    groups = param_groups(net, lr_network=1e-2, lr_mlp=1e-3)
    assert [g["lr"] for g in groups] == [1e-2, 1e-3]
    ids = [{id(p) for p in g["params"]} for g in groups]
    assert ids[1] == {id(p) for p in net.mlp.parameters()}
    assert not ids[0] & ids[1] and len(ids[0]) + len(ids[1]) == len(list(net.parameters()))


def test_adam_steps_reduce_colour_loss():
    torch.manual_seed(0)
    net = TriTexNet(tiny_config())
    x = torch.randn(3, 10, 16, 16)
    pts = torch.rand(400, 3) * 1.6 - 0.8
    target = 0.5 + 0.4 * torch.stack([torch.sin(3 * pts[:, 0]), torch.cos(3 * pts[:, 1]), pts[:, 2]], dim=1)
    opt = torch.optim.Adam(param_groups(net, lr_network=3e-3, lr_mlp=3e-3))
    losses = []
    for _ in range(60):
        loss = torch.nn.functional.mse_loss(net.query(net(x), pts), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    best_constant = ((target - target.mean(dim=0)) ** 2).mean().item()
    assert losses[-1] < 0.5 * losses[0]
    assert losses[-1] < 0.7 * best_constant  # it fits spatial variation, not just the mean colour


def test_grouped_plane_convs_equal_one_conv_per_plane():
    """The grouped conv of PlaneConv / TriplaneConv is each plane's own Conv2d on its own input."""
    torch.manual_seed(0)
    x = torch.randn(2, 3, 5, 12, 12)
    plane = randomise(PlaneConv(5, 7, 3), seed=1)
    expect = torch.stack([conv(x[:, k]) for k, conv in enumerate(plane.convs)], dim=1)
    assert torch.allclose(plane(x), expect, atol=1e-5)
    tri = randomise(TriplaneConv(5, 7, 3), seed=2)
    context = axis_context(x)
    expect = torch.stack([conv(torch.cat([x[:, k], context[k]], dim=1)) for k, conv in enumerate(tri.convs)], dim=1)
    assert torch.allclose(tri(x), expect, atol=1e-5)
    assert set(plane.state_dict()) == {f"convs.{k}.{w}" for k in range(3) for w in ("weight", "bias")}


def test_source_point_head_starts_at_the_query_point():
    """Untrained, the source-point head maps every point to itself (the nearest-point prior), unsquashed."""
    cfg = tiny_config(head="source_point")
    net = randomise(TriTexNet(cfg))
    torch.nn.init.zeros_(net.mlp.fc2.weight)
    torch.nn.init.zeros_(net.mlp.fc2.bias)
    points = torch.rand(40, 3) * 4 - 2  # outside [0, 1] too: no sigmoid
    planes = net(torch.randn(3, cfg.in_channels, 16, 16))
    assert torch.equal(net.query(planes, points), points)
    fresh = TriTexNet(cfg)
    assert fresh.mlp.fc2.weight.abs().max() == 0 and fresh.mlp.fc2.bias.abs().max() == 0
    colour = randomise(TriTexNet(tiny_config()))
    out = colour.query(colour(torch.randn(3, cfg.in_channels, 16, 16)), points)
    assert out.min() >= 0 and out.max() <= 1
    with pytest.raises(ValueError, match="head"):
        tiny_config(head="rgb")
