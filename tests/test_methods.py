"""Unit checks of the baselines' mechanics on a real smoke dataset."""

import pytest
import torch
import torch.nn.functional as F

from llit_bench.data import DatasetLoader, SequenceDims, StateNormalizer, load_task_data
from llit_bench.errors import LlitError
from llit_bench.methods import RunContext, TrainConfig, build_method
from llit_bench.models import DTConfig
from llit_bench.provenance import state_sha256
from llit_bench.tasks import get_task


@pytest.fixture
def setup(smoke_datasets, monkeypatch):
    root, _ = smoke_datasets
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    datas = [
        load_task_data(get_task(t), f"llit/metaworld/{t.split('/')[1]}/expert-v0")
        for t in ("metaworld/faucet-close-v3", "metaworld/window-close-v3")
    ]
    dims = SequenceDims(obs_dim=39, act_dim=4, max_timestep=200)
    norm = StateNormalizer.fit(datas[0].observations, 39)

    def make(name, dropout=0.1, sequence="smoke", loader=None, cache=None, **extra):
        model = DTConfig(39, 4, n_layer=1, max_timestep=200, dropout=dropout)
        ctx = RunContext(TrainConfig(batch_size=8, amp="off"), model, dims, norm, seed=0, sequence=sequence, n_tasks=2, cache_dir=cache)
        if loader is not None:
            ctx.datasets = loader
        return build_method(name, extra, ctx)

    return datas, make


@pytest.mark.parametrize("name", ["l2", "ewc", "mas"])
def test_regularisers_anchor_and_penalise(name, setup):
    datas, make = setup
    m = make(name)
    m.begin_task(0, datas[0], 4)
    for _ in range(4):
        m.train_step()
    m.end_task(0, datas[0])
    assert all((o >= 0).all() for o in m.omega) and sum(o.sum() for o in m.omega) > 0
    assert m.penalty(None, None).item() == 0.0  # at the anchor
    with torch.no_grad():
        for p in m.trainable_parameters():
            p.add_(0.01)
    assert m.penalty(None, None).item() > 0


def test_packnet_prunes_an_equal_share_and_freezes_it(setup):
    datas, make = setup
    m = make("packnet")
    m.begin_task(0, datas[0], 10)
    for _ in range(10):
        m.train_step()
    m.end_task(0, datas[0])
    owned = sum((o == 1).sum().item() for o in m.owner)
    total = sum(o.numel() for o in m.owner)
    assert owned == pytest.approx(total / 2, rel=0.01)  # 2 tasks: task 0 keeps half of the free weights
    kept = [p.detach().clone() for p in m.matrices]
    m.begin_task(1, datas[1], 10)
    for _ in range(10):
        m.train_step()
    for p, o, k in zip(m.matrices, m.owner, kept):
        assert torch.equal(p[o == 1], k[o == 1])  # task 0's weights never move
    assert any(not torch.equal(p[o != 1], k[o != 1]) for p, o, k in zip(m.matrices, m.owner, kept))
    assert all(not p.requires_grad for p in m.model.parameters() if p.dim() < 2)  # biases, LayerNorms frozen after task 0


def test_agem_projects_conflicting_gradients(setup):
    from llit_bench.models.dt import dt_loss

    datas, make = setup
    m = make("agem", dropout=0.0, memory_windows_per_task=16)
    m.begin_task(0, datas[0], 4)
    for _ in range(4):
        m.train_step()
    m.end_task(0, datas[0])
    assert len(m.memory) == 1 and len(m.memory[0][1]) == 16
    m.begin_task(1, datas[1], 4)
    mem = m.memory_batch()
    m.memory_batch = lambda: mem  # one fixed reference batch, so g_ref can be recomputed exactly

    def grads(batch):
        m.optimizer.zero_grad()
        dt_loss(m.forward(batch)[0], batch).backward()
        return [p.grad.clone() for p in m.trainable_parameters()]

    g_ref = grads(mem)
    gen = torch.Generator().manual_seed(0)
    for p, r in zip(m.trainable_parameters(), g_ref):  # a gradient that raises the memory loss
        p.grad = -r + 0.1 * r.abs().mean() * torch.randn(r.shape, generator=gen)
    before = [p.grad.clone() for p in m.trainable_parameters()]
    assert sum((a * b).sum() for a, b in zip(before, g_ref)) < 0
    m.before_step()
    projected = [p.grad for p in m.trainable_parameters()]
    dot = sum((a * b).sum() for a, b in zip(projected, g_ref)).item()
    scale = sum((b * b).sum() for b in g_ref).item()
    assert abs(dot) < 1e-4 * scale  # projected onto the plane orthogonal to g_ref
    # a gradient that agrees with the memory is left alone
    for p, r in zip(m.trainable_parameters(), g_ref):
        p.grad = r.clone()
    m.before_step()
    assert all(torch.allclose(p.grad, r) for p, r in zip(m.trainable_parameters(), g_ref))


