"""SIGKILL `netadapt run` at random moments, resume, and check it reaches the widths of an uninterrupted run.

Usage: python benchmarks/bench_kills.py [--chains 6] [--kills 5] [--seed 0] [--max-delay 2.5]
Each chain starts a run of the toy config of tests/test_reliability.py and kills it `--kills` times in a row
(each kill on the next `--resume`), at moments drawn from: a random delay after the process started, half-way
through writing an iteration checkpoint, or during the long-term fine-tune (those last); then resumes it to the end and
compares widths, history (minus timings) and final test metrics with one uninterrupted run. A chain ends early
when a process finishes before its moment comes (the run is done: nothing left to kill). A kill survived if the
next process resumed without an error and its chain ended equal to the uninterrupted run.
Writes benchmarks/results/kills.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import random
import re
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
from test_reliability import LOCK_NAME, ToyCli, outcome, temp_files  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "kills.json"
MOMENTS = ["random", "random", "checkpoint-write", "long-term"]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chains", type=int, default=6)
    parser.add_argument("--kills", type=int, default=5, help="kills per chain")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-delay", type=float, default=2.5, help="seconds after start, for random moments")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-kills-") as folder:
        cli = ToyCli(Path(folder))
        rc, err = cli.run(cli.folder / "clean")
        if rc != 0:
            raise SystemExit(f"the uninterrupted run failed:\n{err}")
        clean = outcome(cli.folder / "clean")
        chains = []
        for index in range(args.chains):
            out = cli.folder / f"chain-{index}"
            # long-term moments last: once the long-term fine-tune is reached, little of the run is left to kill
            plan = sorted((rng.choice(MOMENTS) for _ in range(args.kills)), key=lambda m: m == "long-term")
            kills = cli.kill_chain(out, plan, rng, max_delay=args.max_delay)
            if kills and not kills[-1]["landed"]:
                rc, err = kills.pop()["rc"], ""  # that process ran to the end before its moment came
            else:
                rc, err = cli.run(out, *(("--resume",) if (out / "config.yaml").exists() else ()))
            # after each kill, the next process ran on: killed again (-9) or finished (0), never an error
            resumed_ok = [k["rc"] in (0, -9) for k in kills[1:]] + [rc == 0]
            equal = rc == 0 and outcome(out) == clean
            clean_dir = rc == 0 and not temp_files(out) and not (out / LOCK_NAME).exists()
            for kill, ok in zip(kills, resumed_ok):
                kill["survived"] = bool(kill["landed"] and ok and equal)
            chains.append({"chain": index, "kills": kills, "final_rc": rc, "equal_to_uninterrupted": equal,
                           "no_temp_files_or_lock_left": clean_dir, "final_stderr_tail": err[-300:] if rc else ""})
            print(f"chain {index}: {len(kills)} kills ({', '.join(k['moment'] for k in kills)}); final rc {rc}; "
                  f"equal to the uninterrupted run: {equal}", flush=True)
    kills = [k for c in chains for k in c["kills"]]
    by_moment = {}
    for moment in sorted(set(MOMENTS)):
        mine = [k for k in kills if k["moment"] == moment]
        by_moment[moment] = {"sent": len(mine), "survived": sum(k["survived"] for k in mine)}
    phases = Counter(re.sub(r"\d{4}", "NNNN", k["last_event"]) or "(none)" for k in kills)
    total = {"sent": len(kills), "survived": sum(k["survived"] for k in kills),
             "chains_equal": sum(c["equal_to_uninterrupted"] for c in chains), "chains": len(chains)}
    print(f"\n{'moment':<18} {'kills sent':>10} {'survived':>9}")
    for moment, row in by_moment.items():
        print(f"{moment:<18} {row['sent']:>10} {row['survived']:>9}")
    print(f"{'all':<18} {total['sent']:>10} {total['survived']:>9}")
    print(f"kills survived / tried: {total['survived']}/{total['sent']}; chains equal to the uninterrupted run: "
          f"{total['chains_equal']}/{total['chains']}; last event before each kill: {dict(phases)}")
    result = {"command": "python benchmarks/bench_kills.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "date": time.strftime("%Y-%m-%d"), "python": platform.python_version(), "seed": args.seed,
              "seconds": round(time.perf_counter() - start), "total": total, "by_moment": by_moment,
              "last_event_before_kill": dict(phases), "chains": chains}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
