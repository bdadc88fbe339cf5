"""The public API type-checks under mypy --strict, and the check has teeth: a caller that
misuses the API's types is rejected."""

from __future__ import annotations

import pytest

mypy_api = pytest.importorskip("mypy.api")

FILES = ["stagecraft_cli/api.py", "stagecraft_cli/sim/lerobot_policy.py"]
# Imported modules are analysed but only these files must be clean; torch and lerobot live in
# their own environment, so their missing stubs are ignored.
FLAGS = ["--strict", "--follow-imports=silent", "--ignore-missing-imports",
         "--no-error-summary", "--cache-dir=.mypy_cache"]


def test_public_api_is_clean():
    out, err, code = mypy_api.run([*FLAGS, *FILES])
    assert code == 0, out + err


def test_misuse_is_caught(tmp_path):
    bad = tmp_path / "caller.py"
    bad.write_text(
        "from stagecraft_cli import api\n"
        "plan = api.reason('episodes/', ['red_cup'])\n"
        "names: list[int] = [r.name for r in plan.remove]\n"  # names are str
        "run = api.StageCraft('episodes/').prepare_and_run(lambda p: None, lambda: 3)\n"
        "total: str = run.result\n")  # the rollout returned an int
    out, _err, code = mypy_api.run([*FLAGS, str(bad)])
    assert code == 1
    assert "caller.py:3" in out and "caller.py:5" in out, out
