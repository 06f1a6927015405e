"""Render one noisy depth frame on each terrain into a PNG, to look at what the camera sees.

python scripts/depth_preview.py [out.png]
"""

from __future__ import annotations

import logging
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from optistate_env.sim import TERRAINS, World


def main(out: str = "depth_preview.png") -> None:
    fig, axes = plt.subplots(1, len(TERRAINS), figsize=(4 * len(TERRAINS), 4))
    for ax, terrain in zip(axes, TERRAINS, strict=True):
        world = World(terrain=terrain, seed=0)
        img = world.render_depth()
        ax.imshow(img, cmap="viridis", vmin=0.0, vmax=1.2)
        ax.set_title(f"{terrain} ({world.camera.backend})")
        ax.axis("off")
        world.close()
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    logging.getLogger(__name__).info("wrote %s", out)


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    main(*sys.argv[1:2])
