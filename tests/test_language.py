"""Language: prompts, the openai backend against a real HTTP server, the cache and its refusals, grounding."""

import json
import re
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from llit_bench.errors import LlitError
from llit_bench.language import describe, prompt, task_language
from llit_bench.language.backends import OpenAIBackend
from llit_bench.language.inference import SHIPPED_CACHE, entry_hash, parse_content, parse_tips, read_cache
from llit_bench.tasks import get_task, list_tasks

HAMMER = "metaworld/hammer-v3"


def test_descriptions_merge_axes_and_space_level_is_task_free():
    obs, act = describe(get_task(HAMMER), "task")
    assert "1. position of the robot's gripper (x, y, z)" in obs and "position of the hammer (x, y, z)" in obs
    assert "previous step" not in obs and act.count("\n") == 3
    assert describe(get_task(HAMMER), "space") == describe(get_task("metaworld/push-v3"), "space")
    assert describe(get_task(HAMMER), "task") != describe(get_task("metaworld/push-v3"), "task")
    with pytest.raises(LlitError, match="unknown description level"):
        describe(get_task(HAMMER), "pixels")


def test_prompt_carries_the_worked_example_and_the_task():
    msgs = prompt("tips", get_task(HAMMER), "task", content="Hit the nail.")
    assert [m["role"] for m in msgs] == ["system", "user", "assistant", "user"]
    assert "drawer handle" in msgs[1]["content"] and "1. " in msgs[2]["content"]
    assert "position of the nail" in msgs[3]["content"] and "Task: Hit the nail." in msgs[3]["content"]


def test_parsers_keep_the_answer_and_drop_echoes():
    assert parse_content("Task: The robot hammers the nail.\nMore") == "The robot hammers the nail."
    raw = "1. Move the gripper to the hammer.\n2. Close the fingers.\n3. Hit the nail.\n4. Again.\nActions:\n1. move"
    assert parse_tips(raw) == "1. Move the gripper to the hammer.\n2. Close the fingers.\n3. Hit the nail."


class _ChatServer:
    """A chat-completions server in a thread; `mode` decides how it answers."""

    def __init__(self):
        self.mode, self.requests = "ok", []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                server.requests.append({"path": self.path, "body": body, "auth": self.headers.get("Authorization")})
                if server.mode == "slow":
                    time.sleep(1.0)
                if server.mode in ("drip", "huge"):
                    self.send_response(200)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(1 << 24))
                    self.end_headers()
                    try:
                        for _ in range(60 if server.mode == "drip" else 1 << 10):  # bounded: the server stops by itself
                            self.wfile.write(b" " if server.mode == "drip" else b" " * (1 << 14))
                            self.wfile.flush()
                            if server.mode == "drip":
                                time.sleep(0.1)
                    except OSError:
                        pass  # the client hung up: what a deadline or a size cap does
                    return
                if server.mode == "500":
                    self.send_response(500)
                    self.end_headers()
                    self.wfile.write(b"boom")
                    return
                if server.mode == "malformed":
                    payload = b'{"choices": [ {"oops'
                else:
                    last = body["messages"][-1]["content"]
                    text = (
                        "Task: The robot drives the nail in."
                        if "What task" in last
                        else "1. Grasp the hammer position.\n2. Move to the nail position.\n3. Hit."
                    )
                    payload = json.dumps({"choices": [{"message": {"role": "assistant", "content": text}}]}).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.end_headers()
                self.wfile.write(payload)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    s = _ChatServer()
    yield s
    s.close()


def test_openai_backend_speaks_chat_completions(server):
    b = OpenAIBackend(base_url=server.url, model="tiny", api_key="k", retries=0)
    assert b.chat([{"role": "user", "content": "What task?"}]) == "Task: The robot drives the nail in."
    req = server.requests[-1]
    assert req["path"] == "/v1/chat/completions" and req["auth"] == "Bearer k"
    assert req["body"]["model"] == "tiny" and req["body"]["temperature"] == 0


