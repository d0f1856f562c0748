"""``sb3-wp bench [NAME ...]``: run the benchmark scripts of a source checkout (``benchmarks/NAME.py``)."""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

#: benchmarks that run for hours, only when named (``sb3-wp bench mutation``)
ON_REQUEST = ("mutation",)


def available(root: Path) -> list[str]:
    """:return: the benchmark names found under ``root/benchmarks``"""
    return sorted(path.stem for path in (root / "benchmarks").glob("*.py") if path.stem not in ("__init__", "common"))


def main(argv: list[str] | None = None) -> int:
    """
    Run benchmarks by name (by default all but those in :data:`ON_REQUEST`); each writes
    ``benchmarks/results/NAME.json`` and its table in ``docs/BENCHMARKS.md``.

    :param argv: benchmark names, then ``--`` and arguments passed to each benchmark's ``main``
    :return: exit code
    """
    argv = [] if argv is None else list(argv)
    names, extra = (argv[: argv.index("--")], argv[argv.index("--") + 1 :]) if "--" in argv else (argv, [])
    parser = argparse.ArgumentParser(prog="sb3-wp bench", description=main.__doc__)
    parser.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    parser.add_argument("--root", type=Path, default=Path.cwd(), help="source checkout holding benchmarks/")
    args = parser.parse_args(names)
    found = available(args.root)
    if not found:
        print(f"sb3-wp bench: no benchmarks/ folder under {args.root}; run it from a source checkout", file=sys.stderr)
        return 2
    unknown = sorted(set(args.names) - set(found))
    if unknown:
        print(f"sb3-wp bench: unknown benchmark(s) {unknown}; available: {found}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(args.root))
    for name in args.names or [name for name in found if name not in ON_REQUEST]:
        print(f"== benchmarks/{name}.py")
        importlib.import_module(f"benchmarks.{name}").main(extra)
    return 0
