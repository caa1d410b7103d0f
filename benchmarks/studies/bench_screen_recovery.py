"""What the screen misjudges: the val score of single cuts of the reference after BatchNorm re-estimation (what
`netadapt.top_k` screening ranks by) and after 4, 8 and 20 steps of the short-term fine-tune.

Each cut is one group of the config's reference pruned by L2 norm to the given width; BatchNorm is re-estimated on
`netadapt.bn_batches` training batches as the screen does, then the config's `netadapt.short_term` recipe
(`--lr` overrides its learning rate) distils from the reference. The cuts default to the flagship's iteration 0:
three it fine-tuned, and three its screen dropped.

    python benchmarks/studies/bench_screen_recovery.py experiments/fastdepth.yaml
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch
from torch.utils.data import DataLoader

from netadapt.io import write_json_atomic
from netadapt.plugins.tasks import create_task
from netadapt.pruning.engine import reestimate_batchnorm
from netadapt.pruning.finetune import finetune
from netadapt.pruning.groups import channel_groups, pruned_copy
from netadapt.runs.checkpoint import create_model
from netadapt.runs.config import load_config

CUTS = ["encoder.10@312", "encoder.9@312", "encoder.2@80", "encoder.1+decoder.4@48", "decoder.5@24", "decoder.5@16"]
STEPS = (4, 8, 20)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default="experiments/fastdepth.yaml")
    parser.add_argument("--cuts", nargs="+", default=CUTS, metavar="GROUP@WIDTH")
    parser.add_argument("--lr", type=float, default=None, help="short-term learning rate (default: the config's)")
    parser.add_argument("--out", default="benchmarks/results/screen_recovery.json")
    args = parser.parse_args()
    cfg = load_config(args.config)
    task = create_task(cfg)
    reference = create_model(cfg).eval()
    example = torch.zeros(1, 3, *cfg.input_size)
    groups = {g.name: g for g in channel_groups(reference, example)}
    loader = DataLoader(task.dataset("train"), batch_size=cfg.netadapt.short_term.batch_size, shuffle=True,
                        generator=torch.Generator().manual_seed(cfg.seed))
    batches = []
    for rgb, _ in loader:
        batches.append(rgb)
        if len(batches) >= cfg.netadapt.bn_batches:
            break
    recipe = cfg.netadapt.short_term
    if args.lr is not None:
        recipe = dataclasses.replace(recipe, lr=args.lr)
    recipe = dataclasses.replace(recipe, steps=max(STEPS))
    metric = cfg.task.metric
    reference_score = task.evaluate(reference, "val")[metric]
    print(f"reference val {metric} {reference_score:.4f}; short-term lr {recipe.lr:g}\n")
    print(f"{'cut':<26}{'screen':>8}" + "".join(f"{f'{s} steps':>10}" for s in STEPS) + f"{'recovery':>10}")
    rows = []
    for cut in args.cuts:
        name, width = cut.rsplit("@", 1)
        if name not in groups:
            raise SystemExit(f"--cuts: no group {name!r} in {args.config} (groups: {', '.join(groups)})")
        model = pruned_copy(reference, groups[name], int(width))
        reestimate_batchnorm(model, batches)
        scores = [task.evaluate(model, "val")[metric]]
        state = None
        for steps in STEPS:
            state = finetune(model, task, recipe, seed=cfg.seed + 1, progress=False, teacher=reference,
                             resume=state, stop_at=steps).state
            scores.append(task.evaluate(model.eval(), "val")[metric])
        rows.append({"cut": cut, "screen": scores[0], **{f"steps_{s}": v for s, v in zip(STEPS, scores[1:])}})
        print(f"{cut:<26}{scores[0]:>8.4f}" + "".join(f"{v:>10.4f}" for v in scores[1:])
              + f"{scores[-1] - scores[0]:>+10.4f}")
    write_json_atomic(args.out, {"benchmark": "screen_recovery", "config": args.config, "metric": metric,
                                 "lr": recipe.lr, "reference_val": reference_score,
                                 "date": time.strftime("%Y-%m-%d"), "rows": rows})


if __name__ == "__main__":
    main()