def test_l2m_freezes_the_backbone_after_the_first_task(setup):
    datas, make = setup
    m = make("l2m", pool_size=5, backbone="first-task")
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


def test_l2m_pretrains_from_the_runs_dataset_root(setup, smoke_datasets, tmp_path, monkeypatch):
    """The pre-training set comes through the run's loader (its --root and manifest checks), not from $MINARI_DATASETS_PATH."""
    datas, make = setup
    root, manifest = smoke_datasets
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "empty"))
    m = make("l2m", pool_size=5, backbone="pretrain", pretrain_sequence="smoke", pretrain_steps=2)
    with pytest.raises(LlitError, match="llit-bench collect --task metaworld/faucet-close-v3"):
        m.begin_sequence(datas)
    m = make(
        "l2m",
        pool_size=5,
        backbone="pretrain",
        pretrain_sequence="smoke",
        pretrain_steps=2,
        loader=DatasetLoader(str(root), manifest.parent),
    )
    before = [p.detach().clone() for p in m.model.parameters()]
    m.begin_sequence(datas)
    assert any(not torch.equal(a, p) for a, p in zip(before, m.model.parameters()))  # pre-training moved it
    assert m.backbone_frozen and not any(p.requires_grad for p in m.model.parameters())
    assert sorted(m.pretrained_on["datasets"]) == ["llit/metaworld/faucet-close-v3/expert-v0", "llit/metaworld/window-close-v3/expert-v0"]
    assert str(root) not in str(m.config())  # a path on this machine stays out of the result


def test_l2m_backbone_auto_pretrains_only_where_the_sequence_declares_a_set(setup, smoke_datasets):
    datas, make = setup
    root, manifest = smoke_datasets
    m = make("l2m", pool_size=5)
    m.begin_sequence(datas)
    assert m.config()["backbone"] == "first-task" and not m.backbone_frozen and m.config()["pretrained_on"] is None
    m = make("l2m", pool_size=5, pretrain_steps=1, sequence="cw10", loader=DatasetLoader(str(root), manifest.parent))
    assert m.cfg.backbone == "pretrain" and m.cfg.pretrain_sequence == "mt40"  # resolved when built, before any data
    assert m.config()["train"]["extra"]["backbone"] == "pretrain"  # and recorded resolved
    with pytest.raises(LlitError, match=r"pre-trains its backbone on mt40: .*llit-bench collect --sequence mt40"):
        m.begin_sequence(datas)  # the smoke root has no mt40
    with pytest.raises(LlitError, match="declares no pre-training set; pass --set pretrain_sequence"):
        make("l2m", pool_size=5, backbone="pretrain")


def test_pretrained_backbone_depends_only_on_seed_and_data_and_is_cached(setup, smoke_datasets, tmp_path):
    """l2m and llit of one seed pre-train the same backbone whatever they built or drew before, and
    the cached copy equals a fresh one; the method's own random streams are left as they were."""
    datas, make = setup
    root, manifest = smoke_datasets
    loader = DatasetLoader(str(root), manifest.parent)
    states = []
    for name, pool, cache in [("l2m", 5, None), ("llit", 7, None), ("l2m", 5, tmp_path), ("l2m", 9, tmp_path)]:
        m = make(name, pool_size=pool, backbone="pretrain", pretrain_sequence="smoke", pretrain_steps=3, loader=loader, cache=cache)
        torch.rand(pool)  # the global stream differs between methods when they pre-train
        rng_before, torch_before = m.rng.bit_generator.state, torch.get_rng_state()
        m.begin_sequence(datas)
        assert m.rng.bit_generator.state == rng_before and torch.equal(torch.get_rng_state(), torch_before)
        states.append((m.model.state_dict(), m.diagnostics().get("backbone_cache"), m.pretrained_on["key"]))
        assert m.pretrained_on["weights_sha256"] == state_sha256(m.model.state_dict())
    for sd, _, key in states[1:]:
        assert key == states[0][2]
        assert all(torch.equal(sd[k], v) for k, v in states[0][0].items())
    assert [c for _, c, _ in states] == ["off", "off", "miss", "hit"]
    assert len(list((tmp_path / "backbones").glob("*.pt"))) == 1
    m = make("l2m", pool_size=5, backbone="pretrain", pretrain_sequence="smoke", pretrain_steps=4, loader=loader, cache=tmp_path)
    m.begin_sequence(datas)  # another budget, another key
    assert m.diagnostics()["backbone_cache"] == "miss" and m.pretrained_on["key"] != states[0][2]
    assert m.pretrained_on["weights_sha256"] != state_sha256(states[0][0])  # 4 steps, not 3: other weights


