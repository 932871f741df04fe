import minari
import numpy as np

from llit_bench.data import SequenceDims, StateNormalizer, load_task_data, sample_windows
from llit_bench.data.windows import windows_at
from llit_bench.tasks import get_task


def test_flat_arrays_match_minari_and_rtg_is_scaled_return_to_go(smoke_datasets, monkeypatch):
    root, _ = smoke_datasets
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    card = get_task("metaworld/faucet-close-v3")
    data = load_task_data(card, "llit/metaworld/faucet-close-v3/expert-v0")
    ds = minari.load_dataset("llit/metaworld/faucet-close-v3/expert-v0")
    assert len(data) == ds.total_steps == 600 and data.obs_dim == 39 and data.act_dim == 4
    ep1 = ds[1]
    s, n = data.starts[1], data.lengths[1]
    np.testing.assert_allclose(data.observations[s : s + n], ep1.observations[:-1], rtol=1e-6)
    np.testing.assert_allclose(data.actions[s : s + n], ep1.actions)
    np.testing.assert_allclose(data.rtg[s], ep1.rewards.sum() / card.reward_scale, rtol=1e-5)
    np.testing.assert_allclose(data.rtg[s + n - 1], ep1.rewards[-1] / card.reward_scale, rtol=1e-5)
    assert data.timesteps[s] == 0 and data.timesteps[s + n - 1] == n - 1 and data.episode_success.all()


def test_windows_stay_inside_their_episode_and_pad_on_the_right(smoke_datasets, monkeypatch):
    root, _ = smoke_datasets
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    card = get_task("metaworld/faucet-close-v3")
    data = load_task_data(card, "llit/metaworld/faucet-close-v3/expert-v0")
    dims = SequenceDims(obs_dim=45, act_dim=6, max_timestep=1000)  # as if a larger task shared the model
    norm = StateNormalizer.fit(data.observations, dims.obs_dim)
    b = sample_windows(data, 256, 20, dims, norm, np.random.default_rng(0))
    assert b.states.shape == (256, 20, 45) and b.actions.shape == (256, 20, 6) and b.rtg.shape == (256, 20, 1)
    assert (b.states[:, :, 39:] == 0).all() and (b.actions[:, :, 4:] == 0).all()  # padded dims
    assert (b.act_mask[:, :4] == 1).all() and (b.act_mask[:, 4:] == 0).all()
    m = b.mask.numpy().astype(bool)
    assert m[:, 0].all() and (np.diff(m.astype(int), axis=1) <= 0).all()  # real steps first, then padding
    ts = b.timesteps.numpy()
    assert (np.diff(ts, axis=1)[m[:, 1:]] == 1).all()  # consecutive steps of one episode
    assert (b.states.numpy()[~m] == 0).all()
    # a window that starts 5 steps before its episode's end has exactly 5 real steps
    end = data.starts[0] + data.lengths[0]
    one = windows_at(data, np.array([end - 5]), 20, dims, norm)
    assert int(one.mask.sum()) == 5


def test_discrete_actions_are_one_hot(minari_root):
    from llit_bench.collect import CollectConfig, collect

    collect(CollectConfig(tasks=["classic/CartPole-v1"], episodes=2, progress=False))
    data = load_task_data(get_task("classic/CartPole-v1"), "llit/classic/CartPole-v1/expert-v0")
    assert data.discrete and data.actions.shape[1] == 2 and set(data.actions.sum(1)) == {1.0}


def test_state_statistics_are_per_domain_and_come_from_the_protocols_file(smoke_datasets, monkeypatch, minari_root):
    import json
    from importlib import resources

    import pytest

    from llit_bench.collect import CollectConfig, collect
    from llit_bench.errors import LlitError

    root, _ = smoke_datasets
    mw = load_task_data(get_task("metaworld/faucet-close-v3"), "llit/metaworld/faucet-close-v3/expert-v0", str(root))
    collect(CollectConfig(tasks=["classic/CartPole-v1"], episodes=2, progress=False))
    cp = load_task_data(get_task("classic/CartPole-v1"), "llit/classic/CartPole-v1/expert-v0")
    norm = StateNormalizer.for_sequence([mw, cp], 39, {"metaworld": "metaworld-mt40"})
    f = json.loads(resources.files("llit_bench.data").joinpath("state_stats", "metaworld-mt40.json").read_text())
    assert f["fitted_on"] == "mt40" and len(f["datasets"]) == 40 and min(f["std"]) > 1e-3
    z = norm(mw.observations, "metaworld")
    np.testing.assert_allclose(z, (mw.observations - np.array(f["mean"])) / np.array(f["std"]), rtol=1e-4, atol=1e-4)
    zc = norm(cp.observations, "classic")  # fitted on CartPole itself: zero mean, unit std
    np.testing.assert_allclose(zc.mean(0), 0, atol=1e-4)
    np.testing.assert_allclose(zc.std(0), 1, atol=1e-3)
    assert "metaworld-mt40" in norm.describe() and "CartPole" in norm.describe()
    # without a file, a domain takes its first task's statistics (the smoke protocol's rule)
    first = StateNormalizer.for_sequence([mw, cp], 39)
    np.testing.assert_allclose(first(mw.observations, "metaworld").mean(0)[mw.observations.std(0) > 1e-3], 0, atol=2e-3)
    with pytest.raises(LlitError, match="no state statistics 'nope'"):
        StateNormalizer.for_sequence([mw], 39, {"metaworld": "nope"})
    with pytest.raises(LlitError, match="are for domain 'metaworld', not 'classic'"):
        StateNormalizer.for_sequence([cp], 39, {"classic": "metaworld-mt40"})