def test_openai_backend_failure_paths(server):
    server.mode = "500"
    with pytest.raises(LlitError, match=r"HTTP 500 .* after 2 tries"):
        OpenAIBackend(base_url=server.url, model="m", retries=1).chat([{"role": "user", "content": "x"}])
    assert len(server.requests) == 2  # retried once
    server.mode = "malformed"
    with pytest.raises(LlitError, match="not chat-completions JSON"):
        OpenAIBackend(base_url=server.url, model="m", retries=0).chat([{"role": "user", "content": "x"}])
    server.mode = "slow"
    with pytest.raises(LlitError, match="cannot reach .*timed out"):
        OpenAIBackend(base_url=server.url, model="m", retries=0, timeout=0.2).chat([{"role": "user", "content": "x"}])
    server.mode = "drip"  # one byte every 0.1 s, for 6 s: the total deadline stops it, not the per-read timeout
    t0 = time.perf_counter()
    with pytest.raises(LlitError, match="cannot reach .*timed out"):
        OpenAIBackend(base_url=server.url, model="m", retries=0, timeout=0.5).chat([{"role": "user", "content": "x"}])
    assert time.perf_counter() - t0 < 3.0
    server.mode = "huge"
    with pytest.raises(LlitError, match="sent more than 1048576 bytes"):
        OpenAIBackend(base_url=server.url, model="m", retries=0, timeout=10).chat([{"role": "user", "content": "x"}])
    with pytest.raises(LlitError, match="needs a server and a model"):
        OpenAIBackend(base_url="", model="")
    for url in ("localhost:8000", "ftp://x/v1", "http://", "http://host:port/v1"):
        with pytest.raises(LlitError, match=r"--base-url .* (is not an http\(s\) URL|has a malformed port)"):
            OpenAIBackend(base_url=url, model="m")
    with pytest.raises(LlitError, match="--timeout must be a positive number of seconds, got -1"):
        OpenAIBackend(base_url=server.url, model="m", timeout=-1)


def test_cache_serves_refuses_tampering_and_names_the_ways_out(server, tmp_path):
    cache = tmp_path / "lang.json"
    kw = {"base_url": server.url, "model": "tiny", "retries": 0}
    lang = task_language(HAMMER, "task", "openai", cache=cache, backend_kwargs=kw)
    assert lang.content == "The robot drives the nail in." and lang.tips.startswith("1. Grasp the hammer")
    assert lang.provenance["tips"]["backend"] == "openai" and lang.provenance["tips"]["model"] == "tiny"
    n = len(server.requests)
    server.close()  # the cache alone must serve now
    again = task_language(HAMMER, "task", "openai", cache=cache, backend_kwargs=kw)
    assert again.content == lang.content and len(server.requests) == n
    # a task with neither a cache entry nor a reachable server
    with pytest.raises(LlitError, match=r"no cached language for metaworld/push-v3 .*llit-bench infer .*--backend local.*--backend openai"):
        task_language("metaworld/push-v3", "task", "openai", cache=cache, backend_kwargs=kw)
    # an entry whose prompt hash is not today's prompt's
    data = json.loads(cache.read_text())
    key = next(k for k in data["entries"] if k.endswith("|content"))
    good = json.dumps(data)
    data["entries"][key]["prompt_hash"] = "0" * 16  # an answer to an older prompt (its entry hash still its own)
    data["entries"][key]["entry_hash"] = entry_hash(data["entries"][key])
    cache.write_text(json.dumps(data))
    with pytest.raises(LlitError, match="different prompt"):
        task_language(HAMMER, "task", "openai", cache=cache, backend_kwargs=kw)
    # an edited text is refused by name, with the way out; so is an entry that is not an object
    data = json.loads(good)
    data["entries"][key]["text"] = "The robot flies to the moon."
    cache.write_text(json.dumps(data))
    with pytest.raises(
        LlitError,
        match=rf"{cache}: the entry '{re.escape(key)}' was edited after it was written .*infer --task {HAMMER} --level task --refresh",
    ):
        task_language(HAMMER, "task", "openai", cache=cache, backend_kwargs=kw)
    data["entries"][key] = "The robot drives the nail in."
    cache.write_text(json.dumps(data))
    with pytest.raises(LlitError, match=rf"the entry '{re.escape(key)}' is malformed"):
        task_language(HAMMER, "task", "openai", cache=cache, backend_kwargs=kw)
    cache.write_text('{"schema_version": 1, "entries": {')
    with pytest.raises(LlitError, match=f"^{cache}: not valid JSON .*; delete it .*and rerun$"):
        task_language(HAMMER, "task", "openai", cache=cache, backend_kwargs=kw)


