"""``fusion-replay train``: train fusion networks from recordings with ground truth."""

from __future__ import annotations

import math
from pathlib import Path

import click

from fusion.indoor import load_train_spec, train_from_spec

__all__ = ["train"]


@click.group(name="train")
def train() -> None:
    """Train a fusion network from recordings with ground truth."""


@train.command(name="scan-nn")
@click.argument("config", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Model path (overrides train.out).")
@click.option("--epochs", type=int, default=None, help="Override the number of epochs.")
@click.option("--overwrite", is_flag=True,
              help="Replace an existing model file at train.out (--out replaces the file it "
              "names without this flag).")
@click.option("--progress/--no-progress", default=True,
              help="Show the progress bar (on a terminal; a one-line status per epoch "
              "otherwise).")
def scan_nn(config: Path, out: Path | None, epochs: int | None, overwrite: bool,
            progress: bool) -> None:  # fmt: skip
    """Train the per-beam scan fusion network described by CONFIG (TOML)."""
    from dataclasses import replace

    from fusion.errors import FusionError

    spec = load_train_spec(config)
    if out is not None:
        spec = replace(spec, out=out.resolve())
    elif spec.out.exists() and not overwrite:
        # The example configs' train.out is a model file shipped with the project: a user who
        # names only the config never replaces it by accident.
        raise FusionError(f"{config}: train.out {spec.out} already exists; write the model "
                          "elsewhere with --out PATH, or replace it with --overwrite")
    if epochs is not None:
        spec = replace(spec, overrides={**spec.overrides, "epochs": epochs})
        spec.config()
    model = train_from_spec(spec, progress=progress)
    val = model.history.get("val_loss", [])
    best = min((v for v in val if math.isfinite(v)), default=math.nan)
    scale = model.config.range_max_m
    click.echo(
        f"saved {spec.out} ({spec.preset}: inputs {','.join(model.config.inputs)}, "
        f"hidden {len(model.config.hidden)}x{model.config.hidden[0] if model.config.hidden else 0}"
        f", {model.config.epochs} epochs; best val RMSE {math.sqrt(best) * scale:.3f} m)"
    )
