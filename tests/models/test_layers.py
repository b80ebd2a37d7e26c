import torch

from prefmoe.models.attention import CrossAttentionBlock, attention_mask
from prefmoe.models.layers import StackedLayerNorm, StackedLinear, mlp
from prefmoe.models.registry import build_model
from tests.models.model_fixtures import ACT_DIM, OBS_DIM, TINY


def test_attention_mask_is_causal_ignores_padded_keys_and_keeps_the_diagonal() -> None:
    mask = torch.tensor([[False, True, True]])
    m = attention_mask(mask, causal=True)[0, 0]
    assert m.tolist() == [[True, False, False], [False, True, False], [False, True, True]]
    assert attention_mask(mask, causal=False)[0, 0, 1].tolist() == [False, True, True]


def test_stacked_linear_applies_each_members_own_weights() -> None:
    layer = StackedLinear(3, 4, 5)
    x = torch.randn(3, 2, 7, 4)
    y = layer(x)  # (K, B, T, out)
    for k in range(3):
        assert torch.allclose(y[k], torch.nn.functional.linear(x[k], layer.weight[k], layer.bias[k]), atol=1e-6)



def test_both_layouts_of_a_stacked_linear_hold_the_same_maps_and_draw_the_same_distribution() -> None:
    out_in = StackedLinear(3, 4, 5, generator=torch.Generator().manual_seed(0))
    in_out = StackedLinear(3, 4, 5, layout="in_out", generator=torch.Generator().manual_seed(0))
    assert in_out.weight.shape == (3, 4, 5) and in_out.bias.shape == (3, 1, 5)
    assert out_in.weight.shape == (3, 5, 4) and out_in.bias.shape == (3, 5)
    with torch.no_grad():
        in_out.weight.copy_(out_in.weight.transpose(1, 2))
        in_out.bias.copy_(out_in.bias.unsqueeze(1))
    x = torch.randn(3, 6, 4)
    torch.testing.assert_close(in_out(x), out_in(x))
    assert float(out_in.weight.detach().abs().max()) <= 0.5  # U(-1/sqrt(in), 1/sqrt(in))


def test_an_mlp_drawn_from_a_generator_depends_on_the_generator_alone() -> None:
    torch.manual_seed(1)
    a = mlp([4, 8, 8, 2], torch.nn.ReLU, torch.nn.Tanh(), generator=torch.Generator().manual_seed(5))
    torch.manual_seed(2)
    b = mlp([4, 8, 8, 2], torch.nn.ReLU, torch.nn.Tanh(), generator=torch.Generator().manual_seed(5))
    assert [type(m).__name__ for m in a] == ["Linear", "ReLU", "Linear", "ReLU", "Linear", "Tanh"]
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(pa, pb), name
    torch.manual_seed(2)
    c = mlp([4, 8, 8, 2], torch.nn.ReLU, torch.nn.Tanh())
    assert not torch.equal(c[0].weight, b[0].weight)

def test_stacked_layers_broadcast_an_input_shared_by_all_members() -> None:
    layer, ln = StackedLinear(3, 4, 5), StackedLayerNorm(3, 4)
    x = torch.randn(1, 2, 6, 4)
    assert torch.allclose(layer(x), layer(x.expand(3, -1, -1, -1)))
    assert torch.allclose(ln(x), ln(x.expand(3, -1, -1, -1)))


def test_stacked_layer_norm_applies_each_members_own_affine() -> None:
    ln = StackedLayerNorm(2, 6)
    with torch.no_grad():
        ln.weight.normal_()
        ln.bias.normal_()
    x = torch.randn(2, 3, 4, 6)
    y = ln(x)
    for k in range(2):
        ref = torch.nn.functional.layer_norm(x[k], (6,), ln.weight[k], ln.bias[k])
        assert torch.allclose(y[k], ref, atol=1e-6)


def test_batched_cross_attention_block_equals_k_separate_blocks() -> None:
    torch.manual_seed(0)
    k, width = 3, 8
    batched = CrossAttentionBlock(width, 2, 16, "relu", 0.0, experts=k)
    mask = attention_mask(torch.tensor([[True] * 5, [False, False, True, True, True]]), causal=True)
    x, y = torch.randn(k, 2, 5, width), torch.randn(k, 2, 5, width)
    out = batched(x, y, mask)
    for e in range(k):
        single = CrossAttentionBlock(width, 2, 16, "relu", 0.0)
        single.load_state_dict({n: p[e] for n, p in batched.state_dict().items()})
        assert torch.allclose(out[e], single(x[e], y[e], mask), atol=1e-5)


def test_cross_attention_query_reads_only_earlier_context_steps() -> None:
    torch.manual_seed(0)
    block = CrossAttentionBlock(8, 2, 16, "gelu", 0.0)
    mask = attention_mask(torch.ones(1, 6, dtype=torch.bool), causal=True)
    x, y = torch.randn(1, 6, 8), torch.randn(1, 6, 8)
    y2 = y.clone()
    y2[:, 4:] = torch.randn(1, 2, 8)
    a, b = block(x, y, mask), block(x, y2, mask)
    assert torch.allclose(a[:, :4], b[:, :4], atol=1e-6)
    assert not torch.allclose(a[:, 4:], b[:, 4:])


def test_the_stacked_and_mlp_parameters_keep_the_names_and_shapes_that_earlier_checkpoints_hold() -> None:
    def shapes(name: str) -> dict[str, tuple[int, ...]]:
        return {k: tuple(v.shape) for k, v in build_model(name, TINY, OBS_DIM, ACT_DIM).state_dict().items()}

    moe = shapes("prefmoe")  # K = 3 experts of width 16: nn.Linear's layout per expert
    assert moe["experts.head.0.weight"] == (3, 16, 32) and moe["experts.head.0.bias"] == (3, 16)
    assert moe["experts.head.2.weight"] == (3, 1, 16) and moe["router.mlp.2.weight"] == (3, 8)
    assert moe["experts.layers.0.state_from_action.mlp.fc.weight"] == (3, 64, 16)
    rime = shapes("rime")  # M = 3 members: weight (M, in, out), bias (M, 1, out)
    assert rime["hidden.0.weight"] == (3, OBS_DIM + ACT_DIM, 16) and rime["hidden.0.bias"] == (3, 1, 16)
    assert rime["head.weight"] == (3, 16, 1) and rime["head.bias"] == (3, 1, 1)
    mr = sorted(k for k in shapes("mr") if k.startswith("mlp."))  # Linear, LeakyReLU, Linear, LeakyReLU, Linear, tanh
    assert mr == ["mlp.0.bias", "mlp.0.weight", "mlp.2.bias", "mlp.2.weight", "mlp.4.bias", "mlp.4.weight"]
