"""Leaderboard: validation names the broken field, build is byte-for-byte deterministic, verify reruns."""

import copy
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from llit_bench.errors import LlitError
from llit_bench.grid import GridConfig, grid_table, run_grid
from llit_bench.leaderboard import build, run_sha256, submission_problems, validate_file, verify
from llit_bench.leaderboard.validate import result_problems
from llit_bench.protocol import compute_metrics

from .conftest import REPO, run_cli

pytestmark = pytest.mark.xdist_group("grid")  # one worker builds the session's smoke grid for all of them


@pytest.fixture(scope="module")
def submission(grid, smoke_datasets):
    root, manifest = smoke_datasets
    _, _, packs = grid
    return json.loads((packs / "finetune-smoke-smoke.json").read_text()), manifest.parent, root


def test_grid_skips_finished_runs_and_goes_on_after_a_failure(grid):
    cfg, rows, _ = grid
    assert [(r["method"], r["seed"], r["status"]) for r in rows] == [("finetune", s, "done") for s in (0, 1, 2)]
    again = run_grid(cfg, log=lambda msg: None)
    assert [r["status"] for r in again] == ["skipped (finished)"] * 3
    assert [r["P"] for r in again] == [r["P"] for r in rows]
    assert "finetune        3 seeds  P " in grid_table(again)
    bad = GridConfig(["l2m", "finetune"], [0], "smoke", "smoke", replace(cfg.base, extra={"backbone": "bogus"}))
    log = []
    rows = run_grid(bad, log=log.append)
    assert rows[0]["status"] == "failed" and "l2m: backbone='bogus': expected 'auto' | 'first-task' | 'pretrain'" in rows[0]["error"]
    # the grid went on; a finished cell is not taken as finished under a --set it cannot have
    assert rows[1]["status"] == "failed" and "finetune: unknown coefficient 'backbone'" in rows[1]["error"]
    assert any("l2m seed 0: failed" in line for line in log)


