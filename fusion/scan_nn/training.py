"""Training: Adam on the MSE of normalised ranges, validated on the last scans.

Training: Adam on the MSE of normalised ranges, a validation split by scan, deterministic for a
seed and thread count.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fusion.errors import ModelError
from fusion.scan_nn.config import DERIVED, NNConfig, context_sensors
from fusion.scan_nn.features import BeamDataset, make_features, target_from_truth
from fusion.scan_nn.network import TrainedModel, build_model
from replay.progress import long_step

__all__ = ["train"]


def train(
    dataset: BeamDataset,
    config: NNConfig,
    *,
    progress: bool = False,
    threads: int | None = None,
) -> TrainedModel:
    """Train with Adam on the MSE; deterministic for a given ``config.seed`` and thread count.

    The validation split is by scan: the last ``val_fraction`` of the scan indices.
    """
    import torch

    config.validate()
    if len(dataset) == 0:
        raise ModelError("the training set is empty")
    for derived in DERIVED:
        if derived in config.inputs and dataset.inputs.sensor(derived) is None:
            raise ModelError(f"this network takes {derived}: build the dataset with {derived}_m")
    if context_sensors(config) and dataset.inputs.context_m is None:
        raise ModelError("this network uses neighbour context: build the dataset with context_m")
    prev_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        x_all = make_features(config, dataset.inputs)
        y_all = target_from_truth(dataset.truth_m, config.range_max_m)
        scans = np.unique(dataset.scan_index)
        n_val = math.floor(len(scans) * config.val_fraction)
        val_scans = scans[len(scans) - n_val :] if n_val > 0 else scans[:0]
        is_val = np.isin(dataset.scan_index, val_scans)
        x_tr = torch.from_numpy(np.ascontiguousarray(x_all[~is_val]))
        y_tr = torch.from_numpy(np.ascontiguousarray(y_all[~is_val]))
        x_va = torch.from_numpy(np.ascontiguousarray(x_all[is_val]))
        y_va = torch.from_numpy(np.ascontiguousarray(y_all[is_val]))
        if x_tr.shape[0] == 0:
            raise ModelError("no training rows left after the validation split")

        model = build_model(config, seed=config.seed)
        trained = TrainedModel(config=config, model=model)
        gen = torch.Generator().manual_seed(config.seed)
        opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        steps_per_epoch = math.ceil(x_tr.shape[0] / config.batch_size)
        total = max(1, steps_per_epoch * config.epochs)
        sched = (
            torch.optim.lr_scheduler.LambdaLR(
                opt, lambda k: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(k, total) / total))
            )
            if config.lr_schedule == "cosine"
            else None
        )
        loss_fn = torch.nn.MSELoss()
        history: dict[str, list[float]] = {"train_loss": [], "val_loss": []}
        best: tuple[float, dict[str, Any]] | None = None
        bar = long_step("train scan-nn", total=config.epochs, unit="epoch", wanted=progress)
        for _epoch in range(config.epochs):
            model.train()
            perm = torch.randperm(x_tr.shape[0], generator=gen)
            total_loss = 0.0
            for k in range(steps_per_epoch):
                idx = perm[k * config.batch_size : (k + 1) * config.batch_size]
                opt.zero_grad(set_to_none=True)
                loss = loss_fn(trained.forward_normalised(x_tr[idx]), y_tr[idx])
                loss.backward()
                opt.step()
                if sched is not None:
                    sched.step()
                total_loss += float(loss.detach()) * int(idx.shape[0])
            history["train_loss"].append(total_loss / x_tr.shape[0])
            model.eval()
            with torch.inference_mode():
                val = (
                    float(loss_fn(trained.forward_normalised(x_va), y_va))
                    if x_va.shape[0]
                    else math.nan
                )
            history["val_loss"].append(val)
            if config.keep_best and math.isfinite(val) and (best is None or val < best[0]):
                best = (val, {k: v.detach().clone() for k, v in model.state_dict().items()})
            scale = config.range_max_m
            bar.set_postfix(
                train_rmse_m=f"{math.sqrt(history['train_loss'][-1]) * scale:.3f}",
                val_rmse_m=f"{math.sqrt(val) * scale:.3f}" if math.isfinite(val) else "-",
            )
            bar.update(1)
        bar.close()
        if best is not None:
            model.load_state_dict(best[1])
        model.eval()
        trained.history = history
        return trained
    finally:
        torch.set_num_threads(prev_threads)
