"""Bad input, tried systematically over every command: a non-zero exit, one line on stderr naming the
problem, no traceback, and no file written outside the run's own folder."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from .conftest import REPO, run_cli

SUB = REPO / "leaderboards" / "submissions" / "finetune-smoke-smoke.json"
DRIVER = """
import contextlib, io, json, sys, traceback
from llit_bench.cli import main
out = []
for args in json.load(open(sys.argv[1])):
    err, std, tb = io.StringIO(), io.StringIO(), None
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
        try:
            code = main(args)
        except SystemExit as e:
            code = e.code
        except BaseException:
            code, tb = 1, traceback.format_exc()
    out.append({"code": code, "stderr": err.getvalue(), "stdout": std.getvalue(), "traceback": tb})
print(json.dumps(out))
"""


def _files(*roots: Path) -> dict[str, tuple[int, int]]:
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for r in roots if r.exists() for p in r.rglob("*") if p.is_file()}


def _bad_files(tmp: Path) -> dict[str, Path]:
    """Malformed inputs, each a file of its own."""
    files = {}
    sub = json.loads(SUB.read_text())
    files["truncated"] = tmp / "truncated.json"
    files["truncated"].write_text(SUB.read_text()[:300])
    files["deep"] = tmp / "deep.json"
    files["deep"].write_text("[" * 5000 + "]" * 5000)
    files["list"] = tmp / "list.json"
    files["list"].write_text("[1, 2, 3]")
    traversal = json.loads(json.dumps(sub))
    traversal["sequence"] = "../../../x"
    for r in traversal["runs"]:
        r["sequence"]["name"] = "../../../x"
    files["traversal"] = tmp / "subs-traversal" / "evil.json"
    files["traversal"].parent.mkdir()
    files["traversal"].write_text(json.dumps(traversal))
    spec = json.loads(json.dumps(sub))
    for r in spec["runs"]:
        r["protocol"]["spec"]["threshold"] = 0.0
    files["spec"] = tmp / "spec.json"
    files["spec"].write_text(json.dumps(spec))
    odd = json.loads(json.dumps(sub))
    odd["runs"][0]["success_matrix"]["success"][0][0] = 0.3  # not a multiple of 1/1 (smoke v2: 1 episode)
    files["odd"] = tmp / "odd.json"
    files["odd"].write_text(json.dumps(odd))
    files["not_json"] = tmp / "manifest.json"
    files["not_json"].write_text("{nope")
    files["a_file"] = tmp / "a-file"
    files["a_file"].write_text("x")
    files["fifo"] = tmp / "fifo.json"
    os.mkfifo(files["fifo"])  # opening it would block until a writer came
    files["backbone"] = tmp / "bb.pt"
    files["backbone"].write_bytes(b"not torch")
    (tmp / "bb.json").write_text('{"sha256": "ab')  # a truncated record beside it
    return files


def test_bad_input_over_every_command(tmp_path, smoke_datasets):
    root, manifest = smoke_datasets
    work = tmp_path / "work"  # the commands' working folder: their relative defaults land here
    work.mkdir()
    shutil.copytree(manifest.parent, work / "datasets")
    f = _bad_files(tmp_path)
    run = ["run", "--sequence", "smoke", "--protocol", "smoke", "--no-progress"]
    cases: list[tuple[list[str], str]] = [
        (["tasks", "--show", "metaworld/nosuch-v3"], "unknown task"),
        (["collect"], "give either --sequence NAME or --task"),
        (["collect", "--sequence", "smoke", "--episodes", "0"], "--episodes must be at least 1"),
        (["collect", "--sequence", "smoke", "--seed", "-1"], "--seed must be in [0, 9999]"),
        (["collect", "--sequence", "smoke", "--quality", "great"], "unknown quality 'great'"),
        (["collect", "--sequence", "cw99"], "unknown sequence 'cw99'"),
        (["collect", "--dataset", "../../outside-v0"], "is not a dataset id under the datasets root"),
        (["collect", "--dataset", "/etc/passwd"], "is not a dataset id under the datasets root"),
        (["datasets", "verify", str(f["not_json"])], "unreadable manifest"),
        (["datasets", "list", "--manifest-dir", str(tmp_path / "empty")], "no manifests in"),
        ([*run, "--method", "sgd"], "unknown method 'sgd'"),
        ([*run, "--method", "finetune", "--seed", "-1"], "--seed must be 0 or more"),
        ([*run, "--method", "finetune", "--eval-workers", "0"], "--eval-workers must be at least 1"),
        ([*run, "--method", "ewc", "--set", "lamda=0.5"], "ewc: unknown coefficient 'lamda'"),
        ([*run, "--method", "ewc", "--set", "coef=abc"], "ewc: coef='abc': expected float"),
        ([*run, "--method", "ewc", "--set", "coef"], "--set 'coef': expected key=value"),
        ([*run, "--method", "ewc", "--set", "coef=-1"], "ewc: coef=-1 is out of range; give coef a number ≥ 0"),
        ([*run, "--method", "ewc", "--set", "coef=NaN"], "ewc: coef=nan is not a finite number; give coef a number ≥ 0"),
        (
            [*run, "--method", "ewc", "--set", "importance_batches=0"],
            "importance_batches=0 is out of range; give importance_batches a number ≥ 1",
        ),
        ([*run, "--method", "l2m", "--set", "pool_size=0"], "l2m: pool_size=0 is out of range; give pool_size a number ≥ 1"),
        (
            [*run, "--method", "vcl", "--set", "init_logvar=Infinity"],
            "vcl: init_logvar=inf is not a finite number; give init_logvar any finite number",
        ),
        ([*run, "--method", "packnet", "--set", "prune_at=1"], "packnet: prune_at=1 is out of range; give prune_at a number in [0, 1)"),
        ([*run, "--method", "finetune", "--out", str(f["a_file"])], "is a file; give a folder"),
        ([*run, "--method", "finetune", "--out", "/proc/llit-bench-x"], "cannot write in"),
        ([*run, "--method", "finetune", "--protocol", "huge"], "unknown protocol 'huge'"),
        ([*run, "--method", "finetune", "--protocol", "lite", "--sequence", "cw20"], "is not defined for sequence 'cw20'"),
        (["grid", "--methods", "finetune", "--sequence", "smoke", "--seeds", "a,b"], "--seeds 'a,b': expected comma-separated integers"),
        (["grid", "--methods", "finetune,nope", "--sequence", "smoke"], "unknown method 'nope'"),
        (["grid", "--methods", "ewc", "--sequence", "smoke", "--set", "nosuchkey=1"], "ewc: unknown coefficient 'nosuchkey'"),
        (["grid", "--methods", "finetune", "--sequence", "smoke", "--seeds", "0,0"], "grid: --seeds lists 0 more than once"),
        (["grid", "--methods", "finetune,finetune", "--sequence", "smoke"], "grid: --methods lists finetune more than once"),
        (["infer"], "give --task ID"),
        (["infer", "--task", "metaworld/nosuch-v3"], "unknown task"),
        (
            ["infer", "--task", "metaworld/hammer-v3", "--backend", "openai", "--base-url", "localhost:1", "--model", "m"],
            "is not an http(s) URL",
        ),
        (
            [
                "infer",
                "--task",
                "metaworld/hammer-v3",
                "--backend",
                "openai",
                "--base-url",
                "http://127.0.0.1:9/v1",
                "--model",
                "m",
                "--timeout",
                "-1",
            ],
            "--timeout must be a positive number",
        ),
        (["leaderboard", "validate", str(tmp_path / "nothing.json")], "cannot read"),
        (["leaderboard", "validate", str(f["truncated"])], "not valid JSON"),
        (["leaderboard", "validate", "/dev/zero"], "/dev/zero: not a regular file"),
        (["leaderboard", "validate", str(f["fifo"])], "fifo.json: not a regular file"),
        (["datasets", "verify", str(f["fifo"])], "not a regular file"),
        (
            [*run, "--method", "l2m", "--set", "backbone=shipped", "--set", f"backbone_file={f['backbone']}"],
            "bb.json: not valid JSON (truncated or edited?)",
        ),
        (["leaderboard", "validate", str(f["deep"])], "nested more than"),
        (["leaderboard", "validate", str(f["spec"])], "protocol.spec.threshold"),
        (["leaderboard", "validate", str(f["odd"])], "is not a success rate of 1 episode (a multiple of 1/1"),
        (["leaderboard", "compare", str(f["truncated"]), str(SUB)], "not valid JSON"),
        (["leaderboard", "compare", str(SUB)], "give two sides"),
        (["leaderboard", "pack", str(SUB)], "give -o"),
        (["leaderboard", "verify"], "give one submission file"),
        (["leaderboard", "verify", str(f["deep"])], "nested more than"),
        (["leaderboard", "verify", str(SUB), "--seeds", "7", "--manifest-dir", str(REPO / "datasets")], "no run with seed 7"),
        # smoke's single final episode per task: a tolerance on P of ±1.5 for one seed, which nothing fails
        (
            ["leaderboard", "verify", str(SUB), "--seeds", "0", "--manifest-dir", str(REPO / "datasets")],
            "wider than P's range, so a rerun could not fail",
        ),
        (["leaderboard", "build", "--submissions", str(tmp_path / "nonexistent")], "is not a folder of submissions"),
        (["leaderboard", "build", "--submissions", str(f["traversal"].parent), "--out", str(work / "boards")], "sequence.name"),
        (["methods", "--show", "nosuch"], "unknown method 'nosuch'"),
        (["experts", "--sequence", "cw99"], "unknown sequence 'cw99'"),
    ]
    before = _files(work, root, tmp_path / "subs-traversal")
    # one process runs the real entry point on every case (the imports are paid once); an exception
    # that escapes `main` is what a user would see as a traceback, and is reported as one
    (tmp_path / "cases.json").write_text(json.dumps([args for args, _ in cases]))
    res = run_cli(["-c", DRIVER, str(tmp_path / "cases.json")], root, cwd=work, python=True)
    assert res.returncode == 0, res.stderr[-2000:]
    for (args, message), out in zip(cases, json.loads(res.stdout.strip().splitlines()[-1])):
        lines = out["stderr"].strip().splitlines()
        where = f"llit-bench {' '.join(args)}: exit {out['code']}, stderr {out['stderr'][-400:]!r}"
        assert out["code"] != 0 and out["traceback"] is None, where
        assert len(lines) <= 1, where  # one line (validate reports its problems on stdout)
        assert message in out["stderr"] or message in out["stdout"], where
    after = _files(work, root, tmp_path / "subs-traversal")
    changed = {p for p in set(before) | set(after) if before.get(p) != after.get(p)}
    assert all("/runs/" in p for p in changed), sorted(changed)  # only a run's own folder may appear
    assert not (tmp_path.parent / "x").exists() and not list(tmp_path.rglob("x-*.md"))
    print(f"{len(cases)} bad inputs tried")
    assert len(cases) >= 40


def test_terminal_controls_in_a_submission_are_printed_escaped(tmp_path):
    """A method name with a newline and an escape sequence cannot print a forged line."""
    from llit_bench.errors import printable

    sub = json.loads(SUB.read_text())
    forged = "x\n\x1b[2K\rleaderboards/submissions/finetune-smoke-smoke.json: valid\u202e"
    sub["runs"][0]["method"]["name"] = forged  # a problem line quotes it
    path = tmp_path / "forged.json"
    path.write_text(json.dumps(sub))
    res = run_cli(["leaderboard", "validate", str(path), "--manifest-dir", str(REPO / "datasets")], tmp_path)
    assert res.returncode == 1
    assert "\x1b" not in res.stdout and "\r" not in res.stdout and "\u202e" not in res.stdout
    assert all(line.startswith(str(path)) for line in res.stdout.splitlines())  # no line of its own
    assert "runs[0].method.name: 'x\\n\\x1b[2K\\r" in res.stdout and "is not a registered method" in res.stdout
    assert printable("a\tb\nc\x1b[0m\u2066") == "a\tb\\x0ac\\x1b[0m\\u2066"
    assert printable("a\nb", keep_newlines=True) == "a\nb"
