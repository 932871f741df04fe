"""The `llit-bench` command line: parses arguments and calls the library; nothing else lives here."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import __version__
from .errors import Interrupted, LlitError, printable

DEVICE_CHOICES = "auto|cpu|cuda|cuda:N"  # as `device.DEVICE_CHOICES` (not imported: `--help` stays free of torch)
# as `protocol.spec.protocol_ids()`, read from the folder for the same reason
PROTOCOL_HELP = ", ".join(sorted(p.stem for p in (Path(__file__).parent / "protocol" / "files").glob("*.json"))) + " (default lite)"


def _cmd_tasks(args: argparse.Namespace) -> int:
    from .tasks import get_task, list_tasks

    if args.show:
        card = get_task(args.show)
        print(json.dumps(card.to_dict(), indent=2) if args.json else card_text(card))
        return 0
    for tid in list_tasks(args.domain):
        card = get_task(tid)
        print(
            f"{tid:42s} obs {len(card.obs_descriptions['space']):3d}  act {len(card.action_descriptions['space']):2d}  horizon {card.horizon:4d}  {card.summary}"
        )
    return 0


def card_text(card) -> str:
    """A task card for reading: what it is, how success is judged, and each dimension's text at both levels."""
    lines = [
        f"{card.id}: {card.summary}",
        f"  env {card.env_id}, horizon {card.horizon}, success when {card.success.describe()}, returns / {card.reward_scale:g}",
    ]
    if card.notes:
        lines.append(f"  note: {card.notes}")
    for what, texts in (("observation", card.obs_descriptions), ("action", card.action_descriptions)):
        lines.append(f"  {what} dimensions ({len(texts['space'])}): space level | task level")
        for i, (space, task) in enumerate(zip(texts["space"], texts["task"])):
            lines.append(f"    {i:3d}  {space}" + ("" if task == space else f"  |  {task}"))
    return "\n".join(lines)


def _cmd_sequences(args: argparse.Namespace) -> int:
    from .tasks import SEQUENCE_DOCS, SEQUENCES, get_sequence

    for name, doc in SEQUENCE_DOCS.items():
        tasks = SEQUENCES.get(name) or get_sequence("mixed-6-s0")
        shown = ", ".join(t.split("/", 1)[1] for t in tasks[:10]) + (" …" if len(tasks) > 10 else "")
        label = name if name in SEQUENCES else f"{name} (mixed-6-s0 shown)"
        print(f"{label}: {len(tasks)} tasks; {doc}\n    {shown}")
    return 0


def _cmd_collect(args: argparse.Namespace) -> int:
    from .collect import CollectConfig, collect, register_external, tasks_for

    if args.dataset:
        entry = register_external(args.dataset, root=args.root, manifest=args.manifest or str(Path(args.manifest_dir) / "external.json"))
        print(f"accepted {entry['id']} as task {entry['task']} ({entry['episodes']} episodes); manifest updated")
        return 0
    tasks = tasks_for(args.sequence, args.task)
    manifest = args.manifest or str(Path(args.manifest_dir) / f"{args.sequence or 'tasks'}.json")
    cfg = CollectConfig(
        tasks=tasks,
        quality=args.quality,
        episodes=args.episodes,
        seed=args.seed,
        workers=args.workers,
        horizon=args.horizon,
        overwrite=args.overwrite,
        root=args.root,
        manifest=manifest,
        progress=not args.no_progress,
    )
    written = collect(cfg)
    from .store import shipped_manifest

    print(f"{len(written)} dataset(s) written" + ("" if shipped_manifest(manifest) else f"; manifest {manifest}"))
    return 0


