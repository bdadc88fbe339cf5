"""Google Gemini ``generateContent`` (v1beta REST)."""

from __future__ import annotations

from typing import Any

import httpx

from stagecraft_cli.models.base import (
    Failure,
    ImagePart,
    Limits,
    ModelReply,
    ModelRequest,
    Provider,
    TextPart,
    Usage,
    _error_message,
)

BLOCKED = {"SAFETY", "PROHIBITED_CONTENT", "BLOCKLIST", "SPII", "RECITATION", "IMAGE_SAFETY"}


class GeminiProvider(Provider):
    kind = "gemini"
    key_envs = ("GEMINI_API_KEY", "GOOGLE_API_KEY")
    base_url_env = "STAGECRAFT_GEMINI_BASE_URL"
    default_base_url = "https://generativelanguage.googleapis.com"
    # inline request data is capped at 20 MB; thousands of images are allowed per request
    limits = Limits(max_images=3000, max_image_bytes=7 << 20, max_request_bytes=20_000_000)

    def build(self, req: ModelRequest) -> tuple[str, dict[str, str], dict]:
        parts: list[dict[str, Any]] = []
        for p in req.parts:
            if isinstance(p, TextPart):
                parts.append({"text": p.text})
            elif isinstance(p, ImagePart):
                parts.append({"inlineData": {"mimeType": p.mime, "data": p.b64}})
        gen: dict[str, Any] = {"maxOutputTokens": req.max_output_tokens}
        if req.temperature is not None:
            gen["temperature"] = req.temperature
        if req.schema is not None:
            gen["responseMimeType"] = "application/json"
            gen["responseJsonSchema"] = req.schema
        body: dict[str, Any] = {"contents": [{"role": "user", "parts": parts}],
                                "generationConfig": gen}
        if req.system:
            body["systemInstruction"] = {"parts": [{"text": req.system}]}
        url = f"{self.base_url}/v1beta/models/{self.model}:generateContent"
        return url, {"x-goog-api-key": self._key or ""}, body

    def parse(self, body: dict, req: ModelRequest) -> ModelReply:
        meta = body.get("usageMetadata") or {}
        usage = Usage(input_tokens=int(meta.get("promptTokenCount") or 0),
                      output_tokens=int(meta.get("candidatesTokenCount") or 0),
                      thought_tokens=int(meta.get("thoughtsTokenCount") or 0))
        block = (body.get("promptFeedback") or {}).get("blockReason")
        cands = body.get("candidates") or []
        if block or not cands:
            why = block or "no candidates"
            return ModelReply(text="", usage=usage, refusal=f"prompt blocked ({why})")
        cand = cands[0]
        finish = cand.get("finishReason")
        texts = [p["text"] for p in (cand.get("content") or {}).get("parts") or []
                 if "text" in p and not p.get("thought")]
        text = "".join(texts)
        refusal = f"finish reason {finish}" if finish in BLOCKED and not text else None
        return ModelReply(text=text, usage=usage, finish_reason=finish, refusal=refusal,
                          model_version=body.get("modelVersion"))

    def classify(self, status: int, headers: httpx.Headers, body: Any) -> Failure:
        err = (body[0] if isinstance(body, list) and body else body) or {}
        err = err.get("error", {}) if isinstance(err, dict) else {}
        details = err.get("details") or [] if isinstance(err, dict) else []
        msg = _error_message(body) or f"HTTP {status}"
        wait = None
        quota_ids = []
        reasons = []
        for d in details:
            t = str(d.get("@type", ""))
            if t.endswith("RetryInfo"):
                wait = _duration_s(d.get("retryDelay"))
            elif t.endswith("QuotaFailure"):
                quota_ids += [str(v.get("quotaId", "")) for v in d.get("violations") or []]
            elif t.endswith("ErrorInfo"):
                reasons.append(str(d.get("reason", "")))
        if "API_KEY_INVALID" in reasons or status in (401, 403):
            return Failure(False, f"authentication failed ({msg}); check GEMINI_API_KEY",
                           auth=True)
        if status == 429:
            daily = [q for q in quota_ids if "perday" in q.lower()]
            if daily:
                return Failure(False, f"daily quota exhausted ({daily[0]}); retrying will not "
                               "help before the quota resets")
            return Failure(True, f"rate limited ({msg})", wait)
        if wait is not None and status >= 500:
            return Failure(True, f"server error {status} ({msg})", wait)
        return super().classify(status, headers, body)


def _duration_s(v: Any) -> float | None:
    """protobuf Duration JSON ('37s', '1.5s') -> seconds."""
    if v is None:
        return None
    s = str(v).strip()
    try:
        return float(s[:-1]) if s.endswith("s") else float(s)
    except ValueError:
        return None
