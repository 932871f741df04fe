"""The modulation pool, point by point against L2M's mechanics (reference/algo_anchors.md §1.1)."""

import torch

from llit_bench.models import DecisionTransformer, DTConfig
from llit_bench.models.pool import ModulationPool, state_query
from tests.test_model import _batch


def test_initialisation_is_identity_and_keys_uniform():
    torch.manual_seed(0)
    pool = ModulationPool(30, 2, 128, 128)
    assert pool.keys.shape == (30, 128) and pool.keys.min() >= -1 and pool.keys.max() <= 1 and pool.keys.std() > 0.5
    assert all(torch.equal(v, torch.ones_like(v)) for v in (pool.l_k, pool.l_v, pool.l_ff))
    assert pool.l_ff.shape == (30, 2, 512)
    model = DecisionTransformer(DTConfig(state_dim=11, act_dim=3, n_layer=2, dropout=0.0, max_timestep=100)).eval()
    b = _batch()
    base, _ = model(b.states, b.actions, b.rtg, b.timesteps)
    mod = pool.modulation(torch.arange(8))
    assert mod.l_k.shape == (2, 8, 128) and mod.l_ff.shape == (2, 8, 512)
    same, _ = model(b.states, b.actions, b.rtg, b.timesteps, modulation=mod)
    assert torch.allclose(base, same, atol=1e-6)


def test_query_is_masked_mean_of_state_tokens():
    tokens = torch.zeros(2, 9, 4)  # K = 3: tokens R, s, a per step
    tokens[:, 1::3] = torch.tensor([[1.0], [2.0], [30.0]])  # state tokens of steps 0, 1, 2
    mask = torch.tensor([[1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])  # sample 0: step 2 is padding
    q = state_query(tokens, mask)
    assert torch.allclose(q[0], torch.full((4,), 1.5)) and torch.allclose(q[1], torch.full((4,), 11.0))


def _two_key_pool():
    pool = ModulationPool(3, 1, 4, 2)
    with torch.no_grad():
        pool.keys.copy_(torch.tensor([[1.0, 0.0], [0.8, 0.6], [-1.0, 0.0]]))
    return pool


def test_selection_is_top1_cosine_per_sample_at_eval():
    pool = _two_key_pool().eval()
    q = torch.tensor([[1.0, 0.0], [0.7, 0.7], [-2.0, 0.1]])
    idx, sim = pool.select(q)
    assert idx.tolist() == [0, 1, 2]
    assert torch.allclose(sim[0], torch.tensor(1.0)) and torch.allclose(sim[1], torch.tensor((0.8 * 0.7 + 0.6 * 0.7) / 0.7 / 2**0.5))
    assert pool.counts.sum() == 0  # no count update outside training


def test_count_penalty_only_in_training_and_only_after_first_task():
    pool = _two_key_pool().train()
    q = torch.tensor([[1.0, 0.0]] * 4)
    pool.begin_task(0)
    assert pool.select(q)[0].tolist() == [0, 0, 0, 0]  # task 0: no penalty, plain argmax
    assert torch.allclose(pool.counts, torch.tensor([1.0, 0.0, 0.0]))
    pool.begin_task(1)
    # key 0 was used: the penalty moves training selections to the best unused key (key 1, cos 0.8)
    assert pool.select(q)[0].tolist() == [1, 1, 1, 1]
    assert torch.allclose(pool.counts, torch.tensor([0.5, 0.5, 0.0]))  # running mean over 2 updates, never reset
    pool.eval()
    assert pool.select(q)[0].tolist() == [0, 0, 0, 0]  # evaluation: plain cosine
    pool.train()
    pool.begin_task(2)
    inv = 1 / (torch.tensor([0.5, 0.5, 0.0]) + 1e-6)
    assert torch.allclose(pool.inv_counts, inv / inv.sum())


def test_keys_learn_only_from_pull_and_modulators_only_from_the_action_loss():
    torch.manual_seed(0)
    model = DecisionTransformer(DTConfig(state_dim=11, act_dim=3, n_layer=2, dropout=0.0, max_timestep=100))
    pool = ModulationPool(4, 2, 128, 128).train()
    b = _batch()
    tokens = model.embed(b.states, b.actions, b.rtg, b.timesteps)
    idx, sim = pool.select(state_query(tokens, b.mask).detach())
    pred, _ = model(b.states, b.actions, b.rtg, b.timesteps, modulation=pool.modulation(idx), tokens=tokens)
    pred.pow(2).mean().backward(retain_graph=True)
    assert pool.keys.grad is None  # argmax: no gradient from the action loss into the keys
    assert pool.l_v.grad is not None and pool.l_v.grad[idx].abs().sum() > 0
    unused = [j for j in range(4) if j not in idx.tolist()]
    assert all(pool.l_v.grad[j].abs().sum() == 0 for j in unused)
    pool.zero_grad()
    (-0.5 * sim.mean()).backward()
    assert pool.keys.grad is not None and pool.keys.grad[idx].abs().sum() > 0 and pool.l_v.grad is None
