import gymnasium as gym
import numpy as np

from llit_bench.collect.rollout import plan_episodes
from llit_bench.envs import COLLECTION_GOALS, EVAL_SEED_BASE, EVALUATION_GOALS
from llit_bench.tasks import get_task


def test_metaworld_goal_fixes_the_episode_and_seed_does_not():
    env = gym.make("llit/metaworld-push-v3")
    a, _ = env.reset(seed=1, options={"goal_index": 3})
    b, _ = env.reset(seed=2, options={"goal_index": 3})
    c, _ = env.reset(seed=1, options={"goal_index": 4})
    d, _ = env.reset(options={"goal_index": 3, "task_seed": 1})
    np.testing.assert_array_equal(a, b)  # Meta-World ignores reset seeds; goals are what matter
    assert not np.allclose(a[36:39], c[36:39]) and not np.allclose(a[36:39], d[36:39])
    assert np.any(a[36:39] != 0)  # the goal is observable (MT setting)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert set(info) == {"success"}  # the same info keys at every step, so Minari can store them


def test_collection_and_evaluation_goals_and_seeds_are_disjoint():
    assert not set(COLLECTION_GOALS) & set(EVALUATION_GOALS)
    plans = plan_episodes(get_task("metaworld/hammer-v3"), "expert", range(100), seed=9999)
    assert all(p.options["goal_index"] in COLLECTION_GOALS for p in plans)
    assert len({(p.options["task_seed"], p.options["goal_index"]) for p in plans}) == 100  # no goal repeats
    assert max(p.seed for p in plans) < EVAL_SEED_BASE


def test_plans_do_not_depend_on_how_episodes_are_split():
    card = get_task("classic/CartPole-v1")
    whole = plan_episodes(card, "mixed", range(10), seed=3)
    parts = plan_episodes(card, "mixed", range(4), seed=3) + plan_episodes(card, "mixed", range(4, 10), seed=3)
    assert whole == parts
    assert {p.quality for p in plan_episodes(card, "mixed", range(200), seed=3)} == {"expert", "medium", "random"}


def test_goal_draws_are_kept_on_disk_and_equal_a_fresh_draw(tmp_path, monkeypatch):
    import pickle

    import metaworld

    from llit_bench.envs import goal_tasks

    monkeypatch.setenv("LLIT_GOAL_CACHE", str(tmp_path))
    goal_tasks.cache_clear()
    drawn = goal_tasks("reach-v3", 7)
    (kept,) = tmp_path.glob("metaworld-*/reach-v3-7.pkl")
    fresh = tuple(metaworld.MT1("reach-v3", seed=7).train_tasks)
    assert drawn == fresh and pickle.loads(kept.read_bytes()) == fresh  # Task is a NamedTuple: field equality
    goal_tasks.cache_clear()
    assert goal_tasks("reach-v3", 7) == fresh  # read back from the file
    kept.write_bytes(b"not a pickle")
    goal_tasks.cache_clear()
    assert goal_tasks("reach-v3", 7) == fresh and pickle.loads(kept.read_bytes()) == fresh  # redrawn, replaced
    goal_tasks.cache_clear()