def _write(tmp_path, doc, name="sub.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def test_valid_submission_passes_and_edits_are_named(submission, tmp_path):
    sub, manifests, _ = submission
    assert submission_problems(sub, manifests) == []
    edited = copy.deepcopy(sub)
    edited["runs"][1]["metrics"]["P"] = 0.99
    assert any(p.startswith("runs[1].metrics.P: 0.99 but the success matrix gives") for p in submission_problems(edited, manifests))
    wrong_hash = copy.deepcopy(sub)
    wrong_hash["runs"][0]["datasets"][0]["sha256"] = "0" * 64
    assert any(p.startswith("runs[0].datasets[0].sha256:") for p in submission_problems(wrong_hash, manifests))
    # the same hash, recorded in the manifest as another OpenBLAS kernel's bytes of that dataset, is accepted
    variant = tmp_path / "variant-manifests"
    variant.mkdir()
    doc = json.loads((Path(manifests) / "smoke.json").read_text())
    entry = next(e for e in doc["datasets"] if e["id"] == sub["runs"][0]["datasets"][0]["id"])
    entry["sha256_by_blas"] = {"Haswell": "0" * 64}
    (variant / "smoke.json").write_text(json.dumps(doc))
    assert not any(p.startswith("runs[0].datasets[0].sha256:") for p in submission_problems(wrong_hash, variant))
    old_proto = copy.deepcopy(sub)
    old_proto["runs"][2]["protocol"]["version"] = 0
    assert any(
        p.startswith("runs[2].protocol.version: 0, but protocol smoke is version") for p in submission_problems(old_proto, manifests)
    )
    relabelled = copy.deepcopy(sub["runs"][0])  # seed 0's run, labelled seed 1
    relabelled["seed"] = 1
    assert result_problems(relabelled, manifests) == ["seed: 1, but run_config.seed says the run ran seed 0"]
    mixed = copy.deepcopy(sub)
    mixed["runs"][1]["method"]["config"]["train"]["lr"] = 1e-3
    mixed["runs"][2]["run_config"]["extra"] = {"coef": 1.0}
    problems = submission_problems(mixed, manifests)
    assert "runs[1]: settings differ from runs[0]'s in method.config.train; a submission holds one configuration" in " ".join(problems)
    assert any(p.startswith("runs[2]: settings differ from runs[0]'s in run_config.extra;") for p in problems)
    two_seeds = copy.deepcopy(sub)
    two_seeds["runs"] = two_seeds["runs"][:2]
    assert "runs: 2 seed(s); a submission needs at least 3" in submission_problems(two_seeds, manifests)
    no_matrix = copy.deepcopy(sub)
    del no_matrix["runs"][0]["success_matrix"]
    assert any("runs.0" in p and "success_matrix" in p for p in submission_problems(no_matrix, manifests))
    truncated = tmp_path / "t.json"
    truncated.write_text(json.dumps(sub)[:500])
    res = run_cli(["leaderboard", "validate", str(truncated), "--manifest-dir", str(manifests)], tmp_path)
    assert res.returncode != 0 and "not valid JSON" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = run_cli(["leaderboard", "validate", str(_write(tmp_path, edited)), "--manifest-dir", str(manifests)], tmp_path)
    assert res.returncode == 1 and "metrics.P" in res.stdout
    assert validate_file(_write(tmp_path, sub["runs"][0], "run.json"), manifests) == []  # a single result validates too


def test_build_is_deterministic_and_sorted_by_P(submission, tmp_path):
    sub, manifests, _ = submission
    subs = tmp_path / "submissions"
    subs.mkdir()
    _write(subs, sub, "finetune.json")
    better = copy.deepcopy(sub)
    better["method"] = "l2"
    for r in better["runs"]:
        r["method"]["name"] = "l2"
        r["success_matrix"]["success"] = [[1.0] * len(row) for row in r["success_matrix"]["success"]]
        spec = r["protocol"]["spec"]
        r["metrics"] = compute_metrics(r["success_matrix"]["success"], r["success_matrix"]["steps"], spec["steps_per_task"])
    _write(subs, better, "better.json")
    first = build(subs, tmp_path / "a", manifests, html_page=True)
    second = build(subs, tmp_path / "b", manifests, html_page=True)
    assert [p.name for p in first] == ["smoke-smoke.md", "smoke-smoke.png", "smoke-smoke.html"]
    for a, b in zip(first, second):
        assert a.read_bytes() == b.read_bytes(), a.name
    md = first[0].read_text()
    rows = [ln for ln in md.splitlines() if ln.startswith("| ") and not ln.startswith("| method")]
    assert rows[0].startswith("| l2 | task-agnostic | scratch | 1.000 ± 0.000 [1.000, 1.000]") and rows[1].startswith("| finetune |")
    assert "0,1,2" in rows[1]


def test_verify_reruns_every_seed_and_binds_its_records_to_the_runs(submission, tmp_path):
    sub, manifests, root = submission
    good = _write(tmp_path, sub)
    records = tmp_path / "records"
    keep = tmp_path / "rerun"  # kept: the forgery below is judged on the rerun of its seed made here
    rec = verify(good, root=str(root), manifest_dir=str(manifests), keep=str(keep), records=records, exact=True)
    assert rec["passed"] and rec["exact"] and [s["seed"] for s in rec["seeds"]] == [0, 1, 2]  # every seed by default
    assert all(s["same_dataset_bytes"] for s in rec["seeds"])  # the reruns read the very datasets the runs did
    assert all(s["returns_exact"] is True for s in rec["seeds"])  # every episode return, bit for bit
    assert all(s["max_abs_diff"] == 0.0 and s["first_difference"] is None and s["dP"] == 0.0 for s in rec["seeds"])
    assert rec["seeds"][0]["run_git_revision"] == sub["runs"][0]["git_revision"] and "git_revision" in rec
    assert sorted(p.stem for p in records.glob("*.json")) == sorted(run_sha256(r) for r in sub["runs"])
    # the board counts the runs whose record matches them as they are now
    subs = tmp_path / "subs"
    subs.mkdir()

    def verified_cell(doc, records=records) -> str:
        _write(subs, doc, "finetune.json")
        md = build(subs, tmp_path / "board", manifests, records=records)[0].read_text()
        return next(ln for ln in md.splitlines() if ln.startswith("| finetune |")).split(" | ")[11]

    assert verified_cell(sub) == "3/3 exact, unsigned" and verified_cell(sub, records=None) == "no"
    edited = copy.deepcopy(sub)
    edited["runs"][1]["hardware"]["cpu"] += " "  # one byte, in a field nothing else checks
    assert submission_problems(edited, manifests) == [] and verified_cell(edited) == "2/3 exact, unsigned"
    edited["verified"] = {"passed": True, "seed": 1}  # what a submission says about itself counts for nothing
    assert verified_cell(edited) == "2/3 exact, unsigned"
    # a consistent forgery of one seed: validation cannot tell, an exact rerun can, and says where
    bad = copy.deepcopy(sub)
    r = bad["runs"][1]
    r["success_matrix"]["success"][-1] = [1.0 - x for x in r["success_matrix"]["success"][-1]]
    r["metrics"] = compute_metrics(r["success_matrix"]["success"], r["success_matrix"]["steps"], r["protocol"]["spec"]["steps_per_task"])
    assert submission_problems(bad, manifests) == []  # consistent numbers: only a rerun can tell
    # the same configuration as seed 1's rerun above: verify resumes that finished rerun, not a new one
    rec = verify(_write(tmp_path, bad, "bad.json"), [1], str(root), str(manifests), keep=str(keep), records=records, exact=True)
    (s1,) = rec["seeds"]
    assert not rec["passed"] and s1["max_abs_diff"] == 1.0 and not (records / f"{run_sha256(r)}.json").exists()
    good_last, tasks = sub["runs"][1]["success_matrix"]["success"][-1], r["success_matrix"]["tasks"]
    flipped = [j for j, x in enumerate(good_last) if abs(1.0 - 2 * x) > 1e-9]  # 1 − x ≠ x
    assert s1["first_difference"] == {
        "step": r["success_matrix"]["steps"][-1],
        "task": tasks[flipped[0]],
        "recorded": 1.0 - good_last[flipped[0]],
        "rerun": good_last[flipped[0]],
    }
    assert s1["entries_differing"] == len(flipped) and s1["dP"] == pytest.approx(sub["runs"][1]["metrics"]["P"] - r["metrics"]["P"])
    assert json.loads(Path(s1["rerun"]).read_text())["success_matrix"]["success"][-1] == good_last
    # one return moved in its last bits, every success kept: an exact rerun compares returns too
    nudged = copy.deepcopy(sub)
    rm = nudged["runs"][2]["returns_matrix"]
    rm[0][0] = float(np.nextafter(rm[0][0], np.inf))
    rec = verify(_write(tmp_path, nudged, "nudged.json"), [2], str(root), str(manifests), keep=str(keep), records=records, exact=True)
    (s2,) = rec["seeds"]
    assert not rec["passed"] and s2["entries_differing"] == 0 and s2["returns_exact"] is False and not s2["exact"]


def test_a_submission_without_a_code_link_validates_and_shows_none(submission, tmp_path):
    """`pack` and `grid --pack` default --code to none (their help says so): an unknown link stays empty."""
    sub, manifests, _ = submission
    bare = copy.deepcopy(sub)
    bare["code"] = ""
    assert submission_problems(bare, manifests) == []
    subs = tmp_path / "subs"
    subs.mkdir()
    _write(subs, bare, "finetune.json")
    row = next(ln for ln in build(subs, tmp_path / "board", manifests)[0].read_text().splitlines() if ln.startswith("| finetune |"))
    assert row.rstrip(" |").endswith(sub["submitter"])  # no "()" where the link would be


def test_free_text_renders_as_plain_text_in_both_boards(submission, tmp_path):
    sub, manifests, _ = submission
    evil = copy.deepcopy(sub)
    evil["submitter"] = "<script>alert(1)</script> | x"
    evil["code"] = "javascript:alert(1) | `y`"
    for r in evil["runs"]:
        r["hardware"]["cpu"] = "<img src=x onerror=alert(1)>|cpu"
    subs = tmp_path / "subs"
    subs.mkdir()
    _write(subs, evil, "evil.json")
    md_path, _, html_path = build(subs, tmp_path / "out", manifests, html_page=True)
    md, page = md_path.read_text(), html_path.read_text()
    row = next(ln for ln in md.splitlines() if ln.startswith("| finetune |"))
    assert "<script>" not in md and "<img" not in md and "&lt;script&gt;" in row
    assert row.count(" | ") == 13  # fourteen cells: every pipe in the text is escaped, none splits a cell
    assert "<script>" not in page and "<img" not in page and "&lt;img src=x onerror=alert(1)&gt;|cpu" in page


INERT_CASES = [
    "![t](https://evil.example/t.png)",  # an image
    "[click](https://evil.example)",  # a link
    "[x](javascript:alert(1))",
    "\\[t](https://evil.example)",  # a backslash that would escape the escape
    "<https://evil.example>",  # an autolink
    "https://evil.example/x and www.evil.example",  # GitHub's bare-URL autolinks
    "[t][ref]\n\n[ref]: https://evil.example",  # a reference link, newline included
    "<img src=x onerror=alert(1)>",
    "a | b | c",  # cells
    "`code` *em* _em_ ~~s~~",
]


@pytest.mark.parametrize("text", INERT_CASES)
def test_no_field_renders_as_a_link_image_html_or_cell_through_commonmark(submission, tmp_path, text):
    """The .md board through a real CommonMark renderer (markdown-it-py, tables on, as GitHub renders
    them): a hostile submitter, code link, hardware or method text gives no link, image or HTML token
    and no extra cell, and reads back as the text it was."""
    from markdown_it import MarkdownIt

    sub, manifests, _ = submission
    evil = copy.deepcopy(sub)
    evil["submitter"], evil["code"] = text, text
    for r in evil["runs"]:
        r["hardware"]["cpu"] = text
    subs = tmp_path / "subs"
    subs.mkdir()
    _write(subs, evil, "evil.json")
    md_path = build(subs, tmp_path / "out", manifests)[0]
    tokens = MarkdownIt("commonmark").enable("table").parse(md_path.read_text())
    inline = [c for t in tokens if t.type == "inline" for c in t.children or []]
    assert not [c.type for c in inline if c.type in ("link_open", "image", "html_inline")]
    assert not [t.type for t in tokens if t.type == "html_block"]
    header = next(i for i, t in enumerate(tokens) if t.type == "thead_open")
    n_head = sum(1 for t in tokens[header:] if t.type == "th_open")
    rows = [i for i, t in enumerate(tokens) if t.type == "tr_open" and i > header]
    for i in rows[1:]:  # every body row has the header's cells, no more
        end = next(j for j in range(i, len(tokens)) if tokens[j].type == "tr_close")
        assert sum(1 for t in tokens[i:end] if t.type == "td_open") == n_head
    words = " ".join(text.split())
    cells = ["".join(c.content for c in t.children if c.type == "text").replace("\u200b", "") for t in tokens if t.type == "inline"]
    assert any(words in cell for cell in cells)  # shown as written


def test_verification_tolerances_follow_from_the_episode_counts():
    from llit_bench.leaderboard.verify import passes, tolerances

    lite = tolerances(5, 10, 3)  # lite v3 cw10, three seeds
    assert lite["entry"] == 1.0 and lite["P"] == pytest.approx(3 / 300**0.5) and lite["F"] == pytest.approx(3 / 150**0.5)
    v4 = tolerances(50, 10, 3)
    assert v4["entry"] == pytest.approx(0.3) and v4["P"] == pytest.approx(3 / 3000**0.5)  # ceil(3 · 0.1 · 50) / 50; 0.055
    same = {"exact": True, "max_abs_diff": 0.0, "dP": 0.0, "dF": 0.0}
    noise = {"exact": False, "max_abs_diff": 0.2, "dP": 0.04, "dF": -0.02}
    forged = {"exact": False, "max_abs_diff": 0.2, "dP": -0.2, "dF": 0.0}  # +0.2 on every entry of every seed
    assert passes([same] * 3, lite) and passes([same, noise, same], lite) and not passes([same, noise, same], lite, exact=True)
    assert not passes([forged] * 3, lite)  # |−0.2| > 0.173
    assert passes([forged, same, same], lite)  # one seed forged by 0.2: within 5-episode noise, as the docstring says
    assert not passes([forged, same, same], v4)  # 0.067 > 0.055 at 50 episodes


def test_committed_boards_rebuild_byte_for_byte(tmp_path):
    """`llit-bench leaderboard build` on the committed submissions gives the committed boards."""
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    subs = repo / "leaderboards" / "submissions"
    if not any(subs.glob("*.json")):
        pytest.skip("no committed submissions")
    written = build(
        subs,
        tmp_path,
        repo / "datasets",
        html_page=True,
        references=repo / "leaderboards" / "references",
        records=repo / "leaderboards" / "verifications",
    )
    assert written
    for path in written:
        committed = repo / "leaderboards" / path.name
        assert committed.exists(), f"{committed} is not committed; run llit-bench leaderboard build --html"
        if path.suffix == ".png":  # pixels depend on the font rasteriser; the table is what must match
            import matplotlib.image as mpimg

            assert mpimg.imread(path).shape == mpimg.imread(committed).shape
        else:
            assert path.read_bytes() == committed.read_bytes(), f"{committed} differs from a fresh build"


def _single_task_reference(run: dict, column: int, success: list[float]) -> dict:
    """A single-task result made from one column of a smoke run, with a chosen success curve."""
    ref = copy.deepcopy(run)
    task = ref["sequence"]["tasks"][column]
    ref["sequence"] = {"name": f"single-{task.split('/')[1]}", "tasks": [task]}
    ref["datasets"] = [ref["datasets"][column]]
    steps = [20, 40]  # smoke: δ = 40, an evaluation every 20 steps
    ref["success_matrix"] = {"steps": steps, "tasks": [task], "success": [[x] for x in success]}
    ref["returns_matrix"] = [[0.0] for _ in steps]
    ref["metrics"] = compute_metrics(ref["success_matrix"]["success"], steps, ref["protocol"]["spec"]["steps_per_task"])
    return ref


def test_forward_transfer_against_single_task_references(submission, tmp_path):
    from llit_bench.leaderboard import load_references
    from llit_bench.protocol import Result
    from llit_bench.protocol.transfer import forward_transfer_of

    sub, manifests, _ = submission
    run = copy.deepcopy(sub["runs"][0])
    run["success_matrix"]["success"] = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]]  # steps 20, 40, 60, 80 (smoke: 1 episode)
    run["metrics"] = compute_metrics(run["success_matrix"]["success"], run["success_matrix"]["steps"], 40)
    refs = tmp_path / "refs"
    refs.mkdir()
    # single-<cw10 task> runs are checked against cw10's manifest: here, the smoke collection's
    shutil.copytree(manifests, tmp_path / "man")
    shutil.copy(manifests / "smoke.json", tmp_path / "man" / "cw10.json")
    manifests = tmp_path / "man"
    _write(refs, _single_task_reference(run, 0, [0.0, 1.0]), "a.json")  # AUC^b 0.5
    _write(refs, _single_task_reference(run, 1, [0.0, 0.0]), "b.json")  # AUC^b 0
    version = sub["runs"][0]["protocol"]["version"]
    table = load_references(refs, manifests)
    assert table == {("smoke", version, "metaworld/faucet-close-v3"): 0.5, ("smoke", version, "metaworld/window-close-v3"): 0.0}
    # task 0: AUC 0.5 → (0.5 − 0.5) / 0.5 = 0; task 1: AUC 0.5 → (0.5 − 0) / 1 = 0.5
    assert forward_transfer_of(Result.from_dict(run), table) == pytest.approx((0.0 + 0.5) / 2)
    joint = copy.deepcopy(run)
    joint["method"]["joint"] = True
    assert forward_transfer_of(Result.from_dict(joint), table) is None
    assert (
        forward_transfer_of(Result.from_dict(run), {k: v for k, v in table.items() if "window" not in k[2]}) is None
    )  # a task without a reference
    # the board shows FT with references and "–" without
    subs = tmp_path / "subs"
    subs.mkdir()
    _write(subs, sub, "finetune.json")
    with_refs = build(subs, tmp_path / "with", manifests, references=refs)[0].read_text()
    without = build(subs, tmp_path / "without", manifests)[0].read_text()
    row = lambda md: next(ln for ln in md.splitlines() if ln.startswith("| finetune |")).split(" | ")  # noqa: E731
    expected = np.mean([forward_transfer_of(Result.from_dict(r), table) for r in sub["runs"]])
    assert row(with_refs)[8].startswith(f"{expected:.3f} ± ") and row(without)[8] == "–"
    # a reference that is not a single-task run is refused by path
    _write(refs, run, "c.json")
    with pytest.raises(LlitError, match=r"c\.json: a forward-transfer reference is a single-task run"):
        load_references(refs, manifests)