def test_shipped_cache_covers_every_task_at_both_levels_with_todays_prompts():
    entries = read_cache(SHIPPED_CACHE)
    assert entries, "the package ships llit_bench/language/cache.json"
    for task in list_tasks():
        for level in ("space", "task"):
            lang = task_language(task, level, "local", cache=SHIPPED_CACHE, generate=False)  # no LLM: the cache must serve
            assert lang.content and lang.tips.startswith("1. "), (task, level)
            assert lang.provenance["content"]["backend"] == "local"


def test_human_text_covers_cw10_and_every_tip_grounds_somewhere():
    from llit_bench.language.grounding import ground, split_tips
    from llit_bench.tasks import get_sequence

    for task in get_sequence("cw10"):
        lang = task_language(task, "task", "human")
        assert lang.provenance["tips"]["backend"] == "human" and len(lang.tips.splitlines()) == 3, task
        assert lang.content != task_language(task, "task", "local", cache=SHIPPED_CACHE, generate=False).content
        subs, g = split_tips(lang.tips), ground(get_task(task), "task", lang.tips)
        bound = {subs[b] for b in g.bound if b is not None}
        for line in lang.tips.splitlines():  # every tip binds to at least one observation dimension
            assert any(part in bound for part in split_tips(line)), (task, line)
    with pytest.raises(
        LlitError, match=r"no human-written content for metaworld/drawer-open-v3 at the task level .*language_backend=local"
    ):
        task_language("metaworld/drawer-open-v3", "task", "human")


def test_grounding_binds_dimensions_to_the_tip_about_them():
    from llit_bench.language.grounding import NULL, ground, split_tips

    tips = "1. Move the gripper position to the hammer position.\n2. Swing the hammer so the nail position reaches the goal position."
    assert split_tips(tips) == [
        "Move the gripper position to the hammer position",
        "Swing the hammer so the nail position reaches the goal position",
    ]
    g = ground(get_task(HAMMER), "task", tips)
    desc = get_task(HAMMER).obs_descriptions["task"]
    assert len(g.texts) == len(desc) == 39
    hammer_x = desc.index("x (left/right) position of the hammer")
    quat = desc.index("orientation quaternion x of the hammer")
    assert g.bound[hammer_x] == 0 and g.texts[hammer_x].endswith("Move the gripper position to the hammer position")
    assert g.bound[quat] is None and g.texts[quat].endswith(NULL)
    assert all((b is None) == (s < 0.5) for b, s in zip(g.bound, g.similarity))


@pytest.mark.slow
def test_local_backend_generates_real_text(tmp_path):
    lang = task_language("classic/CartPole-v1", "task", "local", cache=tmp_path / "c.json", refresh=True)
    assert len(lang.content.split()) >= 3 and lang.tips.startswith("1. ")
    assert lang.provenance["tips"]["model"].startswith("HuggingFaceTB/SmolLM2-135M-Instruct")
    assert json.loads((tmp_path / "c.json").read_text())["entries"]


def test_infer_says_which_tasks_of_a_sequence_share_a_text(capsys):
    """The count is the setting rule's: distinct (content, tips) pairs, from the shipped cache."""
    from llit_bench.cli import main, shared_texts
    from llit_bench.tasks import get_sequence

    assert main(["infer", "--sequence", "cw10", "--level", "task", "--no-grounding"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    texts = {t: task_language(t, "task", "local", cache=SHIPPED_CACHE, generate=False) for t in get_sequence("cw10")}
    pairs = {t: (x.content, x.tips) for t, x in texts.items()}
    assert line.startswith(f"task-level text: {len(set(pairs.values()))} distinct over 10 tasks")
    for a in pairs:
        twins = [b for b in pairs if b != a and pairs[b] == pairs[a]]
        assert (f"{a}, {twins[0]}" in line or f"{twins[0]}, {a}" in line) if twins else a not in line
    assert shared_texts("space", {"a": ("x", "y"), "b": ("x", "y")}) == "space-level text: one and the same for all 2 tasks"
    assert shared_texts("task", {"a": ("x", "y"), "b": ("x", "z"), "c": ("x", "y")}) == (
        "task-level text: 2 distinct over 3 tasks; the same text for a, c"
    )
