"""Overview picture of a terrain grid: hill-shaded height map with each tile's type and difficulty.

    python -m warp_biped.terrains.render --out terrains.png [--rows 10 --cols 8 --tile_size 8 --seed 0]
"""

from __future__ import annotations

import argparse

import numpy as np

from .grid import TerrainCfg, TerrainGrid


def render(grid: TerrainGrid, out: str, dpi: int = 120, max_pixels: int = 1200) -> None:
    """Write a PNG of ``grid`` to ``out``: x (rows, difficulty) runs up the picture, y (columns, type) across."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LightSource

    h = grid.heights
    step = max(1, int(np.ceil(max(h.shape) / max_pixels)))  # subsample big grids, the picture needs no more
    hs = h[::step, ::step].astype(np.float64)
    x0, x1, y0, y1 = grid.extent
    ls = LightSource(azdeg=315, altdeg=45)
    rgb = ls.shade(hs, cmap=plt.get_cmap("terrain"), vert_exag=3.0 / (grid.horizontal_scale * step), blend_mode="soft")

    R, C = grid.cfg.num_rows, grid.cfg.num_cols
    fig, ax = plt.subplots(figsize=(2.5 + 1.2 * C, 1.0 + 1.2 * R))
    ax.imshow(rgb, origin="lower", extent=(y0, y1, x0, x1), interpolation="nearest")
    L = grid.tile_size
    for r in range(R + 1):
        ax.axhline(r * L, color="k", lw=0.4, alpha=0.5)
    for c in range(C + 1):
        ax.axvline(c * L, color="k", lw=0.4, alpha=0.5)
    for r in range(R):
        for c in range(C):
            ax.text(
                (c + 0.5) * L, (r + 0.5) * L, f"{grid.tile_variants[r, c]}\nd={grid.tile_difficulty[r, c]:.2f}",
                ha="center", va="center", fontsize=6, color="k",
                bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.6),
            )
    ax.set_xlabel("y (m): columns = terrain types")
    ax.set_ylabel("x (m): rows = difficulty levels")
    ax.set_title(f"terrain grid {R} x {C}, tiles {L:g} m, heights {h.min():.2f}..{h.max():.2f} m")
    fig.colorbar(
        plt.cm.ScalarMappable(norm=plt.Normalize(h.min(), h.max()), cmap="terrain"), ax=ax, label="height (m)"
    )
    fig.tight_layout()
    fig.savefig(out, dpi=dpi)
    plt.close(fig)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="terrains.png")
    p.add_argument("--rows", type=int, default=TerrainCfg.num_rows)
    p.add_argument("--cols", type=int, default=TerrainCfg.num_cols)
    p.add_argument("--tile_size", type=float, default=TerrainCfg.tile_size)
    p.add_argument("--horizontal_scale", type=float, default=TerrainCfg.horizontal_scale)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    cfg = TerrainCfg(num_rows=a.rows, num_cols=a.cols, tile_size=a.tile_size, horizontal_scale=a.horizontal_scale,
                     seed=a.seed)
    render(TerrainGrid(cfg), a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
