"""Where the test suite's compile time goes: every XLA compilation over 0.3 s, by test, with a
fingerprint of the program, so that repeats of one program (which the persistent compilation cache
could serve) are told apart from distinct programs (which no cache can).

As a pytest plugin (each worker writes one JSON file into $MSIDM_COMPILE_LOG, default
/tmp/msidm_compiles); use an empty compilation cache, or every cached program is missed:

    JAX_COMPILATION_CACHE_DIR=$(mktemp -d) PYTHONPATH=benchmarks \\
        python -m pytest -q -n 2 -m "" -p suite_compiles
    python benchmarks/suite_compiles.py [/tmp/msidm_compiles]      # the summary

Three fingerprints of each program's StableHLO (debug locations left out): exact; with its name
and every constant's value blanked (the same program written by another test or with other
numbers baked in); and with the leading dimensions blanked too (the same program at another batch
size). The summary gives, for each, the distinct programs and the seconds spent compiling a
fingerprint seen before. Programs compiled in subprocesses (the command-line tests, the notebooks)
are not seen. Counts and sums, no timing claims: the seconds are jax.monitoring's XLA compile
durations, wall time under the suite's load.
"""

from __future__ import annotations

import collections
import hashlib
import json
import os
import re
import sys
from pathlib import Path

MIN_SECONDS = 0.3
LOG_DIR = Path(os.environ.get("MSIDM_COMPILE_LOG", "/tmp/msidm_compiles"))
_RECORDS: list = []
_CURRENT = {"test": None}


def fingerprints(text: str) -> tuple[str, str, str]:
    """(exact, without names and constant values, also without leading dimensions) of a module's text
    (debug locations dropped first)."""
    text = re.sub(r"^#loc.*$", "", text, flags=re.M)
    text = re.sub(r'\s*loc\((?:#loc\d*|"[^"]*"|unknown)\)', "", text)
    blank = re.sub(r'module @[\w$.-]+|@[\w$.-]+', "@F", text)
    blank = re.sub(r"dense(?:_resource)?<[^>]*>", "dense<C>", blank)
    shapeless = re.sub(r"tensor<(\d+x)+", "tensor<Nx", blank)
    return tuple(hashlib.sha1(t.encode()).hexdigest()[:12] for t in (text, blank, shapeless))


def pytest_configure(config):
    # Public hooks only: JAX writes every module it is about to compile to jax_dump_ir_to (before its
    # persistent-cache lookup), and reports each XLA compilation's duration after it (a cache hit
    # compiles nothing): so the newest dump is the program that an event times.
    import jax
    import jax.monitoring

    dump = LOG_DIR / f"ir_{os.environ.get('PYTEST_XDIST_WORKER', 'main')}"
    dump.mkdir(parents=True, exist_ok=True)
    for old in dump.glob("*.mlir"):
        old.unlink()
    jax.config.update("jax_dump_ir_to", str(dump))

    def listener(event, seconds, **kwargs):
        if not event.endswith("/backend_compile_duration"):
            return
        files = sorted(dump.glob("*_compile.mlir"), key=lambda f: int(re.match(r"jax_ir(\d+)", f.name)[1]))
        if files and seconds > MIN_SECONDS:
            text = files[-1].read_text()
            name = re.sub(r"^jax_ir\d+_|_compile\.mlir$", "", files[-1].name)
            _RECORDS.append(dict(test=_CURRENT["test"], name=name, seconds=round(seconds, 3), chars=len(text),
                                 fp=fingerprints(text)))
        for f in files:
            f.unlink()

    jax.monitoring.register_event_duration_secs_listener(listener)


def pytest_runtest_setup(item):
    _CURRENT["test"] = item.nodeid


def pytest_sessionfinish(session):
    if not _RECORDS:
        return
    LOG_DIR.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    (LOG_DIR / f"compiles_{worker}.json").write_text(json.dumps(_RECORDS))


def summary(log_dir: Path) -> str:
    records = [r for f in sorted(log_dir.glob("compiles_*.json")) for r in json.loads(f.read_text())]
    if not records:
        return f"no compile logs in {log_dir}"
    total = sum(r["seconds"] for r in records)
    lines = [f"{len(records)} compilations over {MIN_SECONDS} s, {total:.0f} s in all"]
    for level, label in enumerate(["exact", "names and constants blanked", "leading dimensions blanked too"]):
        seen, repeat_s, repeats = set(), 0.0, 0
        for r in records:
            key = r["fp"][level]
            if key in seen:
                repeat_s, repeats = repeat_s + r["seconds"], repeats + 1
            seen.add(key)
        lines.append(f"  {label}: {len(seen)} distinct programs; {repeats} repeats, {repeat_s:.0f} s")
    per_file = collections.Counter()
    for r in records:
        per_file[(r["test"] or "?").split("::")[0]] += r["seconds"]
    lines.append("by test file (s): " + ", ".join(f"{k.removeprefix('tests/')} {v:.0f}"
                                                 for k, v in per_file.most_common(12)))
    per_name, count = collections.Counter(), collections.Counter()
    for r in records:
        per_name[r["name"]] += r["seconds"]
        count[r["name"]] += 1
    lines.append("by program name (s, count): " + ", ".join(f"{k} {v:.0f} ({count[k]})"
                                                           for k, v in per_name.most_common(10)))
    return "\n".join(lines)


if __name__ == "__main__":
    print(summary(Path(sys.argv[1]) if len(sys.argv) > 1 else LOG_DIR))
