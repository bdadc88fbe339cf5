"""Vision-language providers over httpx, chosen by a spec string.

``gemini:gemini-2.5-pro``, ``openai:gpt-5.2``, ``anthropic:claude-sonnet-4-5``,
``openai-compat:http://localhost:8000/v1#qwen3-vl``. Keys come from environment variables.
"""

from __future__ import annotations

from typing import Any

from stagecraft_cli.errors import BadInput
from stagecraft_cli.models.base import (
    ImagePart,
    Limits,
    ModelAuthError,
    ModelError,
    ModelRefusal,
    ModelReply,
    ModelRequest,
    Provider,
    TextPart,
    Usage,
)

__all__ = ["ImagePart", "Limits", "ModelAuthError", "ModelError", "ModelRefusal", "ModelReply",
           "ModelRequest", "PROVIDERS", "Provider", "TextPart", "Usage", "make_provider",
           "parse_spec"]

PROVIDERS = ("gemini", "openai", "anthropic", "openai-compat")
ALIASES = {"google": "gemini", "claude": "anthropic", "compat": "openai-compat"}


def parse_spec(spec: str) -> tuple[str, str, str | None]:
    """'kind:model' or 'openai-compat:BASE#model' -> (kind, model, base_url or None)."""
    kind, sep, rest = spec.partition(":")
    kind = ALIASES.get(kind.strip().lower(), kind.strip().lower())
    if not sep or not rest or kind not in PROVIDERS:
        raise BadInput(f"unknown model spec {spec!r}: use one of "
                       "gemini:MODEL, openai:MODEL, anthropic:MODEL, openai-compat:URL#MODEL")
    if kind == "openai-compat":
        base, hash_, model = rest.rpartition("#")
        if not hash_ or not base.startswith(("http://", "https://")) or not model:
            raise BadInput(f"model spec {spec!r}: openai-compat needs URL#MODEL, for example "
                           "openai-compat:http://localhost:8000/v1#qwen3-vl")
        return kind, model, base
    return kind, rest.strip(), None


def make_provider(spec: str, **options: Any) -> Provider:
    """A ready provider for ``spec`` (raises BadInput for an unknown spec or a missing key)."""
    kind, model, base = parse_spec(spec)
    if kind == "gemini":
        from stagecraft_cli.models.gemini import GeminiProvider as cls
    elif kind == "openai":
        from stagecraft_cli.models.openai import OpenAIProvider as cls
    elif kind == "anthropic":
        from stagecraft_cli.models.anthropic import AnthropicProvider as cls
    else:
        from stagecraft_cli.models.openai_compat import OpenAICompatProvider as cls
    if base is not None and not options.get("base_url"):
        options["base_url"] = base
    return cls(model, **options)