def _cmd_datasets(args: argparse.Namespace) -> int:
    from .store import add_blas_variant, is_collected, manifest_files, read_manifest, verify_dataset

    if args.action == "add-variant":
        if len(args.manifests) != 1:
            raise LlitError("datasets add-variant: give one manifest file (e.g. datasets/cw10.json)")
        for line in add_blas_variant(args.manifests[0], args.root):
            print(line)
        return 0
    paths = [Path(p) for p in args.manifests] or manifest_files(args.manifest_dir)
    paths = [p for p in paths if p.name != "expert_success.json"]
    if not paths:
        raise LlitError(f"no manifests in {args.manifest_dir}; collect first (`llit-bench collect --sequence smoke`)")
    if args.action == "list":
        for p in paths:
            for e in read_manifest(p)["datasets"]:
                print(
                    f"{p.name:18s} {e['id']:52s} {e['episodes']:5d} eps {e['steps']:8d} steps {e['size_bytes'] / 1e6:8.1f} MB  {e['sha256'][:12]}"
                )
        return 0
    problems = []
    for p in paths:
        try:
            entries = read_manifest(p)["datasets"]
        except (OSError, ValueError) as e:
            problems.append(f"{p}: unreadable manifest ({e})")
            continue
        if not args.manifests and not args.strict:  # the whole folder: what was never collected here is not a failure
            kinds: dict[str, list] = {}
            for e in entries:
                kinds.setdefault(e["id"].rpartition("/")[2], []).append(e)
            for kind, group in kinds.items():
                absent = [e for e in group if not is_collected(e, args.root)]
                if absent:
                    print(
                        f"{p}: {kind} not collected here ({len(group) - len(absent)} of {len(group)} on disk; "
                        f"`llit-bench collect --sequence {p.stem} --quality {kind.rpartition('-v')[0]}`)"
                    )
                    entries = [e for e in entries if e not in absent]
            if not entries:
                continue
        found = [line for e in entries if (line := verify_dataset(e, args.root))]
        problems += found
        print(f"{p}: {len(entries) - len(found)}/{len(entries)} datasets ok")
    for line in problems:
        print(line, file=sys.stderr)
    return 1 if problems else 0


def _cmd_experts(args: argparse.Namespace) -> int:
    from .collect.experts import measure_experts
    from .collect.runner import tasks_for

    measure_experts(tasks_for(args.sequence, args.task), args.episodes, args.horizons, args.output, workers=args.workers, seed=args.seed)
    return 0


def _coefficients(pairs: list[str] | None) -> dict:
    """`--set key=value` pairs: the value as JSON (100, 0.5, true, [1, 2]), else as a plain string (pretrain)."""
    extra = {}
    for kv in pairs or []:
        key, eq, value = kv.partition("=")
        if not key or not eq or not value:
            raise LlitError(f"--set {kv!r}: expected key=value, e.g. --set coef=100 or --set backbone=pretrain")
        try:
            extra[key] = json.loads(value)
        except ValueError:
            extra[key] = value
    return extra


def _cmd_run(args: argparse.Namespace) -> int:
    from .runner import RunConfig, Stopped, run, summary_table
    from .runner.config_file import read_run_config, to_toml
    from .runner.run import twin_configs

    given = vars(args)
    fields = read_run_config(given["config"]) if "config" in given else {}
    renamed = {"no_resume": ("resume", False), "no_progress": ("progress", False)}
    for dest, (name, value) in renamed.items():
        if dest in given:
            fields[name] = value
    same = ("method", "sequence", "protocol", "seed", "out", "root", "manifest_dir", "allow_dataset_mismatch", "eval_workers", "goals")
    fields |= {k: given[k] for k in (*same, "overwrite", "max_steps", "device", "logger") if k in given}
    if "twins" in given:
        fields["twins"] = [m for m in given["twins"].split(",") if m]
    fields["extra"] = fields.get("extra", {}) | _coefficients(given.get("set"))
    missing = [k for k in ("method", "sequence") if k not in fields]
    if missing:
        raise LlitError(f"run: give --{missing[0]} (or `{missing[0]}` in a --config file)")
    cfg = RunConfig(**fields)
    if given.get("print_config"):
        from .methods import method_config

        method_config(cfg.method, cfg.extra)  # the coefficients as `run` will check them
        print(to_toml(cfg), end="")
        return 0
    result = run(cfg)  # checks the config first: a typo in --set fails before any data is read
    if isinstance(result, Stopped):
        print(f"stopped at step {result.stopped_at}; resume with the same command (checkpoint {result.checkpoint})")
        return 0
    print(summary_table(result))
    print(f"result: {cfg.run_dir() / 'result.json'}")
    for twin in twin_configs(cfg):
        print(f"twin result ({twin.method}, the same training): {twin.run_dir() / 'result.json'}")
    if (cfg.run_dir() / "success.png").exists():
        print(f"plot: {cfg.run_dir() / 'success.png'}")
    return 0


