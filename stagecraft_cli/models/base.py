"""What every vision-language provider shares: the request and reply types, the HTTP call with
retries and timeouts, usage accounting and the audit log.

A provider only says how to build its wire request (``build``), how to read its wire reply
(``parse``) and how to read its errors (``classify``). Keys come from environment variables only;
they are sent in headers and never logged, printed or written.
"""

from __future__ import annotations

import base64
import email.utils
import json
import os
import random
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from stagecraft_cli.errors import BadInput, StageCraftError
from stagecraft_cli.models.parsing import ReplyParseError, loads_tolerant


class ModelError(StageCraftError):
    """The model call failed after retries, or failed in a way retrying cannot fix."""

    exit_code = 1


class ModelAuthError(ModelError):
    exit_code = 2


class ModelRefusal(ModelError):
    """The model declined to answer (safety block, explicit refusal)."""


@dataclass(frozen=True)
class TextPart:
    text: str


@dataclass(frozen=True)
class ImagePart:
    data: bytes
    mime: str
    width: int
    height: int

    @property
    def b64(self) -> str:
        return base64.b64encode(self.data).decode("ascii")

    @property
    def data_url(self) -> str:
        return f"data:{self.mime};base64,{self.b64}"


Part = TextPart | ImagePart


@dataclass
class ModelRequest:
    parts: list[Part]
    system: str | None = None
    schema: dict | None = None  # JSON Schema the answer must follow (strict-compatible)
    schema_name: str = "answer"
    max_output_tokens: int = 8192
    temperature: float | None = None

    @property
    def images(self) -> list[ImagePart]:
        return [p for p in self.parts if isinstance(p, ImagePart)]


@dataclass(frozen=True)
class Limits:
    """What a provider accepts in one request."""

    max_images: int
    max_image_bytes: int
    max_request_bytes: int
    max_side: int = 2048  # longest image side we send (aspect kept)


@dataclass
class Usage:
    requests: int = 0
    attempts: int = 0
    input_tokens: int = 0
    output_tokens: int = 0
    thought_tokens: int = 0
    latency_s: float = 0.0
    images_sent: int = 0
    bytes_sent: int = 0

    def add(self, other: Usage) -> None:
        for k in self.__dataclass_fields__:
            setattr(self, k, getattr(self, k) + getattr(other, k))


@dataclass
class ModelReply:
    text: str
    data: Any = None  # the parsed JSON answer, when a schema was asked for
    usage: Usage = field(default_factory=Usage)
    finish_reason: str | None = None
    refusal: str | None = None
    model_version: str | None = None


@dataclass(frozen=True)
class Failure:
    """How to treat an HTTP error reply."""

    retry: bool
    message: str
    wait_s: float | None = None  # server-advised wait
    auth: bool = False


