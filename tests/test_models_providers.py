"""Each provider's real client over a real socket, against a local server in its wire format."""

from __future__ import annotations

import base64
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from stagecraft_cli.errors import BadInput
from stagecraft_cli.models import (
    ImagePart,
    ModelAuthError,
    ModelError,
    ModelRefusal,
    ModelRequest,
    TextPart,
    make_provider,
    parse_spec,
)

KEY = "sk-test-SECRET-123"
SCHEMA = {"type": "object", "additionalProperties": False, "required": ["remove"],
          "properties": {"remove": {"type": "array", "items": {"type": "string"}}}}


class FakeServer:
    """A threaded HTTP server on 127.0.0.1 answering from a script of (status, headers, body)."""

    def __init__(self):
        self.script: list[tuple[int, dict, object]] = []
        self.requests: list[dict] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802
                n = int(self.headers.get("content-length", 0))
                raw = self.rfile.read(n)
                server.requests.append({"path": self.path, "headers": dict(self.headers),
                                        "json": json.loads(raw)})
                status, headers, body = server.script.pop(0) if server.script else (500, {}, {})
                data = body if isinstance(body, bytes) else json.dumps(body).encode()
                self.send_response(status)
                self.send_header("content-type", "application/json")
                for k, v in headers.items():
                    self.send_header(k, v)
                self.send_header("content-length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *a):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, args=(0.01,),
                                       daemon=True)
        self.thread.start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    s = FakeServer()
    yield s
    s.close()


@pytest.fixture(autouse=True)
def keys(monkeypatch):
    for env in ("GEMINI_API_KEY", "GOOGLE_API_KEY", "OPENAI_API_KEY", "ANTHROPIC_API_KEY"):
        monkeypatch.setenv(env, KEY)
    monkeypatch.delenv("STAGECRAFT_COMPAT_API_KEY", raising=False)


# --- replies in each provider's wire format ------------------------------------------------

def gemini_ok(text, thought=None):
    parts = ([{"text": thought, "thought": True}] if thought else []) + [{"text": text}]
    return {"candidates": [{"content": {"role": "model", "parts": parts}, "finishReason": "STOP",
                            "index": 0}],
            "usageMetadata": {"promptTokenCount": 1200, "candidatesTokenCount": 40,
                              "thoughtsTokenCount": 300, "totalTokenCount": 1540},
            "modelVersion": "gemini-2.5-pro"}


def openai_ok(text, reasoning=True):
    out = [{"type": "reasoning", "id": "rs_1", "summary": []}] if reasoning else []
    out.append({"type": "message", "id": "msg_1", "status": "completed", "role": "assistant",
                "content": [{"type": "output_text", "text": text, "annotations": []}]})
    return {"id": "resp_1", "object": "response", "status": "completed", "model": "gpt-5.2",
            "output": out, "usage": {"input_tokens": 900, "output_tokens": 50,
                                     "output_tokens_details": {"reasoning_tokens": 20},
                                     "total_tokens": 950}}


def anthropic_ok(data=None, text=None, stop="tool_use"):
    content = []
    if text is not None:
        content.append({"type": "text", "text": text})
    if data is not None:
        content.append({"type": "tool_use", "id": "toolu_1", "name": "answer", "input": data})
    return {"id": "msg_1", "type": "message", "role": "assistant", "model": "claude-x",
            "content": content, "stop_reason": stop,
            "usage": {"input_tokens": 800, "output_tokens": 30}}


def compat_ok(text):
    return {"id": "c1", "object": "chat.completion", "model": "qwen3-vl",
            "choices": [{"index": 0, "finish_reason": "stop",
                         "message": {"role": "assistant", "content": text}}],
            "usage": {"prompt_tokens": 700, "completion_tokens": 20, "total_tokens": 720}}


OK = {"gemini": gemini_ok, "openai": openai_ok,
      "anthropic": lambda t: anthropic_ok(text=t, stop="end_turn"), "openai-compat": compat_ok}