def test_l2m_trains_the_pool_at_its_own_learning_rate_under_warm_up(setup):
    datas, make = setup
    m = make("l2m", pool_size=5, pool_lr_scale=30.0)
    m.begin_task(1, datas[1], 10)  # frozen backbone: only the pool is in the optimiser
    pool_ids = {id(p) for p in m.pool.parameters()}
    m.train_step()
    base = m.train_cfg.lr / m.train_cfg.warmup_steps  # first warm-up step
    for g in m.optimizer.param_groups:
        if g["params"] and id(g["params"][0]) in pool_ids:
            assert g["lr"] == pytest.approx(30.0 * base)
            assert g["weight_decay"] == 0.0
    assert any(g["params"] and id(g["params"][0]) in pool_ids for g in m.optimizer.param_groups)


def test_llit_arm_memory_keeps_earlier_tasks_fit(setup):
    """With arm_memory, the ARM keeps states of earlier tasks and half its batch replays them: after
    task 1 it fits task 0's memorised returns better than the ARM without memory does."""
    datas, make = setup

    def after_two_tasks(memory):
        m = make("llit", pool_size=5, arm_steps=150, arm_batch=32, arm_memory=memory)
        m.begin_sequence(datas)
        m.begin_task(0, datas[0], 3)
        m.begin_task(1, datas[1], 3)
        return m

    with_mem, without = after_two_tasks(40), after_two_tasks(0)
    assert without.arm_mem == {}
    states, rtg = with_mem.arm_mem[0]
    assert states.shape == (40, 39) and set(rtg.tolist()) <= set(datas[0].rtg.tolist())
    assert sorted(with_mem.arm_mem) == [0, 1]
    with torch.no_grad():
        err = {name: F.mse_loss(m._phi(states, 0), rtg).item() for name, m in (("with", with_mem), ("without", without))}
    assert err["with"] < err["without"], err
    restored = make("llit", pool_size=5, arm_memory=40)
    restored.begin_sequence(datas)
    restored.load_extra_state(with_mem.extra_state())
    assert torch.equal(restored.arm_mem[0][0], states) and torch.equal(restored.arm_mem[1][1], with_mem.arm_mem[1][1])