class Provider(ABC):
    """One vision-language API. Subclasses set ``kind``, ``key_envs``, ``default_base_url``."""

    kind: str = ""
    key_envs: tuple[str, ...] = ()
    key_required: bool = True
    base_url_env: str = ""
    default_base_url: str = ""
    limits: Limits = Limits(max_images=100, max_image_bytes=5 << 20, max_request_bytes=20 << 20)

    def __init__(self, model: str, *, base_url: str | None = None, timeout_s: float = 180.0,
                 max_retries: int = 4, backoff_s: float = 2.0, max_wait_s: float = 120.0,
                 log_path: str | Path | None = None, sleep: Callable[[float], None] = time.sleep,
                 transport: httpx.BaseTransport | None = None):
        self.model = model
        self.base_url = (base_url or os.environ.get(self.base_url_env or "_", "")
                         or self.default_base_url).rstrip("/")
        self.timeout_s = timeout_s
        self.max_retries = max_retries
        self.backoff_s = backoff_s
        self.max_wait_s = max_wait_s
        self.log_path = Path(log_path) if log_path else None
        self._sleep = sleep
        self._transport = transport
        self._key = self._find_key()
        self.usage = Usage()
        self._lock = threading.Lock()

    # --- identity ------------------------------------------------------------------------
    @property
    def spec(self) -> str:
        return f"{self.kind}:{self.model}"

    def _find_key(self) -> str | None:
        for env in self.key_envs:
            if os.environ.get(env):
                return os.environ[env]
        if self.key_required:
            raise BadInput(f"model {self.spec} needs an API key: set "
                           f"{' or '.join(self.key_envs)} in the environment")
        return None

    # --- what subclasses provide -----------------------------------------------------------
    @abstractmethod
    def build(self, req: ModelRequest) -> tuple[str, dict[str, str], dict]:
        """(url, headers, JSON body) for one request."""

    @abstractmethod
    def parse(self, body: dict, req: ModelRequest) -> ModelReply:
        """Read a successful reply (text, refusal, usage)."""

    def classify(self, status: int, headers: httpx.Headers, body: Any) -> Failure:
        """Default reading of an HTTP error; subclasses add provider detail."""
        msg = _error_message(body) or f"HTTP {status}"
        wait = retry_after_s(headers)
        if status in (401, 403):
            return Failure(False, f"authentication failed ({msg}); check the API key", auth=True)
        if status == 429:
            return Failure(True, f"rate limited ({msg})", wait)
        if status in (408, 409, 500, 502, 503, 504, 529):
            return Failure(True, f"server error {status} ({msg})", wait)
        return Failure(False, f"request rejected, HTTP {status} ({msg})")

    # --- the call ------------------------------------------------------------------------
    def complete(self, req: ModelRequest) -> ModelReply:
        """Send one request, retrying what is worth retrying; parse the reply and the JSON."""
        self._check_limits(req)
        url, headers, body = self.build(req)
        payload = json.dumps(body).encode()
        usage = Usage(requests=1, images_sent=len(req.images), bytes_sent=len(payload))
        t0 = time.monotonic()
        last = "no attempt made"
        with httpx.Client(timeout=self.timeout_s, transport=self._transport) as client:
            for attempt in range(self.max_retries + 1):
                usage.attempts += 1
                try:
                    r = client.post(url, content=payload,
                                    headers={**headers, "content-type": "application/json"})
                except httpx.TimeoutException:
                    self._log(url, headers, body, None, {"error": "timeout"}, attempt)
                    last = f"timed out after {self.timeout_s:g} s"
                    wait = None
                except httpx.TransportError as e:
                    self._log(url, headers, body, None, {"error": type(e).__name__}, attempt)
                    last = f"connection failed ({type(e).__name__})"
                    wait = None
                else:
                    reply_body = _json_or_text(r)
                    self._log(url, headers, body, r.status_code, reply_body, attempt)
                    if r.status_code < 300:
                        if not isinstance(reply_body, dict):
                            last = "reply is not JSON"
                            wait = None
                        else:
                            reply = self.parse(reply_body, req)
                            usage.latency_s = time.monotonic() - t0
                            usage.input_tokens += reply.usage.input_tokens
                            usage.output_tokens += reply.usage.output_tokens
                            usage.thought_tokens += reply.usage.thought_tokens
                            reply.usage = usage
                            with self._lock:
                                self.usage.add(usage)
                            return self._finish(reply, req)
                    else:
                        f = self.classify(r.status_code, r.headers, reply_body)
                        if f.auth:
                            raise ModelAuthError(f"{self.spec}: {f.message}")
                        if not f.retry:
                            raise ModelError(f"{self.spec}: {f.message}")
                        last, wait = f.message, f.wait_s
                        if wait is not None and wait > self.max_wait_s:
                            raise ModelError(f"{self.spec}: {last}; the server asks to wait "
                                             f"{wait:g} s, more than {self.max_wait_s:g} s")
                if attempt < self.max_retries:
                    self._sleep(wait if wait is not None else self._backoff(attempt))
        with self._lock:
            self.usage.add(usage)
        raise ModelError(f"{self.spec}: {last} (gave up after {usage.attempts} attempts)")

    def _finish(self, reply: ModelReply, req: ModelRequest) -> ModelReply:
        if reply.refusal is not None:
            raise ModelRefusal(f"{self.spec} refused: {reply.refusal}")
        if req.schema is not None and reply.data is None:
            try:
                reply.data = loads_tolerant(reply.text)
            except ReplyParseError as e:
                why = f", finish reason {reply.finish_reason}" if reply.finish_reason else ""
                raise ModelError(f"{self.spec}: the answer is not valid JSON ({e}{why})") from None
        return reply

    def _backoff(self, attempt: int) -> float:
        return self.backoff_s * (2 ** attempt) * (0.5 + random.random() / 2)

    def _check_limits(self, req: ModelRequest) -> None:
        imgs = req.images
        if len(imgs) > self.limits.max_images:
            raise BadInput(f"{self.spec} accepts at most {self.limits.max_images} images per "
                           f"request; this one has {len(imgs)} (use --max-buffer, or the solver "
                           "mode, which sends one image per query)")
        for im in imgs:
            if len(im.data) > self.limits.max_image_bytes:
                raise BadInput(f"an image of {len(im.data)} bytes exceeds {self.spec}'s limit of "
                               f"{self.limits.max_image_bytes} bytes per image")
        total = sum(len(im.data) for im in imgs) * 4 // 3
        if total > self.limits.max_request_bytes:
            raise BadInput(f"the request would carry about {total >> 20} MiB of images, more than "
                           f"{self.spec}'s {self.limits.max_request_bytes >> 20} MiB; use "
                           "--max-buffer or smaller images (--max-side)")

    # --- audit log -------------------------------------------------------------------------
    def _log(self, url: str, headers: dict, body: dict, status: int | None, reply: Any,
             attempt: int) -> None:
        if self.log_path is None:
            return
        entry = {"time": time.time(), "provider": self.kind, "model": self.model, "url": url,
                 "attempt": attempt, "request_headers": redact_headers(headers),
                 "request": _strip_images(body), "status": status, "response": reply}
        line = json.dumps(entry, ensure_ascii=False)
        if self._key:
            line = line.replace(self._key, "[REDACTED]")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with self._lock, open(self.log_path, "a", encoding="utf-8") as f:
            f.write(line + "\n")