def test_sign_flip_p_is_exact():
    from llit_bench.leaderboard import sign_flip_p

    assert sign_flip_p([1.0, 1.0, 1.0]) == 0.25  # 3 seeds, all one way: the smallest p there is
    assert sign_flip_p([3.0, 1.0, 2.0, 2.0]) == 0.125
    assert sign_flip_p([2.0, -1.0, 1.0]) == 0.75  # |±2 ±1 ±1| ≥ 2 in 6 of the 8 patterns
    assert sign_flip_p([1.0, -1.0]) == 1.0 and sign_flip_p([0.0, 0.0, 0.0]) == 1.0
    assert sign_flip_p([0.3]) == 1.0  # one seed: both sign patterns give |0.3| (scipy refuses a single value)
    with pytest.raises(LlitError, match="more than 16"):
        sign_flip_p(np.ones(17))


def test_compare_pairs_the_seeds_and_says_what_three_seeds_can_show(tmp_path):
    from llit_bench.leaderboard import compare, format_comparison, runs_of

    subs = REPO / "leaderboards" / "submissions"
    a, b = runs_of(str(subs / "agem-smoke-smoke.json")), runs_of(str(subs / "finetune-smoke-smoke.json"))
    c = compare(a, b)
    assert (c["A"], c["B"], c["seeds"], c["protocol"]) == ("agem", "finetune", [0, 1, 2], f"smoke v{a[0].protocol.version}")
    for m in ("P", "F", "G"):
        by_a, by_b = ({r.seed: r.metrics[m] for r in runs} for runs in (a, b))
        d = np.array([by_a[s] - by_b[s] for s in (0, 1, 2)])
        r = c["metrics"][m]
        assert np.allclose(r["diff"], d) and np.isclose(r["mean"], d.mean()) and np.isclose(r["std"], d.std(ddof=1))
        assert r["interval"][0] <= r["mean"] <= r["interval"][1]
        assert r["A_better"] == int(((d < 0) if m in ("F", "G") else (d > 0)).sum())
        assert r["p"] >= 0.25  # three seeds: never below 2 / 2^3
    assert "smallest possible p is 0.25" in format_comparison(c) and "too narrow to trust" in format_comparison(c)
    assert c["same_data"] == [True, True, True] and "dataset bytes" not in format_comparison(c)
    other_kernel = copy.deepcopy(a)
    other_kernel[0].datasets[0]["sha256"] = "0" * 64  # that seed's A run read another kernel's collection
    d = compare(other_kernel, b)
    assert d["same_data"].count(False) == 1 and "the same dataset bytes on 2 of 3" in format_comparison(d)
    assert all(ma == mb for ma, mb in c["machines"]) and "machine kinds" not in format_comparison(c)
    other_machine = copy.deepcopy(a)
    zen1 = min(other_machine, key=lambda r: r.seed)  # seed 0's A run on a CPU without AVX-512 or bf16 units
    zen1.hardware = {**zen1.hardware, "torch_cpu_capability": "AVX2", "device": {**zen1.hardware.get("device", {}), "bf16": False}}
    text = format_comparison(compare(other_machine, b))
    assert "1 of 3 pairs ran on two machine kinds (seed 0: A on " in text and "(AVX2, no bf16 units), B on" in text
    # a difference of float noise (0.56 against 0.5599999999999999, as stored results hold) is a tie, not a win
    noisy = copy.deepcopy(a)
    for ra, rb in zip(sorted(noisy, key=lambda r: r.seed), sorted(b, key=lambda r: r.seed)):
        ra.metrics["P"] = rb.metrics["P"] + (1e-16 if ra.seed != 2 else 0.1)
    tied = compare(noisy, b)
    t = tied["metrics"]["P"]
    assert (t["A_better"], t["tied"]) == (1, 2) and t["diff"][:2] == [0.0, 0.0] and t["p"] == 1.0
    text = format_comparison(tied)
    assert "P " in text and "(2 tied)" in text
    # a quoted glob of result files is the same side as the submission that holds them
    for r in a:
        (tmp_path / f"agem-seed{r.seed}.json").write_text(r.to_json())
    assert compare(runs_of(str(tmp_path / "agem-seed*.json")), b)["metrics"] == c["metrics"]
    # like with like only; seeds in common; one run per seed
    other = copy.deepcopy(b)
    for r in other:
        r.protocol.version += 1
    with pytest.raises(LlitError, match="different sequences or protocol versions"):
        compare(a, other)
    with pytest.raises(LlitError, match="no seed in common"):
        compare(a[:1], [r for r in b if r.seed != a[0].seed])
    with pytest.raises(LlitError, match="two runs of one seed"):
        compare(a + a[:1], b)
    with pytest.raises(LlitError, match="names no file"):
        runs_of(str(tmp_path / "nothing-*.json"))
    out = run_cli(["leaderboard", "compare", str(subs / "agem-smoke-smoke.json"), str(subs / "finetune-smoke-smoke.json")], tmp_path)
    assert out.returncode == 0 and out.stdout.startswith("agem − finetune on smoke · smoke v") and "sign-flip p" in out.stdout


