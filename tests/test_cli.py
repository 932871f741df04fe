import json

import pytest

from .conftest import run_cli


@pytest.mark.parametrize(
    "args, message",
    [
        (["collect", "--task", "metaworld/hamer-v3"], "unknown task 'metaworld/hamer-v3'"),
        (["collect", "--sequence", "cw11"], "unknown sequence 'cw11'; valid: cw10, cw20, smoke"),
        (
            ["collect", "--task", "classic/CartPole-v1", "--quality", "great"],
            "unknown quality 'great'; valid: expert, medium, random, mixed",
        ),
        (["collect", "--task", "classic/CartPole-v1", "--seed", "123456"], "--seed must be in [0, 9999]"),
        (["collect"], "give either --sequence NAME or --task ID"),
        (["collect", "--dataset", "nobody/nothing-v0"], "no local Minari dataset 'nobody/nothing-v0'"),
        (["datasets", "verify", "--manifest-dir", "/nonexistent"], "no manifests in /nonexistent"),
        (["grid", "--methods", "finetune,fintune", "--sequence", "smoke"], "unknown method 'fintune'"),
        (
            ["grid", "--methods", "finetune", "--seeds", "0,one", "--sequence", "smoke"],
            "--seeds '0,one': expected comma-separated integers",
        ),
        (["run", "--method", "finetune", "--sequence", "smoke", "--set", "coef"], "--set 'coef': expected key=value"),
    ],
)
def test_bad_input_gives_one_line_error(args, message, minari_root):
    res = run_cli(args, minari_root)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in res.stderr


def test_tasks_and_sequences_listings(minari_root):
    res = run_cli(["tasks"], minari_root)
    assert res.returncode == 0 and len(res.stdout.splitlines()) == 58
    card = json.loads(run_cli(["tasks", "--show", "hammer-v3", "--json"], minari_root).stdout)
    assert card["id"] == "metaworld/hammer-v3" and len(card["obs_descriptions"]["space"]) == 39
    text = run_cli(["tasks", "--show", "hammer-v3"], minari_root).stdout.splitlines()
    assert text[0].startswith("metaworld/hammer-v3: ") and "horizon 200" in text[1] and 'info["success"]' in text[1]
    assert "  observation dimensions (39): space level | task level" in text and len(text) == 2 + 1 + 39 + 1 + 4
    assert text[3].split("  |  ") == ["      0  " + card["obs_descriptions"]["space"][0], card["obs_descriptions"]["task"][0]]
    seq = run_cli(["sequences"], minari_root).stdout
    assert "cw10: 10 tasks" in seq and "cw20: 20 tasks" in seq and "mixed-<n>-s<seed>" in seq


def test_set_values_are_json_or_plain_strings():
    from llit_bench.cli import _coefficients

    assert _coefficients(["coef=100", "backbone=pretrain", "lr_scale=0.5", "arm=false", "ids=[1, 2]"]) == {
        "coef": 100,
        "backbone": "pretrain",
        "lr_scale": 0.5,
        "arm": False,
        "ids": [1, 2],
    }
