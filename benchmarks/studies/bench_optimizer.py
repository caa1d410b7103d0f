"""Which optimizer trains FastDepth from scratch faster on the synthetic scenes: SGD (the paper's) or AdamW?

Both train the same network (same seed, same batches, cosine schedule) for the same steps, each at its usual
learning rate (SGD 0.01 with momentum 0.9, AdamW 0.001), and are scored on the same test scenes.

    python benchmarks/studies/bench_optimizer.py --size 128 128 --steps 600
"""

from __future__ import annotations

import argparse
import time

import torch

from netadapt import create_model
from netadapt.io import write_json_atomic
from netadapt.plugins.tasks import create_task
from netadapt.pruning.finetune import finetune
from netadapt.runs.config import load_config

RUNS = (("sgd", 0.01), ("adamw", 0.001))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="experiments/fastdepth-quick.yaml")
    parser.add_argument("--size", type=int, nargs=2, default=[128, 128])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--train-samples", type=int, default=20000)
    parser.add_argument("--test-samples", type=int, default=200)
    parser.add_argument("--out", default="benchmarks/results/optimizer.json")
    args = parser.parse_args()
    torch.set_num_threads(2)
    rows = []
    for optimizer, lr in RUNS:
        cfg = load_config(args.config, [f"input_size=[{args.size[0]}, {args.size[1]}]", "device=cpu",
                                        f"data.train_samples={args.train_samples}",
                                        f"data.test_samples={args.test_samples}", f"pretrain.steps={args.steps}",
                                        "pretrain.schedule=cosine", f"pretrain.optimizer={optimizer}",
                                        f"pretrain.lr={lr}"])
        model, task = create_model(cfg), create_task(cfg)
        result = finetune(model, task, cfg.pretrain, seed=cfg.seed, progress=True, desc=optimizer)
        metrics = task.evaluate(model, "test")
        rows.append({"optimizer": optimizer, "lr": lr, "final_loss": result.final_loss,
                     "images_per_s": result.images_per_s, "test": metrics})
    print(f"FastDepth from scratch at {args.size[0]}x{args.size[1]}, {args.steps} steps of batch "
          f"{cfg.pretrain.batch_size}, {args.train_samples} training scenes, {args.test_samples} test scenes")
    print(f"{'optimizer':<10}{'lr':>8}{'loss':>8}{'delta1':>8}{'rmse [m]':>10}")
    for r in rows:
        print(f"{r['optimizer']:<10}{r['lr']:>8}{r['final_loss']:>8.3f}{r['test']['delta1']:>8.3f}"
              f"{r['test']['rmse']:>10.3f}")
    write_json_atomic(args.out, {"benchmark": "optimizer", "size": args.size, "steps": args.steps,
                                 "train_samples": args.train_samples, "test_samples": args.test_samples,
                                 "runs": rows, "torch": torch.__version__, "date": time.strftime("%Y-%m-%d")})


if __name__ == "__main__":
    main()
