"""Importing pglab changes no process state; `pglab.configure_cpu` (called by the `pglab`
command) applies the XLA CPU settings, and training warns once where they are missing.

Each check runs in a fresh interpreter: this test process has configured itself (conftest.py).
"""

import json
import os
import subprocess
import sys
import textwrap
import types

import pytest

import pglab.training
from pglab import runtime

EIGEN = "--xla_cpu_multi_thread_eigen=false"


def _python(code: str, **env: str) -> dict:
    """Run ``code`` in a fresh interpreter (environment plus ``env``, without pglab's own
    XLA settings) and return the JSON it prints last."""
    base = {k: v for k, v in os.environ.items()
            if k not in ("XLA_FLAGS", "PGLAB_XLA_DEFAULTS", "JAX_ENABLE_X64")}
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, timeout=300, env={**base, **env})
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_importing_pglab_and_every_submodule_changes_no_process_state():
    res = _python("""
        import importlib, json, os, pkgutil, sys
        import gymnasium, jax  # their own import-time effects (gymnasium sets an env var) first
        from jax._src.xla_bridge import backends_are_initialized

        def state():
            return {"env": dict(os.environ), "affinity": sorted(os.sched_getaffinity(0)),
                    "jax": {k: repr(v) for k, v in sorted(jax.config.values.items())}}

        before = state()
        import pglab
        names = [m.name for m in pkgutil.walk_packages(pglab.__path__, "pglab.")]
        for name in names:
            importlib.import_module(name)
        after = state()
        changed = {part: sorted(k for k in set(before[part]) | set(after[part])
                                if before[part].get(k) != after[part].get(k)
                                and (part == "env" or k in before[part]))
                   for part in ("env", "jax")}
        print(json.dumps({"modules": names, "changed": changed,
                          "affinity": before["affinity"] == after["affinity"],
                          "x64": jax.config.read("jax_enable_x64"),
                          "async": jax.config.read("jax_cpu_enable_async_dispatch"),
                          "started": backends_are_initialized()}))
    """)
    assert {"pglab.theory", "pglab.theory.hard", "pglab.agents.td3", "pglab.cli",
            "pglab.envs.finite", "pglab.runtime"} <= set(res["modules"])
    assert res["changed"] == {"env": [], "jax": []}
    assert res["affinity"] and res["x64"] is False and res["async"] is True
    # No JAX computation at import either, so configure_cpu() after `import pglab` still works.
    assert res["started"] is False


def test_configure_cpu_before_jax_starts_sets_the_flag_and_sync_dispatch():
    res = _python("""
        import json, os, warnings
        import pglab, jax
        first = pglab.configure_cpu()
        jax.numpy.ones(3).sum().block_until_ready()        # the CPU client starts here
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            again = pglab.configure_cpu()
            pglab.runtime.warn_if_cpu_unconfigured()
        print(json.dumps({"first": first, "again": again, "flags": os.environ["XLA_FLAGS"],
                          "async": jax.config.read("jax_cpu_enable_async_dispatch"),
                          "warnings": [str(w.message) for w in caught]}))
    """, XLA_FLAGS="--xla_dump_to=/nonexistent-unused")
    assert res["first"] is True and res["again"] is True
    assert res["flags"] == f"--xla_dump_to=/nonexistent-unused {EIGEN}"  # the user's flags kept
    assert res["async"] is False and res["warnings"] == []


def test_configure_cpu_keeps_a_users_eigen_setting():
    res = _python("""
        import json, os, pglab, jax
        print(json.dumps({"ok": pglab.configure_cpu(), "flags": os.environ["XLA_FLAGS"],
                          "async": jax.config.read("jax_cpu_enable_async_dispatch")}))
    """, XLA_FLAGS="--xla_cpu_multi_thread_eigen=true")
    assert res == {"ok": True, "flags": "--xla_cpu_multi_thread_eigen=true", "async": False}


def test_configure_cpu_after_jax_started_changes_nothing_and_warns_once():
    res = _python("""
        import json, os, warnings
        import jax
        jax.numpy.ones(3).sum().block_until_ready()        # started with JAX's defaults
        import pglab
        env = dict(os.environ)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            ok = pglab.configure_cpu()
            pglab.configure_cpu()
            pglab.runtime.warn_if_cpu_unconfigured()
        print(json.dumps({"ok": ok, "env_same": dict(os.environ) == env,
                          "async": jax.config.read("jax_cpu_enable_async_dispatch"),
                          "warnings": [(w.category.__name__, str(w.message)) for w in caught]}))
    """)
    assert res["ok"] is False and res["env_same"] and res["async"] is True
    [(category, message)] = res["warnings"]
    assert category == "RuntimeWarning" and "\n" not in message
    assert "started without pglab.configure_cpu()" in message and "PGLAB_XLA_DEFAULTS=0" in message


def test_pglab_xla_defaults_0_keeps_jax_defaults_silently():
    res = _python("""
        import json, os, warnings
        import pglab, jax
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            ok = pglab.configure_cpu()
            jax.numpy.ones(3).block_until_ready()
            pglab.runtime.warn_if_cpu_unconfigured()
        print(json.dumps({"ok": ok, "flags": os.environ.get("XLA_FLAGS"),
                          "async": jax.config.read("jax_cpu_enable_async_dispatch"),
                          "warnings": len(caught)}))
    """, PGLAB_XLA_DEFAULTS="0")
    assert res == {"ok": False, "flags": None, "async": True, "warnings": 0}


def test_the_pglab_command_configures_the_cpu_before_running_a_command():
    res = _python("""
        import contextlib, io, json, os, jax
        import pglab.cli
        with contextlib.redirect_stdout(io.StringIO()):
            code = pglab.cli.main(["--version"])
        print(json.dumps({"code": code, "flags": os.environ.get("XLA_FLAGS"),
                          "async": jax.config.read("jax_cpu_enable_async_dispatch")}))
    """)
    assert res == {"code": 0, "flags": EIGEN, "async": False}


def test_training_entry_points_check_the_cpu_settings(monkeypatch):
    calls = []
    monkeypatch.setattr(pglab.training, "warn_if_cpu_unconfigured", lambda: calls.append(1))
    nope = types.SimpleNamespace(algo="no-such-algo")
    for entry in (pglab.training.train, lambda s: pglab.training.train_batch([s])):
        with pytest.raises(KeyError):
            entry(nope)
    assert calls == [1, 1]


@pytest.mark.skipif(os.environ.get("PGLAB_XLA_DEFAULTS") == "0", reason="opted out")
def test_this_test_process_runs_configured():
    # The suite relies on the mitigation (conftest.py); a broken configure_cpu shows here too.
    assert runtime.cpu_configured()
