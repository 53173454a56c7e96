"""``crl data view``: a PNG of paired frames, the variants of each sampled row side by side."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from crl.errors import UserError


def view(path: str | Path, out: str | Path = "pairs.png", rows: list[int] | None = None, count: int = 4) -> Path:
    """Write ``out``: one line per dataset row (``rows``, or ``count`` spread over the dataset), one
    column per variant, each frame in metres on the same colour scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from crl.data.reader import PairedDepthDataset

    out = Path(out)
    if out.suffix.lower() not in (".png", ".pdf", ".svg", ".jpg"):
        out = out.with_name(out.name + ".png")  # what matplotlib would write; report the real name
    dataset = PairedDepthDataset(path, stack=1, split="all")
    if count < 1:
        raise UserError(f"count {count} is not valid; need at least 1 row to show")
    if rows is None:
        rows = np.linspace(0, len(dataset) - 1, min(count, len(dataset))).round().astype(int).tolist()
    for row in rows:
        if not 0 <= row < len(dataset):
            raise UserError(f"row {row} is outside the dataset's 0..{len(dataset) - 1}")
    depth_max = dataset.sim_config.depth_max
    variants = dataset.variants
    figure, axes = plt.subplots(len(rows), len(variants), figsize=(2.2 * len(variants), 2.2 * len(rows)),
                                squeeze=False)
    for line, row in enumerate(rows):
        sample = dataset[row]
        for column, name in enumerate(variants):
            axis = axes[line, column]
            axis.imshow(sample["depth"][column, -1].numpy(), cmap="viridis", vmin=0.0, vmax=depth_max)
            axis.set_xticks([])
            axis.set_yticks([])
            if line == 0:
                axis.set_title(name)
            if column == 0:
                axis.set_ylabel(f"ep {int(sample['episode'])} uav {int(sample['agent'])}\nstep {int(sample['step'])}",
                                fontsize=8)
    figure.suptitle(f"{Path(path).name}: paired depth (0..{depth_max:g} m)", fontsize=9)
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=100)
    plt.close(figure)
    dataset.close()
    return out
