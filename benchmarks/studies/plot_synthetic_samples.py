"""Draws a few synthetic scenes (rgb, depth, classes) into docs/img/synthetic-samples.png.

    python benchmarks/studies/plot_synthetic_samples.py [--indices 12 16 19 22 27] \
        [--out docs/img/synthetic-samples.png]
"""

import argparse
import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.colors import ListedColormap
from matplotlib.patches import Patch

from netadapt.data.synthetic import CLASS_NAMES, render_split_sample

OUT = Path(__file__).resolve().parents[2] / "docs" / "img" / "synthetic-samples.png"
CLASS_COLOURS = ListedColormap(["#8c564b", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#1f77b4"])
MAX_DEPTH_SHOWN = 10.0  # metres; NYU Depth v2's range


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--indices", type=int, nargs="+", default=[12, 16, 19, 22, 27], help="train sample indices"
    )
    parser.add_argument("--size", type=int, nargs=2, default=(224, 224), metavar=("HEIGHT", "WIDTH"))
    parser.add_argument("--out", type=Path, default=OUT)
    return parser.parse_args(argv)


def draw(indices, size) -> plt.Figure:
    """One column per sample: rgb, depth and class map; the last, narrow column holds the keys."""
    columns = len(indices)
    fig, axes = plt.subplots(
        3, columns + 1, figsize=(2.6 * columns + 1.4, 8.0), width_ratios=[1] * columns + [0.08], squeeze=False
    )
    for column, index in enumerate(indices):
        sample = render_split_sample(0, "train", index, *size)
        axes[0, column].imshow(sample.rgb.transpose(1, 2, 0))
        axes[0, column].set_title(f"train sample {index}", fontsize=9)
        depth_image = axes[1, column].imshow(sample.depth[0], cmap="viridis", vmin=0, vmax=MAX_DEPTH_SHOWN)
        axes[2, column].imshow(
            sample.classes,
            cmap=CLASS_COLOURS,
            vmin=-0.5,
            vmax=len(CLASS_NAMES) - 0.5,
            interpolation="nearest",
        )
    for ax in axes[:, :columns].ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    for row, label in enumerate(("rgb", "z-depth", "classes")):
        axes[row, 0].set_ylabel(label)
    fig.colorbar(depth_image, cax=axes[1, -1], label="metres (near is dark)")
    axes[0, -1].axis("off")
    axes[2, -1].axis("off")
    handles = [Patch(color=CLASS_COLOURS(i), label=name) for i, name in enumerate(CLASS_NAMES)]
    axes[2, -1].legend(handles=handles, loc="center left", fontsize=8, frameon=False)
    fig.tight_layout()
    return fig


def save_png(fig: plt.Figure, path: Path) -> None:
    """Atomic write: the old picture stays whole until the new one is complete."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".png")
    os.chmod(tmp, 0o644)  # mkstemp makes it private; the result is an ordinary shared file
    with os.fdopen(fd, "wb") as f:
        fig.savefig(f, format="png", dpi=80, bbox_inches="tight")
    os.replace(tmp, path)


def main(argv=None) -> None:
    args = parse_args(argv)
    fig = draw(args.indices, tuple(args.size))
    save_png(fig, args.out)
    print(f"wrote {args.out} ({args.out.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()
