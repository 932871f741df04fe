import torch

from llit_bench.data.windows import Batch
from llit_bench.models import DecisionTransformer, DTConfig, Modulation, configure_optimizer, dt_loss
from llit_bench.models.dt import predicted_actions


def _batch(B=8, K=20, S=11, A=3, discrete=False):
    g = torch.Generator().manual_seed(0)
    actions = torch.rand(B, K, A, generator=g) * 2 - 1
    if discrete:
        actions = torch.nn.functional.one_hot(torch.randint(0, 2, (B, K), generator=g), A).float()
    act_mask = torch.ones(B, A)
    if discrete:
        act_mask[:, 2:] = 0
    return Batch(
        torch.randn(B, K, S, generator=g),
        actions,
        torch.randn(B, K, 1, generator=g),
        torch.randint(0, 100, (B, K), generator=g),
        torch.ones(B, K),
        act_mask,
        torch.full((B,), discrete),
    )


def test_shapes_and_causality():
    cfg = DTConfig(state_dim=11, act_dim=3, n_layer=2, dropout=0.0, max_timestep=100)
    model = DecisionTransformer(cfg).eval()
    b = _batch()
    pred, state_tokens = model(b.states, b.actions, b.rtg, b.timesteps)
    assert pred.shape == (8, 20, 3) and state_tokens.shape == (8, 20, 128)
    # changing step 10 must not change predictions at steps < 10 (causal), and must change step 10's
    s2 = b.states.clone()
    s2[:, 10] += 1.0
    pred2, _ = model(s2, b.actions, b.rtg, b.timesteps)
    assert torch.allclose(pred[:, :10], pred2[:, :10], atol=1e-6) and not torch.allclose(pred[:, 10], pred2[:, 10])
    # the action at step t is predicted from s_t's token, before a_t is seen
    a2 = b.actions.clone()
    a2[:, 10] += 1.0
    pred3, _ = model(b.states, a2, b.rtg, b.timesteps)
    assert torch.allclose(pred[:, :11], pred3[:, :11], atol=1e-6)


def test_identity_modulation_changes_nothing_and_others_do():
    cfg = DTConfig(state_dim=11, act_dim=3, n_layer=2, dropout=0.0, max_timestep=100)
    model = DecisionTransformer(cfg).eval()
    b = _batch()
    base, _ = model(b.states, b.actions, b.rtg, b.timesteps)
    ones = Modulation(torch.ones(2, 8, 128), torch.ones(2, 8, 128), torch.ones(2, 8, 512))
    same, _ = model(b.states, b.actions, b.rtg, b.timesteps, modulation=ones)
    assert torch.allclose(base, same, atol=1e-6)
    halved = Modulation(torch.ones(2, 8, 128), torch.ones(2, 8, 128) * 0.5, torch.ones(2, 8, 512))
    other, _ = model(b.states, b.actions, b.rtg, b.timesteps, modulation=halved)
    assert not torch.allclose(base, other, atol=1e-4)


def test_learns_a_fixed_batch_continuous_and_discrete():
    for discrete in (False, True):
        torch.manual_seed(0)
        cfg = DTConfig(state_dim=11, act_dim=3, n_layer=2, dropout=0.0, max_timestep=100)
        model = DecisionTransformer(cfg)
        opt = configure_optimizer(model.parameters(), 1e-3, 1e-4)
        b = _batch(discrete=discrete)
        first = None
        for _ in range(150):
            loss = dt_loss(model(b.states, b.actions, b.rtg, b.timesteps)[0], b)
            first = first if first is not None else loss.item()
            opt.zero_grad()
            loss.backward()
            opt.step()
        assert loss.item() < 0.2 * first, (discrete, first, loss.item())
    acts = predicted_actions(torch.tensor([[0.1, 2.0, 9.0]]), torch.tensor([[1.0, 1.0, 0.0]]), torch.tensor([True]))
    assert acts.tolist() == [[0.0, 1.0, 0.0]]  # argmax over the task's valid dims only


def test_explicit_attention_equals_sdpa_and_last_block_rows_change_nothing():
    torch.manual_seed(0)
    cfg = DTConfig(state_dim=11, act_dim=3, n_layer=3, dropout=0.0, max_timestep=100)
    model = DecisionTransformer(cfg).eval()
    b = _batch()
    fast, _ = model(b.states, b.actions, b.rtg, b.timesteps)
    for blk in model.blocks:
        blk.attn.explicit = False  # the fused kernel
    fused, _ = model(b.states, b.actions, b.rtg, b.timesteps)
    assert torch.allclose(fast, fused, atol=1e-5)
    # the plain computation: every block on every token, then read s_t's outputs
    x = model.embed(b.states, b.actions, b.rtg, b.timesteps)
    for blk in model.blocks:
        x = blk(x)
    plain = model.predict_action(model.ln_f(x)[:, 1::3])
    assert torch.allclose(fast, plain, atol=1e-5)


def test_dropout16_rate_scale_reproducibility_and_eval_identity():
    from llit_bench.models.dt import Dropout16

    drop = Dropout16(0.1).train()
    x = torch.ones(1000, 1000)
    torch.manual_seed(3)
    y = drop(x)
    assert abs((y == 0).float().mean().item() - 0.1) < 0.002  # 1e6 draws: sd of the rate 3e-4
    assert torch.allclose(y[y != 0], torch.full_like(y[y != 0], 1 / 0.9))  # inverted dropout keeps the mean
    torch.manual_seed(3)
    assert torch.equal(drop(x), y)  # same seed, same mask
    assert not torch.equal(drop(x), y)
    assert torch.equal(drop.eval()(x), x)
    odd = torch.ones(7, 3)  # numel not a multiple of 4
    assert drop.train()(odd).shape == (7, 3)


def test_bf16_fast_path_matches_fp32_loss():
    """The fast path (bf16 autocast) computes the fp32 loss within 2 % (bf16 has an 8-bit mantissa)."""
    torch.manual_seed(0)
    cfg = DTConfig(state_dim=11, act_dim=3, dropout=0.0, max_timestep=100)
    model = DecisionTransformer(cfg)
    b = _batch(B=32)
    plain = dt_loss(model(b.states, b.actions, b.rtg, b.timesteps)[0], b)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        pred, _ = model(b.states, b.actions, b.rtg, b.timesteps)
    fast = dt_loss(pred, b)
    assert abs(fast.item() - plain.item()) <= 0.02 * plain.item(), (fast.item(), plain.item())
    plain.backward()
    g_plain = model.embed_state.weight.grad.clone()
    model.zero_grad()
    fast.backward()
    cos = torch.nn.functional.cosine_similarity(g_plain.flatten(), model.embed_state.weight.grad.flatten(), dim=0)
    assert cos > 0.99, cos