def test_a_board_of_fewer_seeds_than_the_rule_is_refused_or_built_as_a_preview(tmp_path):
    """One seed is not a board: refused under the rule, and with --min-seeds 1 built and marked as a preview."""
    sub = json.loads((REPO / "leaderboards" / "submissions" / "finetune-smoke-smoke.json").read_text())
    sub["runs"] = sub["runs"][:1]
    subs = tmp_path / "subs"
    subs.mkdir()
    _write(subs, sub, "finetune.json")
    with pytest.raises(LlitError, match="a submission needs at least 3"):
        build(subs, tmp_path / "strict", REPO / "datasets")
    md = build(subs, tmp_path / "preview", REPO / "datasets", min_seeds=1)[0].read_text()
    assert md.startswith("# smoke · smoke (preview)") and "**Preview, not a leaderboard**" in md


def test_marks_say_where_a_method_uses_language():
    """The board marks language at evaluation (llit-descriptor, cotasp) apart from language in
    training only (the task-agnostic llit), from the committed preview submissions."""
    from llit_bench.leaderboard.build import summarise

    preview = Path(__file__).resolve().parents[1] / "leaderboards" / "archive" / "lite-v4" / "submissions"
    marks = {
        n: summarise(json.loads((preview / f"{n}-cw10-lite.json").read_text()))["marks"]
        for n in ("llit", "llit-descriptor", "cotasp", "l2m")
    }
    assert marks == {
        "llit": "language in training only (task level, local)",
        "llit-descriptor": "language (task level, local)",
        "cotasp": "language (task descriptions)",
        "l2m": "",
    }