def provider(kind, server, **kw):
    waits: list[float] = []
    kw["sleep"] = waits.append
    spec = {"gemini": "gemini:gemini-2.5-pro", "openai": "openai:gpt-5.2",
            "anthropic": "anthropic:claude-x",
            "openai-compat": f"openai-compat:{server.url}/v1#qwen3-vl"}[kind]
    base = {"gemini": server.url, "openai": server.url + "/v1",
            "anthropic": server.url, "openai-compat": None}[kind]
    p = make_provider(spec, base_url=base, timeout_s=5, backoff_s=0.01, **kw)
    p.waits = waits
    return p


def request(schema=SCHEMA):
    img = ImagePart(data=b"\x89PNG fake image bytes", mime="image/png", width=4, height=2)
    return ModelRequest(parts=[TextPart("v1: SUCCESS"), img, TextPart("which to remove?")],
                        system="You are careful.", schema=schema)


KINDS = ["gemini", "openai", "anthropic", "openai-compat"]


@pytest.mark.parametrize("kind", KINDS)
def test_success_json_inside_prose_and_usage(kind, server):
    answer = 'Here you go:\n```json\n{"remove": ["[red_block]"]}\n```\nDone.'
    server.script = [(200, {}, OK[kind](answer))]
    p = provider(kind, server)
    reply = p.complete(request())
    assert reply.data == {"remove": ["[red_block]"]}
    assert reply.usage.input_tokens > 0 and reply.usage.output_tokens > 0
    assert reply.usage.requests == 1 and reply.usage.images_sent == 1
    assert reply.usage.latency_s > 0 and reply.usage.bytes_sent > 0
    sent = server.requests[0]
    body = json.dumps(sent["json"])
    b64 = base64.b64encode(b"\x89PNG fake image bytes").decode()
    assert "fake image" not in body and b64 in body  # the image went base64-encoded
    if kind == "openai-compat":
        assert "authorization" not in {k.lower() for k in sent["headers"]}
    else:
        assert KEY in json.dumps(sent["headers"])  # the key is in a header, never the URL
    assert KEY not in sent["path"]


def test_wire_shapes(server):
    """Each request carries the provider's own structured-output and image fields."""
    for kind in KINDS:
        server.script = [(200, {}, OK[kind]('{"remove": []}'))]
        provider(kind, server).complete(request())
    g, o, a, c = (r["json"] for r in server.requests)
    paths = [r["path"] for r in server.requests]
    assert paths == ["/v1beta/models/gemini-2.5-pro:generateContent", "/v1/responses",
                     "/v1/messages", "/v1/chat/completions"]
    assert g["generationConfig"]["responseMimeType"] == "application/json"
    assert g["generationConfig"]["responseJsonSchema"] == SCHEMA
    assert g["contents"][0]["parts"][1]["inlineData"]["mimeType"] == "image/png"
    assert not g["contents"][0]["parts"][1]["inlineData"]["data"].startswith("data:")
    assert g["systemInstruction"]["parts"][0]["text"] == "You are careful."
    assert o["text"]["format"] == {"type": "json_schema", "name": "answer", "strict": True,
                                   "schema": SCHEMA}
    img = o["input"][0]["content"][1]
    assert img["type"] == "input_image" and img["image_url"].startswith("data:image/png;base64,")
    assert "temperature" not in o and o["instructions"] == "You are careful."
    assert a["tool_choice"] == {"type": "tool", "name": "answer"}
    assert a["tools"][0]["input_schema"] == SCHEMA
    assert a["messages"][0]["content"][1]["source"]["type"] == "base64"
    assert server.requests[2]["headers"]["anthropic-version"] == "2023-06-01"
    assert c["response_format"]["json_schema"]["schema"] == SCHEMA
    assert c["messages"][0] == {"role": "system", "content": "You are careful."}
    assert c["messages"][1]["content"][1]["image_url"]["url"].startswith("data:image/png")