def _ints(text: str, flag: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",")]
    except ValueError:
        raise LlitError(f"{flag} {text!r}: expected comma-separated integers, e.g. {flag} 0,1,2") from None
    if any(v < 0 for v in values):
        raise LlitError(f"{flag} {text!r}: seeds are 0 or more")
    return values


def _cmd_grid(args: argparse.Namespace) -> int:
    from .grid import GridConfig, grid_table, run_grid
    from .runner import RunConfig, check_config
    from .runner.config_file import read_run_config

    given = vars(args)
    methods = [m for m in args.methods.split(",") if m]
    fields = read_run_config(given["config"]) if "config" in given else {}
    for key in ("method", "seed", "twins"):  # a grid's cells come from its own flags
        if key in fields:
            raise LlitError(f"grid --config {given['config']}: `{key}` comes from --methods and --seeds; remove it from the file")
    if "no_progress" in given:
        fields["progress"] = False
    same = ("sequence", "protocol", "out", "root", "manifest_dir", "eval_workers", "device", "goals")
    fields |= {k: given[k] for k in same if k in given}
    fields["extra"] = fields.get("extra", {}) | _coefficients(given.get("set"))
    if "sequence" not in fields:
        raise LlitError("grid: give --sequence (or `sequence` in a --config file)")
    base = RunConfig(method=methods[0] if methods else "", **fields)
    cfg = GridConfig(
        methods,
        _ints(args.seeds, "--seeds"),
        base.sequence,
        base.protocol,
        base,
        given.get("pack"),
        args.submitter,
        args.code,
        executor=args.executor,
        address=given.get("address"),
        cpus_per_cell=args.cpus_per_cell,
        gpus_per_cell=args.gpus_per_cell,
        twins=not given.get("no_twins", False),
    )
    for m in methods:  # every cell's method and --set checked before the first run, not after an hour
        check_config(RunConfig(**{**vars(base), "method": m}))
    rows = run_grid(cfg)
    print(grid_table(rows))
    failed = [r for r in rows if r["status"] == "failed"]
    return 1 if failed else 0


def _cmd_routing(args: argparse.Namespace) -> int:
    from .leaderboard.validate import read_json
    from .methods.routing import hijack_table
    from .protocol.result import Result

    print(hijack_table(Result.from_dict(read_json(Path(args.result)))))
    return 0


def _cmd_methods(args: argparse.Namespace) -> int:
    from .methods import METHODS, field_docs, method_class, method_config, method_doc, method_setting, preset_defaults
    from .methods.config import type_name

    if args.show:
        cls, preset = method_class(args.show), preset_defaults(args.show)
        print(f"{args.show}: {method_doc(args.show)}")
        docs, defaults, ranges = field_docs(cls.Config), method_config(args.show).to_dict(), cls.Config.field_ranges()
        for key, tp in cls.Config.field_types().items():
            allowed = f", {ranges[key]}" if key in ranges else ""
            mark = " (this preset's)" if key in preset else ""
            print(f"  {key} ({type_name(tp)}{allowed}) = {defaults[key]!r}{mark}\n      {docs.get(key, '')}")
        if not defaults:
            print("  no coefficients")
        return 0
    for name in METHODS:
        print(f"{name:20s} [{method_setting(name)}] {method_doc(name)}")
    print(
        "\nsetting: what a method receives at evaluation (llit-descriptor at --set level=space: task-agnostic where every task's text is the same)"
    )
    return 0


