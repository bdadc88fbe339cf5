"""Any OpenAI-compatible chat-completions server (vLLM, Ollama, llama.cpp, SGLang) by base URL.

Spec: ``openai-compat:http://localhost:8000/v1#qwen3-vl`` (base URL, then the model after '#').
An API key is optional (``STAGECRAFT_COMPAT_API_KEY``).
"""

from __future__ import annotations

from typing import Any

from stagecraft_cli.models.base import (
    ImagePart,
    Limits,
    ModelReply,
    ModelRequest,
    Provider,
    TextPart,
    Usage,
)


class OpenAICompatProvider(Provider):
    kind = "openai-compat"
    key_envs = ("STAGECRAFT_COMPAT_API_KEY",)
    key_required = False
    limits = Limits(max_images=64, max_image_bytes=20 << 20, max_request_bytes=64 << 20,
                    max_side=1536)

    @property
    def spec(self) -> str:
        return f"{self.kind}:{self.base_url}#{self.model}"

    def build(self, req: ModelRequest) -> tuple[str, dict[str, str], dict]:
        content: list[dict[str, Any]] = []
        for p in req.parts:
            if isinstance(p, TextPart):
                content.append({"type": "text", "text": p.text})
            elif isinstance(p, ImagePart):
                content.append({"type": "image_url", "image_url": {"url": p.data_url}})
        messages: list[dict[str, Any]] = []
        if req.system:
            messages.append({"role": "system", "content": req.system})
        messages.append({"role": "user", "content": content})
        body: dict[str, Any] = {"model": self.model, "messages": messages,
                                "max_tokens": req.max_output_tokens}
        if req.temperature is not None:
            body["temperature"] = req.temperature
        if req.schema is not None:
            body["response_format"] = {"type": "json_schema",
                                       "json_schema": {"name": req.schema_name, "strict": True,
                                                       "schema": req.schema}}
        headers = {"authorization": f"Bearer {self._key}"} if self._key else {}
        return f"{self.base_url}/chat/completions", headers, body

    def parse(self, body: dict, req: ModelRequest) -> ModelReply:
        u = body.get("usage") or {}
        usage = Usage(input_tokens=int(u.get("prompt_tokens") or 0),
                      output_tokens=int(u.get("completion_tokens") or 0))
        choices = body.get("choices") or []
        if not choices:
            return ModelReply(text="", usage=usage, finish_reason="no choices")
        msg = choices[0].get("message") or {}
        content = msg.get("content")
        if isinstance(content, list):  # some servers return content parts
            content = "".join(c.get("text", "") for c in content if isinstance(c, dict))
        text = content or ""
        refusal = msg.get("refusal") if msg.get("refusal") and not text else None
        return ModelReply(text=text, usage=usage, finish_reason=choices[0].get("finish_reason"),
                          refusal=refusal, model_version=body.get("model"))
