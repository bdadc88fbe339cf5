"""Reasoning: the object-set rule (sets.py, pure), inventories, prompts, plans and audits."""
