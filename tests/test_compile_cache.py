"""The persistent compilation cache (issue 21): where it goes, what turns it off, and that a
second process loads what the first compiled. The cache is process-wide JAX state, so the
runs that turn it on are subprocesses, each with a cache folder of its own (conftest turns
it off for everything else)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from nwmr_jax import compile_cache
from nwmr_jax.cli import parser

ROOT = Path(__file__).resolve().parent.parent


def test_the_cache_folder_follows_xdg_home_the_variable_and_the_flag(tmp_path):
    d = compile_cache.cache_dir
    assert d({"HOME": "/home/u"}) == Path("/home/u/.cache/nwmr_jax/jax")
    assert d({"HOME": "/home/u", "XDG_CACHE_HOME": "/xdg"}) == Path("/xdg/nwmr_jax/jax")
    assert d({"HOME": "/home/u", "NWMR_COMPILE_CACHE": str(tmp_path)}) == tmp_path
    for off in ("0", "off", "OFF", "false", "no"):
        assert d({"HOME": "/home/u", "NWMR_COMPILE_CACHE": off}) is None
    assert d({"HOME": "/home/u"}, off=True) is None  # --no-compile-cache
    assert d({"HOME": "/home/u", "NWMR_COMPILE_CACHE": " "}) == Path("/home/u/.cache/nwmr_jax/jax")


def test_the_commands_that_compile_take_the_flag():
    p = parser()
    for argv in (["run", "c.toml"], ["sweep", "s.toml"], ["tune", "t.toml"], ["reproduce", "ch2"]):
        assert p.parse_args(argv).no_compile_cache is False
        assert p.parse_args([*argv, "--no-compile-cache"]).no_compile_cache is True
    assert not hasattr(p.parse_args(["list"]), "no_compile_cache")


PROBE = """
import json, sys
import jax, jax.numpy as jnp
from nwmr_jax import compile_cache
compile_cache.MIN_COMPILE_S = 0.0  # store even this small program
events = []
jax.monitoring.register_event_listener(lambda name, **kw: events.append(name))
where = compile_cache.enable(off="--off" in sys.argv)
f = jax.jit(lambda x: jnp.tanh(x @ x.T).sum() + jnp.cos(x).prod())
f(jnp.arange(12.0).reshape(3, 4)).block_until_ready()
print(json.dumps({"dir": None if where is None else str(where), "status": compile_cache.status(),
                  "hits": events.count("/jax/compilation_cache/cache_hits"),
                  "config": jax.config.jax_compilation_cache_dir}))
"""


def _probe(env: dict, *args: str) -> dict:
    env = {**{k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}, **env}
    env.update(PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", PROBE, *args], env=env, capture_output=True,
                         text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("how", ["xdg", "variable"])
def test_a_second_process_loads_what_the_first_compiled(tmp_path, how):
    """On by default in $XDG_CACHE_HOME/nwmr_jax/jax (or NWMR_COMPILE_CACHE=DIR): the first
    process compiles and stores, the second finds its program there (a cache hit)."""
    env = {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    env["NWMR_COMPILE_CACHE"] = "" if how == "xdg" else str(tmp_path / "own")
    want = tmp_path / "xdg" / "nwmr_jax" / "jax" if how == "xdg" else tmp_path / "own"
    first = _probe(env)
    assert first["dir"] == first["config"] == first["status"] == str(want)
    assert first["hits"] == 0 and any(want.iterdir())
    stored = sorted(p.name for p in want.iterdir())
    second = _probe(env)
    assert second["hits"] >= 1 and sorted(p.name for p in want.iterdir()) == stored


def test_off_by_the_variable_or_the_flag_and_jaxs_own_folder_kept(tmp_path):
    xdg = {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    for env, args in (({"NWMR_COMPILE_CACHE": "0"}, ()), ({"NWMR_COMPILE_CACHE": ""}, ("--off",))):
        got = _probe({**xdg, **env}, *args)
        assert got["dir"] is None and got["config"] is None and got["status"] == "off"
    assert not (tmp_path / "xdg").exists()  # nothing was written
    mine = tmp_path / "jax_own"  # a folder the user set for JAX: kept, not ours
    got = _probe({**xdg, "NWMR_COMPILE_CACHE": "", "JAX_COMPILATION_CACHE_DIR": str(mine)})
    assert got["dir"] == got["config"] == str(mine) and not (tmp_path / "xdg").exists()


def test_trim_removes_the_oldest_files_down_to_half(tmp_path):
    for i in range(10):
        f = tmp_path / f"entry{i}-cache"
        f.write_bytes(b"x" * 100)
        os.utime(f, (1000 + i, 1000 + i))
    assert compile_cache.trim(tmp_path, 2000) == 0  # 1000 bytes: under the limit
    assert compile_cache.trim(tmp_path, 800) == 600  # down to 400 = half of 800
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"entry{i}-cache" for i in range(6, 10)]
