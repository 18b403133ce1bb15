import os
import sys

from dinowm_rl import runtime


def test_reexec_sets_the_allocator_variable_once(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "execve", lambda exe, argv, env: calls.append((exe, argv, env)))
    monkeypatch.setattr(sys, "argv", ["recipes/dinowm_pusht.py", "seed=1"])
    monkeypatch.setattr(sys, "orig_argv", [sys.executable, "recipes/dinowm_pusht.py", "seed=1"])
    for key in runtime.TUNED_ENV:
        monkeypatch.delenv(key, raising=False)
    monkeypatch.delenv(runtime.OPT_OUT, raising=False)
    runtime.reexec_with_tuned_malloc()
    assert len(calls) == 1
    exe, argv, env = calls[0]
    assert argv[1:] == ["recipes/dinowm_pusht.py", "seed=1"]
    assert all(env[k] == v for k, v in runtime.TUNED_ENV.items())

    calls.clear()
    for key, value in runtime.TUNED_ENV.items():
        monkeypatch.setenv(key, value)
    runtime.reexec_with_tuned_malloc()  # already tuned: no restart
    for key in runtime.TUNED_ENV:
        monkeypatch.delenv(key)
    monkeypatch.setenv(runtime.OPT_OUT, "1")
    runtime.reexec_with_tuned_malloc()  # opted out: no restart
    assert calls == []