def _cmd_infer(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .language import task_language
    from .language.backends import make_backend
    from .language.grounding import ground
    from .tasks import get_sequence, get_task, list_tasks

    if args.all:
        tasks = list_tasks()
    elif args.sequence:
        tasks = list(get_sequence(args.sequence))
    elif args.task:
        tasks = [get_task(t).id for t in args.task]
    else:
        raise LlitError("infer: give --task ID [ID ...], --sequence NAME or --all")
    levels = ["space", "task"] if args.level == "both" else [args.level]
    kwargs = {"base_url": args.base_url, "model": args.model, "timeout": args.timeout} if args.backend == "openai" else {}
    if args.backend == "openai":
        from .language.backends import OpenAIBackend

        OpenAIBackend(**kwargs)  # checks the URL and the timeout now, not at the first cache miss
    llm = []  # one backend for every task: the local model loads once

    def backend():
        if not llm:
            llm.append(make_backend(args.backend, **kwargs))
        return llm[0]

    from tqdm import tqdm

    todo = [(t, lv) for t in tasks for lv in levels]
    texts: dict[str, dict[str, tuple[str, str]]] = {lv: {} for lv in levels}
    for task, level in tqdm(todo, desc="infer", disable=len(todo) < 3, file=sys.stderr):
        cache = Path(args.cache) if args.cache else None
        lang = task_language(task, level, args.backend, cache=cache, refresh=args.refresh, backend_kwargs=kwargs, llm=backend)
        texts[level][task] = (lang.content, lang.tips)
        if len(todo) >= 3 and not args.show:
            continue
        print(f"# {task} ({level} descriptions, {lang.provenance['content'].get('backend')}: {lang.provenance['content'].get('model')})")
        print(f"content: {lang.content}")
        print("tips:")
        print("  " + lang.tips.replace("\n", "\n  "))
        if not args.no_grounding:
            g = ground(get_task(task), level, lang.tips)
            print("grounding (dimension: bound tip, cosine):")
            for i, (text, sim) in enumerate(zip(g.texts, g.similarity)):
                print(f"  {i:2d} {text}  [{sim:.2f}]")
    for level, by_task in texts.items():
        if len(by_task) >= 2:
            print(shared_texts(level, by_task))
    return 0


def shared_texts(level: str, by_task: dict[str, tuple[str, str]]) -> str:
    """One line: how many distinct (content, tips) texts the tasks get at `level`, and which tasks
    share one (a method told the text cannot tell those apart by it; the setting rule counts the same)."""
    groups: dict[tuple[str, str], list[str]] = {}
    for task, text in by_task.items():
        groups.setdefault(text, []).append(task)
    if len(groups) == 1:
        return f"{level}-level text: one and the same for all {len(by_task)} tasks"
    shared = [ts for ts in groups.values() if len(ts) > 1]
    line = f"{level}-level text: {len(groups)} distinct over {len(by_task)} tasks"
    return line + ("; the same text for " + "; ".join(", ".join(ts) for ts in shared) if shared else "")


def _leaderboard_validate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from . import leaderboard as lb

    bad = 0
    for f in args.files:
        problems = lb.validate_file(Path(f), args.manifest_dir, args.min_seeds)
        for p in problems:
            print(printable(f"{f}: {p}"))
        if not problems:
            print(printable(f"{f}: valid"))
        bad += bool(problems)
    return 1 if bad else 0


def _leaderboard_build(args: argparse.Namespace) -> int:
    from pathlib import Path

    from . import leaderboard as lb

    for path in lb.build(
        Path(args.submissions),
        Path(args.out),
        args.manifest_dir,
        html_page=args.html,
        references=Path(args.references),
        records=Path(args.records),
        min_seeds=args.min_seeds,
        allowed_signers=Path(args.allowed_signers) if args.allowed_signers else None,
    ):
        print(path)
    return 0


def _leaderboard_pack(args: argparse.Namespace) -> int:
    from pathlib import Path

    from . import leaderboard as lb
    from .provenance import atomic_write_text

    if not args.output:
        raise LlitError("leaderboard pack: give -o leaderboards/submissions/<name>.json")
    sub = lb.pack([Path(f) for f in args.files], args.submitter, args.code)
    problems = lb.submission_problems(sub, args.manifest_dir, args.min_seeds)
    for p in problems:
        print(printable(f"{args.output}: {p}"), file=sys.stderr)
    if problems:
        return 1
    atomic_write_text(Path(args.output), json.dumps(sub, indent=1) + "\n")
    print(args.output)
    return 0


def _leaderboard_verify(args: argparse.Namespace) -> int:
    from pathlib import Path

    from . import leaderboard as lb

    if len(args.files) != 1:
        raise LlitError("leaderboard verify: give one submission file")
    seeds = _ints(args.seeds, "--seeds") if args.seeds else None
    records = Path(args.records) if args.write else None
    if args.sign and not args.write:
        raise LlitError("leaderboard verify --sign: it signs the records --write writes; add --write")
    rec = lb.verify(
        Path(args.files[0]),
        seeds,
        args.root,
        args.manifest_dir,
        args.keep,
        records,
        exact=args.exact,
        device=args.device,
        sign_key=args.sign,
    )
    tol = rec["tolerance"]
    for s in rec["seeds"]:
        how = "exact" if s["exact"] else f"max |Δ entry| {s['max_abs_diff']}, ΔP {s['dP']:+.3f}, ΔF {s['dF']:+.3f}"
        bytes_note = "" if s.get("same_dataset_bytes", True) else " (the rerun read another OpenBLAS kernel's bytes of the datasets)"
        print(printable(f"{args.files[0]}: seed {s['seed']} rerun: {how}{bytes_note}"))
        if (first := s["first_difference"]) is not None:
            print(
                f"  {s['entries_differing']} entries differ; the first at step {first['step']}, {first['task']}: "
                f"{first['recorded']} recorded, {first['rerun']} rerun"
            )
        if "rerun" in s:
            print(f"  the rerun's result: {s['rerun']}")
    print(
        f"{'PASSED' if rec['passed'] else 'FAILED'} ({rec['rule']}): mean ΔP {rec['mean_dP']:+.3f} (bound {tol['P']}), "
        f"mean ΔF {rec['mean_dF']:+.3f} (bound {tol['F']}), entries within {tol['entry']}"
    )
    if records is not None and rec["passed"]:
        print(f"verification records written to {records}/")
    return 0 if rec["passed"] else 1


def _leaderboard_compare(args: argparse.Namespace) -> int:

    from . import leaderboard as lb

    if len(args.files) != 2:
        raise LlitError("leaderboard compare: give two sides, each a submission, a result file or a quoted glob of result files")
    a, b = (lb.runs_of(f, args.manifest_dir) for f in args.files)
    print(printable(lb.format_comparison(lb.compare(a, b, lb.load_references(args.references, args.manifest_dir))), keep_newlines=True))
    return 0


def _leaderboard_factorial(args: argparse.Namespace) -> int:
    from . import leaderboard as lb

    factors = tuple(x.strip() for x in args.factors.split(","))
    if len(args.files) != 4 or len(factors) != 2:
        raise LlitError("leaderboard factorial: give four cells (A on/B on, on/off, off/on, off/off) and --factors A,B")
    cells = [lb.runs_of(f, args.manifest_dir) for f in args.files]
    print(printable(lb.format_factorial(lb.factorial(cells, factors)), keep_newlines=True))
    return 0


def _cmd_leaderboard(args: argparse.Namespace) -> int:
    actions = {
        "factorial": _leaderboard_factorial,
        "validate": _leaderboard_validate,
        "build": _leaderboard_build,
        "pack": _leaderboard_pack,
        "verify": _leaderboard_verify,
        "compare": _leaderboard_compare,
    }
    if args.action not in actions:
        raise LlitError(f"unknown leaderboard action {args.action!r}")
    return actions[args.action](args)


def _cmd_backbone(args: argparse.Namespace) -> int:
    from .methods.backbones import check_shipped

    if args.action == "check":
        for line in check_shipped(args.name, args.manifest_dir):
            print(line)
        return 0
    from .backbone_build import build_backbone

    report, same = build_backbone(
        args.name,
        root=args.root,
        manifest_dir=args.manifest_dir,
        steps=args.steps,
        out=args.out,
        progress=not args.no_progress,
    )
    print(report)
    return 1 if same is False else 0


def _add_tasks(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tasks", help="list task cards")
    p.add_argument("--domain", choices=["metaworld", "classic", "box2d", "mujoco"])
    p.add_argument("--show", metavar="ID", help="print one card: summary, success rule, every dimension's text at both levels")
    p.add_argument("--json", action="store_true", help="--show: the card as JSON instead")
    p.set_defaults(func=_cmd_tasks)


def _add_sequences(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sequences", help="list task sequences")
    p.set_defaults(func=_cmd_sequences)


def _add_collect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("collect", help="run expert policies and write one Minari dataset per task")
    p.add_argument("--sequence", help="sequence name (see `llit-bench sequences`)")
    p.add_argument("--task", nargs="+", help="task id(s), e.g. metaworld/hammer-v3")
    p.add_argument("--dataset", help="accept an existing local Minari dataset as a task (its env must have a card)")
    p.add_argument("--quality", default="expert", help="expert, medium, random or mixed (default expert)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per task (default 100)")
    p.add_argument("--seed", type=int, default=0, help="collection seed, 0-9999 (default 0)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--horizon", type=int, help="episode length (default: the task card's; 200 for Meta-World)")
    p.add_argument("--overwrite", action="store_true", help="replace existing datasets")
    p.add_argument("--root", help="Minari datasets root (default $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    p.add_argument("--manifest-dir", default="datasets", help="where manifests go (default ./datasets)")
    p.add_argument("--manifest", help="manifest file (default <manifest-dir>/<sequence>.json)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_collect)


def _add_datasets(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "datasets",
        help="list or verify datasets against their manifests; add-variant records this machine's BLAS-kernel hashes",
    )
    p.add_argument("action", choices=["list", "verify", "add-variant"])
    p.add_argument("manifests", nargs="*", help="manifest files (default: every manifest in --manifest-dir)")
    p.add_argument(
        "--manifest-dir", default="datasets", help="default ./datasets, with the package's reference manifests where it has none"
    )
    p.add_argument("--strict", action="store_true", help="verify: every dataset of every manifest must be on disk (default: what is)")
    p.add_argument("--root", help="Minari datasets root")
    p.set_defaults(func=_cmd_datasets)


def _run_options(p: argparse.ArgumentParser, set_help: str, device_help: str, defaults: bool = True) -> None:
    """The options `run` and `grid` share: what runs where, under which protocol. `defaults=False`:
    an option not given stays out of the namespace (the parser's argument_default), so that a run
    config file or `RunConfig`'s own default fills it."""

    def d(value):
        return {"default": value} if defaults else {}

    p.add_argument("--sequence", required=defaults)
    p.add_argument("--protocol", help=PROTOCOL_HELP, **d("lite"))
    p.add_argument("--out", help="results root (default ./runs)", **d("runs"))
    p.add_argument("--root", help="Minari datasets root", **d(None))
    p.add_argument("--manifest-dir", **d("datasets"))
    p.add_argument("--eval-workers", type=int, **d(2))
    p.add_argument("--no-progress", action="store_true", **d(False))
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help=set_help, **d(None))
    p.add_argument("--device", help=f"{DEVICE_CHOICES} {device_help}", **d("auto"))
    p.add_argument(
        "--goals",
        choices=["test", "dev"],
        help="the goals evaluation draws: test, the board's (default), or dev, a disjoint stream for tuning; a dev run is no board result",
        **d("test"),
    )


def _add_run(sub: argparse._SubParsersAction) -> None:
    # no defaults here: an option not given comes from --config, else from RunConfig (the one source of truth)
    p = sub.add_parser(
        "run", help="train a method through a sequence under a protocol; writes a result file", argument_default=argparse.SUPPRESS
    )
    p.add_argument("--config", metavar="FILE", help="a TOML run config: RunConfig's fields, coefficients under [extra]; flags win")
    p.add_argument("--print-config", action="store_true", help="print the resolved run config as TOML and exit")
    p.add_argument("--method", help="see `llit-bench methods`")
    _run_options(p, "override a method coefficient (JSON value)", "(default auto: a GPU when one is visible)", defaults=False)
    p.add_argument("--seed", type=int)
    p.add_argument("--allow-dataset-mismatch", action="store_true", help="use datasets whose sha256 differs from the manifest")
    p.add_argument("--no-resume", action="store_true", help="start over even if a checkpoint exists")
    p.add_argument(
        "--overwrite", action="store_true", help="replace a finished result in the run's folder that another config made (default: refuse)"
    )
    p.add_argument("--max-steps", type=int, help=argparse.SUPPRESS)
    p.add_argument(
        "--logger",
        choices=["auto", "csv", "tensorboard", "both", "wandb"],
        help="log.csv always; TensorBoard event files in tb/ with tensorboard or both, or auto where it is installed; "
        "a W&B run in wandb/ with wandb (WANDB_MODE=offline: files only)",
    )
    p.add_argument(
        "--twins",
        metavar="M1,M2",
        help="also evaluate these methods, which train exactly as --method does (e.g. --method l2m-infer --twins l2m), "
        "on the same model: one training, a result for each",
    )
    p.set_defaults(func=_cmd_run)


def _add_grid(sub: argparse._SubParsersAction) -> None:
    # the run options have no defaults here: one not given comes from --config, else from RunConfig
    p = sub.add_parser(
        "grid",
        help="run methods × seeds on one sequence and protocol, skipping finished runs; pack submissions",
        argument_default=argparse.SUPPRESS,
    )
    p.add_argument("--methods", required=True, help="comma-separated, e.g. finetune,l2m,llit")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated (default 0,1,2)")
    p.add_argument(
        "--config", metavar="FILE", help="a TOML run config (RunConfig's fields but method and seed, coefficients under [extra]); flags win"
    )
    _run_options(p, "override a coefficient of every method (JSON value)", "for every cell (default auto)", defaults=False)
    p.add_argument("--pack", metavar="DIR", help="pack each method whose seeds all finished into DIR/<method>-<sequence>-<protocol>.json")
    p.add_argument("--submitter", default="llit-bench developers", help="for --pack")
    p.add_argument("--code", default="", help="for --pack: a link to the code that made the runs (default none)")
    p.add_argument("--executor", default="serial", choices=["serial", "ray"], help="serial (default) or ray: every cell a Ray task")
    p.add_argument("--address", help="ray: the cluster to join (auto or HOST:PORT; default: a local Ray instance sized to this machine)")
    p.add_argument("--cpus-per-cell", type=int, default=1, help="ray: CPUs per cell; its torch threads are pinned to them (default 1)")
    p.add_argument("--gpus-per-cell", type=float, default=0.0, help="ray: GPUs per cell, e.g. 0.5 to put two cells on one GPU")
    p.add_argument(
        "--no-twins",
        action="store_true",
        help="train every cell, also a method that trains as another of the grid (default: one training, `run --twins`)",
    )
    p.set_defaults(func=_cmd_grid)


def _add_infer(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("infer", help="task content and tips from the LLM (cached), and their grounding")
    p.add_argument("--task", nargs="+", help="task ids")
    p.add_argument("--sequence", help="every task of a sequence")
    p.add_argument("--all", action="store_true", help="every registered task")
    p.add_argument("--level", default="task", choices=["space", "task", "both"], help="description level (default task)")
    p.add_argument(
        "--backend",
        default="local",
        choices=["local", "openai", "human"],
        help="local: the embedded SmolLM2-135M; openai: a compatible server; human: the hand-written text (cw10, task level)",
    )
    p.add_argument("--base-url", help="openai backend: server URL, e.g. http://localhost:11434/v1 (or LLIT_OPENAI_BASE_URL)")
    p.add_argument("--model", help="openai backend: model name (or LLIT_OPENAI_MODEL); key from LLIT_OPENAI_API_KEY")
    p.add_argument("--timeout", type=float, default=60.0, help="openai backend: seconds per request")
    p.add_argument("--cache", help="read and write this cache file only (default: shipped cache, then the user cache)")
    p.add_argument("--refresh", action="store_true", help="ask the LLM again even if the cache has an answer")
    p.add_argument("--no-grounding", action="store_true", help="do not print the grounding")
    p.add_argument("--show", action="store_true", help="print every task even when there are many")
    p.set_defaults(func=_cmd_infer)


def _add_leaderboard(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("leaderboard", help="validate, pack, build, verify and compare leaderboard submissions")
    p.add_argument("action", choices=["validate", "pack", "build", "verify", "compare", "factorial"])
    p.add_argument(
        "files",
        nargs="*",
        help="validate: result or submission files; pack: result files; verify: one submission; "
        "compare: two sides, each a submission, a result file or a quoted glob of result files; "
        "factorial: four cells in the order A on/B on, on/off, off/on, off/off, each as a side of compare",
    )
    p.add_argument("--factors", default="query language,ARM", help="factorial: the two factors' names, A,B (default %(default)s)")
    p.add_argument("--manifest-dir", default="datasets")
    p.add_argument("--submissions", default="leaderboards/submissions", help="build: where the submissions are")
    p.add_argument("--out", default="leaderboards", help="build: where the boards go")
    p.add_argument("--html", action="store_true", help="build: an HTML page as well")
    p.add_argument(
        "--min-seeds", type=int, default=3, help="validate, pack, build: seeds a submission needs (below 3: a preview board, marked as one)"
    )
    p.add_argument("--references", default="leaderboards/references", help="build, compare: single-task results for forward transfer")
    p.add_argument("-o", "--output", help="pack: the submission file to write")
    p.add_argument("--submitter", default="llit-bench developers", help="pack: who submits")
    p.add_argument("--code", default="", help="pack: a link to the code that made the runs (default none)")
    p.add_argument("--seeds", help="verify: which seeds to rerun, e.g. 0 or 0,2 (default every seed)")
    p.add_argument("--root", help="verify: Minari datasets root for the rerun")
    p.add_argument("--exact", action="store_true", help="verify: pass only if every success entry is equal (same machine kind)")
    p.add_argument("--write", action="store_true", help="verify: write a record per verified run into --records")
    p.add_argument(
        "--sign", metavar="KEY", default=None, help="verify --write: sign each record with this SSH private key (ssh-keygen -Y sign)"
    )
    p.add_argument(
        "--allowed-signers",
        metavar="FILE",
        default=None,
        help="build: count only verification records signed by a key in this ssh-keygen allowed_signers file (default: any record, marked unsigned)",
    )
    p.add_argument(
        "--records", default="leaderboards/verifications", help="verify --write, build: the verification records (default %(default)s)"
    )
    p.add_argument("--keep", help="verify: run the rerun in this folder and keep it (resumable; default a temporary folder)")
    p.add_argument("--device", help=f"verify: {DEVICE_CHOICES} for the reruns (default: the kind each run recorded)")
    p.set_defaults(func=_cmd_leaderboard)


def _add_backbone(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("backbone", help="check a shipped pre-trained backbone, or rebuild it and compare its weights")
    p.add_argument(
        "action", choices=["check", "build"], help="check: the file against its record and the manifests; build: pre-train it again"
    )
    p.add_argument("name", nargs="?", default="mt40", help="shipped backbone (default mt40)")
    p.add_argument("--root", help="Minari datasets root (build: the pre-training set and the sequence it serves)")
    p.add_argument("--manifest-dir", default="datasets")
    p.add_argument("--steps", type=int, help="build: pre-training steps (default: the shipped record's)")
    p.add_argument("--out", help="build: where the rebuilt .pt and .json go (default: a temporary folder, compared and removed)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_backbone)


def _add_routing(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("routing", help="a pool method's hijack report: where each task's final evaluation episodes were routed")
    p.add_argument("result", help="a result.json of l2m or llit (protocol v4 code)")
    p.set_defaults(func=_cmd_routing)


def _add_methods(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("methods", help="list methods, or one method's coefficients with their types, defaults and sources")
    p.add_argument("--show", metavar="NAME", help="one method's coefficients (what --set accepts)")
    p.set_defaults(func=_cmd_methods)


def _add_experts(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experts", help="measure expert success at several horizons")
    p.add_argument("--sequence")
    p.add_argument("--task", nargs="+")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--horizons", type=int, nargs="+", default=[200, 500])
    p.add_argument("--workers", type=int, default=1)
    p.add_argument(
        "--seed", type=int, default=1, help="collection-style seed of the goals (default 1: not the goals the experts were tuned on)"
    )
    p.add_argument("--output", default="datasets/expert_success.json")
    p.set_defaults(func=_cmd_experts)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="llit-bench", description="Offline continual-RL datasets and benchmark for LLIT.")
    parser.add_argument("--version", action="version", version=f"llit-bench {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_tasks(sub)
    _add_sequences(sub)
    _add_collect(sub)
    _add_datasets(sub)
    _add_run(sub)
    _add_grid(sub)
    _add_infer(sub)
    _add_leaderboard(sub)
    _add_backbone(sub)
    _add_routing(sub)
    _add_methods(sub)
    _add_experts(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except LlitError as e:
        print(printable(f"llit-bench: error: {e}"), file=sys.stderr)
        return 130 if isinstance(e, Interrupted) else 2
    except KeyboardInterrupt:
        print("llit-bench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