def test_packnet_evaluates_each_task_with_its_own_weights_under_bf16_autocast(setup):
    # autocast caches the bf16 copy of each weight for the whole context: PackNet's in-place mask
    # swap must not reuse task 0's masked copy for task 1 (it did: every later task scored 0)
    datas, make = setup
    m = make("packnet", dropout=0.0)
    m.use_amp = True
    m.begin_task(0, datas[0], 6)
    for _ in range(6):
        m.train_step()
    m.end_task(0, datas[0])
    m.begin_task(1, datas[1], 6)
    for _ in range(4):
        m.train_step()
    with torch.no_grad():  # make task 1's free weights clearly its own
        for p, o in zip(m.matrices, m.owner):
            p[o == 0] += 0.05 * torch.randn_like(p[o == 0])
    b = m.sample()
    n = b.states.shape[0]
    both = torch.tensor([0] * (n // 2) + [1] * (n - n // 2))
    with torch.no_grad(), m.autocast():
        mixed = m.forward_eval(b.states, b.actions, b.rtg, b.timesteps, both)
    with torch.no_grad(), m.autocast():
        alone = m.forward_eval(b.states, b.actions, b.rtg, b.timesteps, torch.ones(n, dtype=torch.long))
    with torch.no_grad(), m.autocast():
        first = m.forward_eval(b.states, b.actions, b.rtg, b.timesteps, torch.zeros(n, dtype=torch.long))
    assert (alone - first).abs().max() > 0.1  # the two tasks use different weights
    # bf16 results may differ slightly with the batch's size; the bug's difference is the above
    torch.testing.assert_close(mixed[n // 2 :], alone[n // 2 :], atol=2e-2, rtol=0)
    torch.testing.assert_close(mixed[: n // 2], first[: n // 2], atol=2e-2, rtol=0)


def test_multitask_is_told_the_task_and_balances_its_batch(setup):
    datas, make = setup
    m = make("multitask", dropout=0.0)
    assert m.task_aware and m.joint and m.model.embed_task.num_embeddings == 2
    m.begin_sequence(datas)
    m.begin_task(0, datas[0], 4)
    b = m.sample()
    assert m.batch_task.tolist() == [0] * 4 + [1] * 4  # batch 8, two tasks, in sequence order
    before = m.model.embed_task.weight.detach().clone()
    m.train_step()
    assert not torch.equal(before, m.model.embed_task.weight)  # the task embedding trains
    with torch.no_grad():
        a0 = m.forward_eval(b.states, b.actions, b.rtg, b.timesteps, torch.zeros(8, dtype=torch.long))
        a1 = m.forward_eval(b.states, b.actions, b.rtg, b.timesteps, torch.ones(8, dtype=torch.long))
    assert not torch.allclose(a0, a1)  # the same observations act differently per task index


def test_pretraining_is_the_plain_loop_it_stands_for(setup, smoke_datasets):
    """`pretrain_backbone` runs the plain learner's training step; it gives the same weights, bit for
    bit, as the loop written out: a fresh DT of the seed, warm-up, a batch across tasks, clip, AdamW."""
    import numpy as np

    from llit_bench.data.windows import concat_batches, sample_windows
    from llit_bench.methods.pretrain import pretrain_backbone
    from llit_bench.models.dt import DecisionTransformer, configure_optimizer, dt_loss

    datas, make = setup
    root, manifest = smoke_datasets
    m = make("l2m", pool_size=5, loader=DatasetLoader(str(root), manifest.parent))
    ctx, steps = m.ctx, 5
    got = pretrain_backbone(ctx, "smoke", steps, "l2m")
    cfg, B = ctx.train, ctx.train.batch_size
    rng = np.random.default_rng([ctx.seed, 3])
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(ctx.seed)
        model = DecisionTransformer(ctx.model)
        torch.manual_seed(ctx.seed + 3_000_017)
        opt = configure_optimizer(model.parameters(), cfg.lr, cfg.weight_decay)
        for step in range(steps):
            for g in opt.param_groups:
                g["lr"] = cfg.lr * min(1.0, (step + 1) / cfg.warmup_steps)
            pick = rng.choice(len(datas), size=B)
            batch = concat_batches(
                [sample_windows(datas[i], int((pick == i).sum()), ctx.model.context, ctx.dims, ctx.norm, rng) for i in np.unique(pick)]
            )
            pred, _ = model(batch.states, batch.actions, batch.rtg, batch.timesteps)
            loss = dt_loss(pred, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
    assert got.record["weights_sha256"] == state_sha256(model.state_dict())
    assert got.record["steps"] == steps and got.cache == "off"


def test_er_replays_the_stored_windows_of_finished_tasks(setup):
    datas, make = setup
    m = make("er", memory_windows_per_task=5, replay_fraction=0.5)
    m.begin_task(0, datas[0], 2)
    assert m.replay_count() == 0 and m.sample().states.shape[0] == 8  # nothing finished yet: all current
    m.train_step()
    m.end_task(0, datas[0])
    starts = m.memory[0][1]
    assert len(starts) == 5
    m.begin_task(1, datas[1], 2)
    assert m.replay_count() == 4
    batch = m.sample()
    K = 20
    assert batch.states.shape[0] == 8
    # the last 4 windows are task 0's stored windows: their first states are among the stored starts' states
    first = {tuple(m.norm(datas[0].observations[s], "metaworld").round(5)) for s in starts.tolist()}
    replayed = [tuple(batch.states[i, 0, :39].numpy().round(5)) for i in range(4, 8)]
    assert all(r in first for r in replayed)
    diag = m.diagnostics()["memory"]
    assert diag["windows_per_task"] == [5] and 0 < diag["steps_stored_per_task"][0] <= 5 * K
    perfect = make("er", perfect_memory=True)
    perfect.begin_task(0, datas[0], 1)
    perfect.end_task(0, datas[0])
    assert perfect.diagnostics()["memory"]["steps_stored_per_task"] == [len(datas[0])]
    with pytest.raises(LlitError, match="replay_fraction=1.0: expected a share in"):
        make("er", replay_fraction=1.0)