def test_gemini_thought_parts_are_skipped(server):
    server.script = [(200, {}, gemini_ok('{"remove": ["mug"]}', thought="I think {not json"))]
    reply = provider("gemini", server).complete(request())
    assert reply.data == {"remove": ["mug"]} and reply.usage.thought_tokens == 300


def test_anthropic_tool_use_input_is_the_answer(server):
    server.script = [(200, {}, anthropic_ok(data={"remove": ["mug"]}, text="Thinking aloud"))]
    assert provider("anthropic", server).complete(request()).data == {"remove": ["mug"]}


@pytest.mark.parametrize("kind,body", [
    ("gemini", {"promptFeedback": {"blockReason": "SAFETY"}, "usageMetadata": {}}),
    ("gemini", {"candidates": [{"finishReason": "SAFETY", "content": {"parts": []}}]}),
    ("openai", {"status": "completed", "output": [
        {"type": "message", "content": [{"type": "refusal", "refusal": "I can't help"}]}]}),
    ("anthropic", anthropic_ok(text="I won't do that.", stop="refusal")),
    ("openai-compat", {"choices": [{"message": {"content": None, "refusal": "no"}}]}),
])
def test_refusals_raise(kind, body, server):
    server.script = [(200, {}, body)]
    with pytest.raises(ModelRefusal, match="refused"):
        provider(kind, server).complete(request())


def test_429_obeys_retry_after_header_then_succeeds(server):
    server.script = [(429, {"retry-after": "7"}, {"error": {"message": "slow down",
                                                           "type": "rate_limit_error"}}),
                     (200, {}, openai_ok('{"remove": []}'))]
    p = provider("openai", server)
    reply = p.complete(request())
    assert p.waits == [7.0] and reply.usage.attempts == 2


def test_gemini_retry_info_is_obeyed(server):
    err = {"error": {"code": 429, "status": "RESOURCE_EXHAUSTED", "message": "quota",
                     "details": [{"@type": "type.googleapis.com/google.rpc.QuotaFailure",
                                  "violations": [{"quotaId": "GenerateRequestsPerMinutePerProject"
                                                             "PerModel-FreeTier"}]},
                                 {"@type": "type.googleapis.com/google.rpc.RetryInfo",
                                  "retryDelay": "3.5s"}]}}
    server.script = [(429, {}, err), (200, {}, gemini_ok('{"remove": []}'))]
    p = provider("gemini", server)
    p.complete(request())
    assert p.waits == [3.5]


def test_gemini_daily_quota_fails_at_once(server):
    err = {"error": {"code": 429, "status": "RESOURCE_EXHAUSTED", "message": "quota",
                     "details": [{"@type": "type.googleapis.com/google.rpc.QuotaFailure",
                                  "violations": [{"quotaId": "GenerateRequestsPerDayPerProject"
                                                             "PerModel-FreeTier"}]},
                                 {"@type": "type.googleapis.com/google.rpc.RetryInfo",
                                  "retryDelay": "20s"}]}}
    server.script = [(429, {}, err)]
    p = provider("gemini", server)
    with pytest.raises(ModelError, match="daily quota"):
        p.complete(request())
    assert len(server.requests) == 1 and p.waits == []


def test_openai_insufficient_quota_fails_at_once(server):
    server.script = [(429, {}, {"error": {"message": "You exceeded your current quota",
                                          "type": "insufficient_quota",
                                          "code": "insufficient_quota"}})]
    with pytest.raises(ModelError, match="quota exhausted"):
        provider("openai", server).complete(request())
    assert len(server.requests) == 1


@pytest.mark.parametrize("kind,status,body", [
    ("openai", 401, {"error": {"message": "Incorrect API key", "code": "invalid_api_key"}}),
    ("anthropic", 401, {"type": "error", "error": {"type": "authentication_error",
                                                   "message": "invalid x-api-key"}}),
    ("gemini", 400, {"error": {"code": 400, "message": "API key not valid",
                               "status": "INVALID_ARGUMENT",
                               "details": [{"@type": "type.googleapis.com/google.rpc.ErrorInfo",
                                            "reason": "API_KEY_INVALID"}]}}),
])
def test_auth_errors_fail_at_once_with_exit_2(kind, status, body, server):
    server.script = [(status, {}, body)]
    with pytest.raises(ModelAuthError) as e:
        provider(kind, server).complete(request())
    assert e.value.exit_code == 2 and KEY not in e.value.message
    assert len(server.requests) == 1