def test_the_hardware_column_names_each_machine_kind_a_rows_seeds_ran_on():
    from llit_bench.leaderboard.build import machine_of

    avx512 = {"cpu": "AMD EPYC", "torch_cpu_capability": "AVX512", "device": {"type": "cpu", "bf16": True}}
    avx2 = {"cpu": "AMD EPYC", "torch_cpu_capability": "AVX2", "device": {"type": "cpu", "bf16": False}}
    assert machine_of(avx512) == "AMD EPYC (AVX512, bf16 units)" and machine_of(avx2) == "AMD EPYC (AVX2, no bf16 units)"
    assert machine_of({"cpu": "Intel(R) Xeon(R) Processor"}) == "Intel(R) Xeon(R) Processor"  # older results record less
    assert machine_of({}) == "?"
    portable = avx512 | {"torch_cpu_capability": "AVX2", "device": {"type": "cpu", "bf16": False}, "numerics": "portable"}
    assert machine_of(portable | {"cpu_flags": ["avx2", "avx512f"]}) == "AMD EPYC (AVX512 machine, portable numerics)"
    assert machine_of(portable | {"cpu_flags": ["avx2"]}) == "AMD EPYC (AVX2 machine, portable numerics)"


def test_where_a_checkout_kept_the_language_cache_is_not_a_setting():
    """llit's committed preview seeds 0 and 1 ran from two checkouts whose language-cache paths differ:
    they pack as one configuration; a changed text does not."""
    from llit_bench.language.inference import cache_location

    assert cache_location(REPO / "llit_bench" / "language" / "cache.json") == "llit_bench/language/cache.json"
    assert cache_location("/elsewhere/cache.json") == "/elsewhere/cache.json"
    sub = json.loads(
        (REPO / "leaderboards" / "archive" / "lite-v4" / "superseded" / "submissions" / "llit-shared-cw10-lite.json").read_text()
    )
    caches = {r["method"]["config"]["language"]["tasks"]["metaworld/hammer-v3"]["provenance"]["content"]["cache"] for r in sub["runs"]}
    assert len(sub["runs"]) >= 2 and len(caches) >= 2  # the runs do record other paths
    assert not [p for p in submission_problems(sub, REPO / "datasets", min_seeds=1) if "settings differ" in p]
    edited = copy.deepcopy(sub)
    edited["runs"][1]["method"]["config"]["language"]["tasks"]["metaworld/hammer-v3"]["content"] = "another text"
    assert any(
        "settings differ from runs[0]'s in method.config.language" in p for p in submission_problems(edited, REPO / "datasets", min_seeds=1)
    )