SECRET_HEADERS = {"authorization", "x-api-key", "x-goog-api-key", "api-key"}


def redact_headers(headers: dict[str, str]) -> dict[str, str]:
    return {k: ("[REDACTED]" if k.lower() in SECRET_HEADERS else v) for k, v in headers.items()}


def _strip_images(obj: Any) -> Any:
    """Replace base64 image payloads by their size, so logs stay small and readable."""
    if isinstance(obj, dict):
        return {k: _strip_images(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_strip_images(v) for v in obj]
    if isinstance(obj, str) and len(obj) > 512:
        if obj.startswith("data:image"):
            return f"<data url, {len(obj)} chars>"
        if obj[:64].replace("+", "").replace("/", "").isalnum():
            return f"<base64, {len(obj)} chars>"
    return obj


def retry_after_s(headers: httpx.Headers) -> float | None:
    """Seconds from a Retry-After header (delta-seconds or HTTP date), or retry-after-ms."""
    ms = headers.get("retry-after-ms")
    if ms:
        try:
            return max(0.0, float(ms) / 1000)
        except ValueError:
            pass
    v = headers.get("retry-after")
    if not v:
        return None
    try:
        return max(0.0, float(v))
    except ValueError:
        pass
    try:
        dt = email.utils.parsedate_to_datetime(v)
    except (TypeError, ValueError):
        return None
    return max(0.0, dt.timestamp() - time.time())


def _json_or_text(r: httpx.Response) -> Any:
    try:
        return r.json()
    except (json.JSONDecodeError, UnicodeDecodeError):
        return r.text[:2000]


def _error_message(body: Any) -> str:
    if isinstance(body, list) and body:
        body = body[0]
    if isinstance(body, dict):
        err = body.get("error", body)
        if isinstance(err, dict):
            return str(err.get("message") or err.get("type") or err.get("status") or "")[:300]
        if isinstance(err, str):
            return err[:300]
    if isinstance(body, str):
        return body.strip().splitlines()[0][:200] if body.strip() else ""
    return ""