@pytest.mark.parametrize("status", [500, 503, 529])
def test_server_errors_are_retried_with_backoff(status, server):
    server.script = [(status, {}, {"type": "error", "error": {"type": "overloaded_error",
                                                             "message": "Overloaded"}}),
                     (status, {}, b"<html>bad gateway</html>"),
                     (200, {}, anthropic_ok(data={"remove": []}))]
    p = provider("anthropic", server)
    assert p.complete(request()).data == {"remove": []}
    assert len(p.waits) == 2 and all(0 < w < 1 for w in p.waits)


def test_gives_up_after_max_retries(server):
    server.script = [(503, {}, {"error": {"message": "unavailable"}})] * 3
    p = provider("openai-compat", server, max_retries=2)
    with pytest.raises(ModelError, match="gave up after 3 attempts"):
        p.complete(request())


def test_retry_after_longer_than_allowed_fails_clearly(server):
    server.script = [(429, {"retry-after": "3600"}, {"error": {"message": "later"}})]
    with pytest.raises(ModelError, match="asks to wait 3600"):
        provider("openai", server).complete(request())


def test_malformed_json_is_an_error_not_an_empty_plan(server):
    server.script = [(200, {}, openai_ok('{"remove": ["mug", }  oops'))]
    with pytest.raises(ModelError, match="not valid JSON"):
        provider("openai", server).complete(request())


def test_timeout_is_retried_then_reported(server):
    import time

    p = provider("openai-compat", server, max_retries=1)
    p.timeout_s = 0.05
    orig = server.httpd.RequestHandlerClass.do_POST

    def do_post(self):
        time.sleep(0.3)
        orig(self)

    server.httpd.RequestHandlerClass.do_POST = do_post
    with pytest.raises(ModelError, match="timed out"):
        p.complete(request())
    assert len(p.waits) == 1


def test_audit_log_redacts_secrets_and_images(server, tmp_path):
    log = tmp_path / "calls.jsonl"
    server.script = [(500, {}, {"error": {"message": "boom"}}),
                     (200, {}, gemini_ok('{"remove": []}'))]
    big = ImagePart(data=b"x" * 3000, mime="image/jpeg", width=10, height=10)
    req = ModelRequest(parts=[TextPart("hi"), big], schema=SCHEMA)
    provider("gemini", server, log_path=log).complete(req)
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    assert [x["status"] for x in lines] == [500, 200]
    text = log.read_text()
    assert KEY not in text and "[REDACTED]" in text
    assert "<base64, 4000 chars>" in text


def test_missing_key_and_unknown_spec_are_bad_input(monkeypatch):
    monkeypatch.delenv("GEMINI_API_KEY")
    monkeypatch.delenv("GOOGLE_API_KEY")
    with pytest.raises(BadInput, match="GEMINI_API_KEY or GOOGLE_API_KEY"):
        make_provider("gemini:gemini-2.5-pro")
    for bad in ("gpt-5", "mistral:large", "openai-compat:localhost#x", "openai-compat:http://h/v1"):
        with pytest.raises(BadInput):
            parse_spec(bad)
    assert parse_spec("openai-compat:http://localhost:8000/v1#qwen3-vl") == (
        "openai-compat", "qwen3-vl", "http://localhost:8000/v1")
    assert parse_spec("google:gemini-2.5-pro")[0] == "gemini"


def test_image_count_limit_is_checked_before_sending(server):
    p = provider("anthropic", server)
    img = ImagePart(data=b"x", mime="image/png", width=1, height=1)
    with pytest.raises(BadInput, match="at most 100 images"):
        p.complete(ModelRequest(parts=[img] * 101))
    assert server.requests == []
