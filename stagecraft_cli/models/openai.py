"""OpenAI Responses API (``POST /v1/responses``)."""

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


class OpenAIProvider(Provider):
    kind = "openai"
    key_envs = ("OPENAI_API_KEY",)
    base_url_env = "STAGECRAFT_OPENAI_BASE_URL"
    default_base_url = "https://api.openai.com/v1"
    limits = Limits(max_images=500, max_image_bytes=20 << 20, max_request_bytes=50 << 20)
    detail = "high"

    def build(self, req: ModelRequest) -> tuple[str, dict[str, str], dict]:
        content: list[dict[str, Any]] = []
        for p in req.parts:
            if isinstance(p, TextPart):
                content.append({"type": "input_text", "text": p.text})
            elif isinstance(p, ImagePart):
                content.append({"type": "input_image", "image_url": p.data_url,
                                "detail": self.detail})
        body: dict[str, Any] = {"model": self.model,
                                "input": [{"role": "user", "content": content}],
                                "max_output_tokens": req.max_output_tokens, "store": False}
        if req.system:
            body["instructions"] = req.system
        if req.temperature is not None:  # gpt-5.x accept only the default
            body["temperature"] = req.temperature
        if req.schema is not None:
            body["text"] = {"format": {"type": "json_schema", "name": req.schema_name,
                                       "strict": True, "schema": req.schema}}
        return f"{self.base_url}/responses", {"authorization": f"Bearer {self._key}"}, body

    def parse(self, body: dict, req: ModelRequest) -> ModelReply:
        u = body.get("usage") or {}
        details = u.get("output_tokens_details") or {}
        usage = Usage(input_tokens=int(u.get("input_tokens") or 0),
                      output_tokens=int(u.get("output_tokens") or 0),
                      thought_tokens=int(details.get("reasoning_tokens") or 0))
        texts, refusals = [], []
        for item in body.get("output") or []:
            if item.get("type") != "message":
                continue  # reasoning items and tool calls carry no answer text
            for c in item.get("content") or []:
                if c.get("type") == "output_text":
                    texts.append(c.get("text", ""))
                elif c.get("type") == "refusal":
                    refusals.append(c.get("refusal", ""))
        finish = body.get("status")
        incomplete = (body.get("incomplete_details") or {}).get("reason")
        text = "".join(texts)
        refusal = "; ".join(refusals) if refusals and not text else None
        if incomplete == "content_filter" and not text:
            refusal = "content filter"
        return ModelReply(text=text, usage=usage, finish_reason=incomplete or finish,
                          refusal=refusal, model_version=body.get("model"))

    def classify(self, status: int, headers: httpx.Headers, body: Any) -> Failure:
        err = body.get("error") if isinstance(body, dict) else None
        code = str((err or {}).get("code") or (err or {}).get("type") or "")
        if code == "insufficient_quota":
            return Failure(False, "quota exhausted (insufficient_quota): add credit or raise the "
                           "limit; retrying will not help")
        if code == "invalid_api_key":
            return Failure(False, f"authentication failed ({_error_message(body)})", auth=True)
        return super().classify(status, headers, body)
