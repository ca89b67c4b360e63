"""companion.jit stamps every kernel's cache entry with the digest of all our sources, so that a
kernel whose own file is unchanged is recompiled when a file it calls into (or imports a
constant from) changed: numba alone would load the stale machine code."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import companion.daemon.service  # noqa: F401  (imports every kernel the daemon runs)
from companion import jit

ROOT = Path(__file__).resolve().parents[2]


def _tree(tmp: Path, files: dict[str, str]) -> tuple[Path, ...]:
    for name, text in files.items():
        path = tmp / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return (tmp / "a", tmp / "b")


def test_digest_follows_every_file_and_only_them(tmp_path: Path) -> None:
    roots = _tree(tmp_path, {"a/x.py": "X = 1\n", "a/sub/y.py": "Y = 2\n", "b/z.py": "Z = 3\n"})
    first = jit.sources_digest(roots)
    assert jit.sources_digest(roots) == first  # stable
    (tmp_path / "a/notes.txt").write_text("not a source")
    assert jit.sources_digest(roots) == first  # only .py files count
    (tmp_path / "a/sub/y.py").write_text("Y = 3\n")
    changed = jit.sources_digest(roots)
    assert changed != first  # an edit anywhere
    (tmp_path / "b/w.py").write_text("")
    added = jit.sources_digest(roots)
    assert added != changed  # a new file
    (tmp_path / "b/w.py").rename(tmp_path / "b/v.py")
    assert jit.sources_digest(roots) != added  # a rename


def test_every_kernel_is_cached_under_the_sources_stamp() -> None:
    assert len(jit.KERNELS) > 50
    for name, compiled in jit.KERNELS.items():
        cache = compiled._cache  # (numba's FunctionCache; NullCache when not cached)
        locator = getattr(getattr(cache, "_impl", None), "_locator", None)
        if locator is None:  # not cacheable here (no writable location): nothing stale to load
            continue
        assert isinstance(locator, jit._StampedSources), name
        assert locator.get_source_stamp()[1] == jit._digest(), name


_CHILD = """
import json, sys
sys.path.insert(0, {tmp!r})
import companion.jit as jit
jit._digest = lambda: {digest!r}  # (as if our sources were these)
import kmod
k = jit.KERNELS["kmod.twice"]
print(json.dumps({{"value": k(2.0), "hits": sum(k.stats.cache_hits.values()),
                  "misses": sum(k.stats.cache_misses.values())}}))
"""


def _run_child(tmp: Path, digest: str) -> dict[str, float]:
    code = textwrap.dedent(_CHILD.format(tmp=str(tmp), digest=digest))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120,
        check=True,
    )  # fmt: skip
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


@pytest.mark.timeout(300)
def test_a_changed_digest_recompiles_a_kernel_whose_own_file_is_unchanged(tmp_path: Path) -> None:
    (tmp_path / "kmod.py").write_text(
        "from companion.jit import kernel\n\n"
        "@kernel('float64(float64)')\n"
        "def twice(x):\n"
        "    return 2.0 * x\n"
    )
    first = _run_child(tmp_path, "sources-A")
    assert first == {"value": 4.0, "hits": 0, "misses": 1}  # compiled, cache written
    again = _run_child(tmp_path, "sources-A")
    assert again == {"value": 4.0, "hits": 1, "misses": 0}  # the same sources: loaded
    other = _run_child(tmp_path, "sources-B")
    assert other == {"value": 4.0, "hits": 0, "misses": 1}  # other sources: stale, recompiled