def test_the_setting_and_the_method_are_the_registry_s_not_the_result_s():
    from pathlib import Path

    from llit_bench.leaderboard.validate import result_problems

    repo = Path(__file__).resolve().parent.parent
    run = json.loads((repo / "leaderboards/archive/lite-v4/submissions/llit-descriptor-cw10-lite.json").read_text())["runs"][0]
    assert run["method"]["setting"] == "task-descriptor" and not [p for p in result_problems(run) if "method." in p]
    run["method"]["setting"] = "task-agnostic"  # a descriptor method ranked among the task-agnostic
    (problem,) = [p for p in result_problems(run) if "method." in p]
    assert problem == "method.setting: 'task-agnostic', but the registry's llit-descriptor with this config is 'task-descriptor'"
    run["method"]["name"] = "../../<b>x</b>"
    assert "method.name: '../../<b>x</b>' is not a registered method (llit-bench methods lists them)" in result_problems(run)


def test_a_results_setting_rule_is_the_one_its_record_implies():
    """llit told a task's text records which rule gave its setting (issue 42: the `space` level is
    task-agnostic only where every task's text is the same); validate recomputes it from the record."""
    from llit_bench.leaderboard.validate import result_problems
    from llit_bench.methods import from_record, method_class

    run = json.loads((REPO / "leaderboards/archive/lite-v4/submissions/llit-descriptor-cw10-lite.json").read_text())["runs"][0]
    cfg, lang = from_record("llit-descriptor", run["method"]["config"]), run["method"]["config"]["language"]
    rule_of = method_class("llit-descriptor").rule_of_record
    assert rule_of(cfg, run["method"]["config"]) == ("task-descriptor", "told the evaluated task's task-level text")
    lang["level"] = "space"
    texts = {(t["content"], t["tips"]) for t in lang["tasks"].values()}  # 9: two tasks got the same text
    assert rule_of(cfg, run["method"]["config"]) == (
        "task-descriptor",
        f"told the evaluated task's space-level text, which differs between the sequence's tasks ({len(texts)} texts)",
    )
    for t in lang["tasks"].values():
        t["content"], t["tips"] = "the same", "1. the same"
    setting, rule = rule_of(cfg, run["method"]["config"])
    assert setting == "task-agnostic" and rule.endswith("one and the same for every task of the sequence: it tells nothing")
    run["method"] |= {"setting": setting, "setting_rule": rule}
    assert not [p for p in result_problems(run) if "method." in p]
    run["method"]["setting_rule"] = "told nothing"  # a rule the record does not imply
    (problem,) = [p for p in result_problems(run) if "method." in p]
    assert problem == f"method.setting_rule: 'told nothing', but the rule for this config is {rule!r}"
    infer = method_class("llit").rule_of_record(from_record("llit", run["method"]["config"] | {}), {})
    assert infer[0] == "task-agnostic" and infer[1].startswith("infers the task from the observations")


