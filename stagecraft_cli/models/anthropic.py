"""Anthropic Messages API (``POST /v1/messages``). Structured output by a forced tool call."""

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
)

VERSION = "2023-06-01"


class AnthropicProvider(Provider):
    kind = "anthropic"
    key_envs = ("ANTHROPIC_API_KEY",)
    base_url_env = "STAGECRAFT_ANTHROPIC_BASE_URL"
    default_base_url = "https://api.anthropic.com"
    # 5 MB per image, 100 images per request, 32 MB per request; 2000 px sides beyond 20 images
    limits = Limits(max_images=100, max_image_bytes=5 * 1024 * 1024,
                    max_request_bytes=32_000_000, max_side=2000)

    def build(self, req: ModelRequest) -> tuple[str, dict[str, str], dict]:
        content: list[dict[str, Any]] = []
        for p in req.parts:
            if isinstance(p, TextPart):
                content.append({"type": "text", "text": p.text})
            elif isinstance(p, ImagePart):
                content.append({"type": "image", "source": {"type": "base64",
                                                            "media_type": p.mime,
                                                            "data": p.b64}})
        body: dict[str, Any] = {"model": self.model, "max_tokens": req.max_output_tokens,
                                "messages": [{"role": "user", "content": content}]}
        if req.system:
            body["system"] = req.system
        if req.temperature is not None:
            body["temperature"] = req.temperature
        if req.schema is not None:
            body["tools"] = [{"name": req.schema_name,
                              "description": "Submit the answer in this exact structure.",
                              "input_schema": req.schema}]
            body["tool_choice"] = {"type": "tool", "name": req.schema_name}
        headers = {"x-api-key": self._key or "", "anthropic-version": VERSION}
        return f"{self.base_url}/v1/messages", headers, body

    def parse(self, body: dict, req: ModelRequest) -> ModelReply:
        u = body.get("usage") or {}
        usage = Usage(input_tokens=int(u.get("input_tokens") or 0)
                      + int(u.get("cache_read_input_tokens") or 0),
                      output_tokens=int(u.get("output_tokens") or 0))
        texts, data = [], None
        for block in body.get("content") or []:
            if block.get("type") == "text":
                texts.append(block.get("text", ""))
            elif block.get("type") == "tool_use" and data is None:
                data = block.get("input")
        stop = body.get("stop_reason")
        text = "".join(texts)
        refusal = (text.strip() or "stop reason refusal") if stop == "refusal" else None
        return ModelReply(text=text, data=data if isinstance(data, dict) else None, usage=usage,
                          finish_reason=stop, refusal=refusal, model_version=body.get("model"))

    def classify(self, status: int, headers: httpx.Headers, body: Any) -> Failure:
        err = body.get("error") if isinstance(body, dict) else None
        etype = str((err or {}).get("type") or "")
        if etype == "overloaded_error":
            return Failure(True, "overloaded (529)", None)
        if etype in ("authentication_error", "permission_error"):
            return Failure(False, f"authentication failed ({(err or {}).get('message', etype)})",
                           auth=True)
        return super().classify(status, headers, body)
