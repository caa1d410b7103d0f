"""Has more training stopped paying? The FastDepth reference's test delta1 against its training steps in all,
across the stages that trained it on:

- the shipped recipe (`experiments/references/fastdepth.yaml`, 6,000 steps from scratch);
- the reference control of the flagship's head-to-head: the shipped weights given 6,000 more steps (12,000 in all),
  one point, from its JSON;
- the doubling test of that network: 12,000 more steps planned (24,000 in all), as far as it ran;
- the 24,000-step recipe (`experiments/references/fastdepth-24k.yaml`: the shipped weights given 18,000 more), if
  its learning curve is there.

Each stage's steps are counted from the start of the shipped recipe. Reads only shipped files; writes one PNG.

    python benchmarks/studies/plot_reference_steps.py --out docs/img/reference-fastdepth-steps.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from netadapt.io import atomic_path
from netadapt.runs.rundir import read_rows

RESULTS = Path(__file__).resolve().parents[1] / "results"


def curve(path: Path, offset: int) -> tuple[list[int], list[float]]:
    rows = read_rows(path)
    return [offset + int(r["step"]) for r in rows], [float(r["test_delta1"]) for r in rows]


def control_score(path: Path) -> float:
    rows = json.loads(path.read_text())["rows"]
    return next(r["test_delta1"] for r in rows if r["family"] == "reference_ft")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="docs/img/reference-fastdepth-steps.png")
    args = parser.parse_args()

    fig, ax = plt.subplots(figsize=(7, 4))
    steps, score = curve(RESULTS / "reference-fastdepth" / "learning_curve.csv", 0)
    ax.plot(steps, score, "o-", color="C0", label="shipped recipe (6,000 steps, lr 1e-3)")
    control = control_score(RESULTS / "head-to-head-6000" / "head-to-head-deciding-confirmed-refctl.json")
    ax.plot([steps[-1], 12000], [score[-1], control], ":", color="C1")
    ax.plot([12000], [control], "D", color="C1", label="+6,000 steps, lr 3e-4 (head-to-head's reference control)")
    steps, score = curve(RESULTS / "reference-fastdepth-doubling" / "learning_curve.csv", 12000)
    ax.plot([12000] + steps, [control] + score, "s-", color="C2",
            label="its doubling test: +12,000 steps planned, lr 3e-4 (stopped)")
    longer = RESULTS / "reference-fastdepth-24k" / "learning_curve.csv"
    if longer.is_file():
        steps, score = curve(longer, 6000)
        ax.plot(steps, score, "^-", color="C3", label="24,000-step recipe: +18,000 steps, lr 3e-4")
    ax.axhspan(control, control + 0.01, color="C1", alpha=0.12, lw=0,
               label="within 1 point above the 12,000-step network")
    ax.set_xlabel("training steps in all (batch 8, 224x224)")
    ax.set_ylabel("test delta1 (1000 scenes)")
    ax.set_title("FastDepth reference: does doubling the steps add less than 1 point?", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    print(out)


if __name__ == "__main__":
    main()
