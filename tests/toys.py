"""Small models and a small task for fast engine tests."""

import torch
from torch import nn
from torch.utils.data import Dataset


class TinyEncoderDecoder(nn.Module):
    """Two encoder convs, an additive skip, a decoder conv and a 1-channel head: three channel groups."""

    def __init__(self, width=32):
        super().__init__()
        self.enc1 = nn.Sequential(nn.Conv2d(3, width, 3, padding=1, bias=False), nn.BatchNorm2d(width), nn.ReLU())
        self.enc2 = nn.Sequential(nn.Conv2d(width, 2 * width, 3, stride=2, padding=1, bias=False),
                                  nn.BatchNorm2d(2 * width), nn.ReLU())
        self.dec1 = nn.Sequential(nn.Conv2d(2 * width, width, 3, padding=1, bias=False), nn.BatchNorm2d(width),
                                  nn.ReLU(), nn.Upsample(scale_factor=2, mode="nearest"))
        self.head = nn.Conv2d(width, 1, 1)

    def forward(self, x):
        skip = self.enc1(x)
        return self.head(self.dec1(self.enc2(skip)) + skip)


class PatternData(Dataset):
    """Inputs with a learnable target: the mean of the three channels, smoothed."""

    def __init__(self, n, size=16, seed=0):
        gen = torch.Generator().manual_seed(seed)
        self.x = torch.rand(n, 3, size, size, generator=gen)
        self.y = self.x.mean(1, keepdim=True) * 2 + 0.5

    def __len__(self):
        return len(self.x)

    def __getitem__(self, i):
        return self.x[i], self.y[i]


class ToyTask:
    """Regression; the metric `score` is 1 - MAE, higher is better."""

    metric = "score"
    higher_is_better = {"score": True, "mae": False}

    def __init__(self, fail_when=None):
        self.data = {"train": PatternData(64, seed=0), "val": PatternData(16, seed=1), "test": PatternData(16, seed=2)}
        self.fail_when = fail_when

    def dataset(self, split):
        return self.data[split]

    def loss(self, output, target):
        if self.fail_when is not None and self.fail_when(output):
            raise RuntimeError("injected failure")
        return (output - target).abs().mean()

    @torch.no_grad()
    def evaluate(self, model, split, device="cpu", batch_size=8):
        was = model.training
        model.eval()
        x, y = self.data[split].x.to(device), self.data[split].y.to(device)
        mae = float((model(x) - y).abs().mean())
        model.train(was)
        return {"score": 1 - mae, "mae": mae}


def shipped_reference_configs(reference: str, sha256: str, experiments: tuple[str, ...]) -> list:
    """The named experiments' configs, after checking that the shipped reference checkpoint (a path from the
    repository root) is the documented file, within 20 MB, and that every one of them starts from it."""
    import hashlib
    from pathlib import Path

    from netadapt import load_config

    root = Path(__file__).parent.parent
    path = root / reference
    assert hashlib.sha256(path.read_bytes()).hexdigest() == sha256
    assert path.stat().st_size <= 20 * 2**20
    configs = [load_config(root / "experiments" / f"{name}.yaml") for name in experiments]
    assert [cfg.model.checkpoint for cfg in configs] == [reference] * len(experiments)
    return configs