def test_a_copied_run_under_another_submitter_is_refused(tmp_path):
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    subs = tmp_path / "subs"
    subs.mkdir()
    original = json.loads((repo / "leaderboards/submissions/finetune-smoke-smoke.json").read_text())
    (subs / "a-finetune.json").write_text(json.dumps(original))
    copy = original | {"submitter": "someone else"}
    copy["runs"] = [dict(r, timing={"wall_seconds_this_process": 1.0}) for r in original["runs"]]  # other bytes, same run
    (subs / "b-finetune.json").write_text(json.dumps(copy))
    with pytest.raises(LlitError, match=r"b-finetune.json runs\[0\] is the run of a-finetune.json runs\[0\] .*remove the copy"):
        build(subs, tmp_path / "out", repo / "datasets")


def _record_for(run: dict, success=None, returns=None, **fields) -> dict:
    """A verification record of `run` whose evidence is `success`/`returns` (default: the run's own)."""
    evidence = {"success": success or run["success_matrix"]["success"], "returns": returns or run.get("returns_matrix")}
    rec = {"protocol": f"{run['protocol']['id']} v{run['protocol']['version']}", "passed": True, "exact": True, "rule": "exact"}
    return rec | fields | {"run": {"seed": run["seed"], "run_sha256": run_sha256(run), "exact": True, "evidence": evidence}}


