"""Is the synthetic depth task a real learning problem? FastDepth trained briefly against a constant predictor.

Trains FastDepth (the paper's MobileNet-NNConv5, depthwise, skip-add) from scratch on the synthetic scenes, then
scores it and a constant mean-depth predictor (the mean of the training depths) on the test split.

    python benchmarks/studies/bench_depth_learnability.py --size 128 128 --steps 600
"""

from __future__ import annotations

import argparse
import time

import torch
from torch import nn

from netadapt import create_model
from netadapt.io import write_json_atomic
from netadapt.pruning.finetune import finetune
from netadapt.runs.config import load_config
from netadapt.tasks import create_task


class Constant(nn.Module):
    def __init__(self, value: float):
        super().__init__()
        self.value = value
        self.dummy = nn.Parameter(torch.zeros(1))

    def forward(self, x):
        return torch.full((x.shape[0], 1, *x.shape[2:]), self.value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="experiments/fastdepth.yaml")
    parser.add_argument("--size", type=int, nargs=2, default=[128, 128])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--train-samples", type=int, default=2000)
    parser.add_argument("--test-samples", type=int, default=200)
    parser.add_argument("--out", default="benchmarks/results/depth_learnability.json")
    args = parser.parse_args()
    cfg = load_config(args.config, [f"input_size=[{args.size[0]}, {args.size[1]}]", "device=cpu",
                                    f"data.train_samples={args.train_samples}",
                                    f"data.test_samples={args.test_samples}", f"pretrain.steps={args.steps}"])
    task = create_task(cfg)
    train = task.dataset("train")
    mean_depth = float(torch.stack([train[i][1].mean() for i in range(0, len(train), 10)]).mean())
    constant = task.evaluate(Constant(mean_depth), "test")
    torch.manual_seed(cfg.seed)
    model = create_model(cfg)
    start = time.perf_counter()
    result = finetune(model, task, cfg.pretrain, seed=cfg.seed, progress=True, desc="train")
    trained = task.evaluate(model, "test")
    seconds = time.perf_counter() - start
    print(f"FastDepth at {args.size[0]}x{args.size[1]}, {args.steps} steps of batch {cfg.pretrain.batch_size} "
          f"({seconds:.0f} s, {result.images_per_s:.1f} img/s), test split of {args.test_samples} scenes")
    print(f"{'predictor':<28}{'delta1':>8}{'rmse [m]':>10}{'absrel':>8}")
    for name, m in ((f"constant {mean_depth:.2f} m", constant), ("FastDepth, trained", trained)):
        print(f"{name:<28}{m['delta1']:>8.3f}{m['rmse']:>10.3f}{m['absrel']:>8.3f}")
    write_json_atomic(args.out, {"benchmark": "depth_learnability", "size": args.size, "steps": args.steps,
                                 "batch_size": cfg.pretrain.batch_size, "seconds": seconds,
                                 "images_per_s": result.images_per_s, "mean_depth": mean_depth,
                                 "constant": constant, "trained": trained, "torch": torch.__version__,
                                 "date": time.strftime("%Y-%m-%d")})


if __name__ == "__main__":
    main()
