"""The modulation pool, point by point against L2M's mechanics (reference/algo_anchors.md §1.1)."""

import pytest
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


@pytest.mark.parametrize("backbone", ["first-task"])
def test_l2m_freezes_the_backbone_after_the_first_task(backbone, smoke_datasets, monkeypatch):
    from llit_bench.data import SequenceDims, StateNormalizer, load_task_data
    from llit_bench.methods import TrainConfig, method_class
    from llit_bench.tasks import get_task

    root, _ = smoke_datasets
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    datas = [
        load_task_data(get_task(t), f"llit/metaworld/{t.split('/')[1]}/expert-v0")
        for t in ("metaworld/faucet-close-v3", "metaworld/window-close-v3")
    ]
    dims = SequenceDims(obs_dim=39, act_dim=4, max_timestep=200)
    norm = StateNormalizer.fit(datas[0].observations, 39)
    m = method_class("l2m")(
        TrainConfig(batch_size=8, amp="off", extra={"pool_size": 5, "backbone": backbone}),
        DTConfig(39, 4, n_layer=1, max_timestep=200),
        dims,
        norm,
        seed=0,
    )
    m.begin_task(0, datas[0], 3)
    before = [p.detach().clone() for p in m.model.parameters()]
    for _ in range(3):
        m.train_step()
    assert any(not torch.equal(a, p) for a, p in zip(before, m.model.parameters()))  # task 0 trains the backbone
    used0 = set(m.last_selection.tolist())
    m.begin_task(1, datas[1], 3)
    before = [p.detach().clone() for p in m.model.parameters()]
    keys_before = m.pool.keys.detach().clone()
    for _ in range(3):
        m.train_step()
    assert all(torch.equal(a, p) for a, p in zip(before, m.model.parameters()))  # frozen, head and embeddings included
    assert not torch.equal(keys_before, m.pool.keys)
    assert not (set(m.last_selection.tolist()) & used0)  # the count penalty sends task 1 to fresh keys