def test_build_recomputes_a_verification_from_its_evidence_not_its_flags(tmp_path):
    from pathlib import Path

    from llit_bench.leaderboard.build import verified_cell

    repo = Path(__file__).resolve().parent.parent
    sub = json.loads((repo / "leaderboards/submissions/finetune-smoke-smoke.json").read_text())
    records = tmp_path / "records"
    records.mkdir()
    runs = sub["runs"]
    for run in runs:
        (records / f"{run_sha256(run)}.json").write_text(json.dumps(_record_for(run)))
    assert verified_cell(sub, records) == "3/3 exact, unsigned"
    # edited evidence, flags left saying exact and passed: counted as what the evidence shows
    moved = json.loads(json.dumps(runs[0]["success_matrix"]["success"]))
    moved[-1][0] = 1.0 - moved[-1][0]
    (records / f"{run_sha256(runs[0])}.json").write_text(json.dumps(_record_for(runs[0], success=moved)))
    assert verified_cell(sub, records) == "3/3, unsigned"  # within smoke's (wide) bounds, but no longer exact
    # a genuine record filed under another run's hash: bound to a run_sha256 that is not the file's
    genuine = _record_for(runs[1])
    (records / f"{run_sha256(runs[0])}.json").write_text(json.dumps(genuine))
    assert verified_cell(sub, records) == "2/3 exact, unsigned"
    # no evidence (a record from before evidence, or a forged one): nothing
    (records / f"{run_sha256(runs[2])}.json").write_text(
        json.dumps({**_record_for(runs[2]), "run": {"run_sha256": run_sha256(runs[2]), "exact": True}})
    )
    assert verified_cell(sub, records) == "1/3 exact, unsigned"


def test_signed_records_count_only_for_allowed_signers(tmp_path):
    import shutil
    import subprocess
    from pathlib import Path

    from llit_bench.leaderboard import records as rec_mod
    from llit_bench.leaderboard.build import verified_cell

    if shutil.which("ssh-keygen") is None:
        pytest.skip("no ssh-keygen")
    repo = Path(__file__).resolve().parent.parent
    sub = json.loads((repo / "leaderboards/submissions/finetune-smoke-smoke.json").read_text())
    keys = {}
    for who in ("verifier", "stranger"):
        subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-C", who, "-f", str(tmp_path / who)], check=True)
        keys[who] = tmp_path / who
    allowed = tmp_path / "allowed_signers"
    allowed.write_text(
        "verifier "
        + (tmp_path / "verifier.pub").read_text().split(" ", 2)[0]
        + " "
        + (tmp_path / "verifier.pub").read_text().split()[1]
        + "\n"
    )
    records = tmp_path / "records"
    records.mkdir()
    for run, who in zip(sub["runs"], ("verifier", "verifier", "stranger")):
        path = records / f"{run_sha256(run)}.json"
        path.write_text(json.dumps(_record_for(run)))
        rec_mod.sign(path, keys[who])
    assert rec_mod.signer(records / f"{run_sha256(sub['runs'][0])}.json", allowed) == "verifier"
    assert verified_cell(sub, records, allowed) == "2/3 exact, signed verifier"  # the stranger's key is not listed
    first = records / f"{run_sha256(sub['runs'][0])}.json"
    first.write_text(first.read_text().replace('"passed": true', '"passed": true '))  # one byte more: the signature no longer holds
    assert rec_mod.signer(first, allowed) is None
    assert verified_cell(sub, records, allowed) == "1/3 exact, signed verifier"
    assert verified_cell(sub, records) == "3/3 exact, unsigned"  # without allowed signers: counted, and said to be unsigned


def test_the_fresh_goal_cell_gives_the_gap_to_p_and_flags_one_beyond_twice_its_episode_se():
    from llit_bench.leaderboard.build import _fmt_fresh, _fresh_gap
    from llit_bench.protocol.result import Result

    runs = json.loads((REPO / "leaderboards" / "submissions" / "finetune-smoke-smoke.json").read_text())["runs"]
    assert _fresh_gap([Result.from_dict(r) for r in runs]) is None  # smoke has no fresh goals: "–"
    made = []
    for r, (p, fresh) in zip(copy.deepcopy(runs), [(0.9, 0.5), (0.9, 0.5), (0.9, 0.5)]):
        tasks = len(r["success_matrix"]["tasks"])
        r["metrics"]["P"], r["success_matrix"]["success"][-1] = p, [p] * tasks
        r["success_matrix"]["episodes"] = [[50] * tasks for _ in r["success_matrix"]["steps"]]
        r["fresh_goals"] = {"P": fresh, "success": [fresh] * tasks, "episodes": 50}
        made.append(Result.from_dict(r))
    mean, gap, se = _fresh_gap(made)
    one = (0.9 * 0.1 / 50 * tasks) ** 0.5 / tasks, (0.5 * 0.5 / 50 * tasks) ** 0.5 / tasks  # each seed's P_se, fixed and fresh
    assert mean == pytest.approx(0.5) and gap == pytest.approx(0.4) and se == pytest.approx((3 * (one[0] ** 2 + one[1] ** 2)) ** 0.5 / 3)
    assert _fmt_fresh((mean, gap, se)).endswith(", fitted?)") and "fitted" not in _fmt_fresh((0.88, 0.02, 0.02))


def test_a_board_row_with_no_rerun_says_no_under_a_tight_protocol(tmp_path):
    """Under lite the pooled bound is below 1, so the pooled check must not average an empty set."""
    import warnings
    from pathlib import Path

    from llit_bench.leaderboard.build import verified_cell

    repo = Path(__file__).resolve().parent.parent
    sub = json.loads((repo / "leaderboards/submissions/finetune-smoke-smoke.json").read_text())
    sub["protocol"] = "lite"
    (tmp_path / "records").mkdir()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert verified_cell(sub, tmp_path / "records") == "no"
