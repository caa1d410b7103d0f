"""Run a command once the shared machine is quiet, and report how busy other processes kept it meanwhile.

    python benchmarks/quiet.py -- netadapt build-lut experiments/fastdepth.yaml --validate 30 --json

Waits for a quiet machine (netadapt.latency.quiet), runs the command, and reports how much CPU other processes took
while it ran (the machine can turn busy after the wait), so a figure measured under load is flagged rather than
silently kept. Exits with the command's status.
"""

from __future__ import annotations

import argparse
import sys
import time

from netadapt.latency.quiet import busy_fraction, run_watched, wait_until_quiet

__all__ = ["busy_fraction", "wait_until_quiet", "run_watched"]  # the scripts that still import them from here


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checks", type=int, default=5, help="consecutive quiet samples (2 s each) to wait for")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND ...")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command given: python benchmarks/quiet.py -- COMMAND ...")
    waited = wait_until_quiet(checks=max(1, args.checks))
    started = time.time()
    code, stats = run_watched(command)
    print(f"quiet.py: waited {waited:.0f} s; ran {time.time() - started:.0f} s; other processes used "
          f"{stats['others_mean']:.0%} of the CPUs on average, {stats['others_max']:.0%} at worst "
          f"({stats['samples']} samples of 5 s)", file=sys.stderr, flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
