"""``haptinet train``: fit the two ILMP networks (user motion, box motion) with torch — eq. 5.

θ_q* = argmin Σ_t ‖G_θq(J_q(t)) − V_q(t)‖², q ∈ {user, box}: mean squared error between the
predicted and the measured next ``horizon`` velocities. Seeded; split into training and
validation *by trial* (samples of one trial are strongly correlated); Adam with early stopping
on the validation loss; the best weights are kept. Saved as a model file (see
``predictors/model_file.py``) with the feature layout and normalisation.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from predictors.dataset import TrialRecord
from predictors.features import FeatureSpec, trial_samples
from predictors.mlp import NumpyMLP
from predictors.model_file import ChannelModel

ProgressFn = Callable[[float, str], None]


def samples(
    spec: FeatureSpec, records: list[TrialRecord]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inputs, outputs and trial index of every sample: each user of each trial, as a partner."""
    xs, ys, gs = [], [], []
    for i, rec in enumerate(records):
        for u in range(rec.users):
            x, y = trial_samples(spec, rec.user(u), rec.target_x_m)
            xs.append(x)
            ys.append(y)
            gs.append(np.full(len(x), i))
    if not xs:
        raise ValueError("the dataset has no usable samples")
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(gs)


def train_channel(
    spec: FeatureSpec,
    records: list[TrialRecord],
    seed: int = 0,
    hidden: tuple[int, ...] = (128, 128),
    epochs: int = 80,
    patience: int = 8,
    batch: int = 1024,
    lr: float = 2e-3,
    val_fraction: float = 0.15,
    input_noise: float = 0.05,
    weight_decay: float = 1e-4,
    progress: ProgressFn | None = None,
) -> tuple[ChannelModel, dict[str, Any]]:
    import torch

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    x, y, groups = samples(spec, records)
    trials = np.unique(groups)
    n_val = max(1, round(val_fraction * len(trials))) if len(trials) > 1 else 0
    val_trials = set(rng.choice(trials, size=n_val, replace=False).tolist()) if n_val else set()
    is_val = np.isin(groups, list(val_trials))
    if not is_val.any():  # one trial only: hold out its last 15 %
        is_val = np.arange(len(x)) >= int(0.85 * len(x))
    xt, yt = x[~is_val], y[~is_val]
    x_mean, x_std = xt.mean(axis=0), np.maximum(xt.std(axis=0), 1e-6)
    y_mean, y_std = yt.mean(axis=0), np.maximum(yt.std(axis=0), 1e-6)
    spec = replace(
        spec,
        x_mean=tuple(x_mean.tolist()),
        x_std=tuple(x_std.tolist()),
        y_mean=tuple(y_mean.tolist()),
        y_std=tuple(y_std.tolist()),
    )

    def norm(a: np.ndarray, m: np.ndarray, s: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(((a - m) / s).astype(np.float32))

    tx, ty = norm(xt, x_mean, x_std), norm(yt, y_mean, y_std)
    vx, vy = norm(x[is_val], x_mean, x_std), norm(y[is_val], y_mean, y_std)
    sizes = [spec.n_inputs, *hidden, spec.horizon]
    layers: list[torch.nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(torch.nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(torch.nn.Tanh())
    net = torch.nn.Sequential(*layers)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=3)
    loss_fn = torch.nn.MSELoss()
    best = (float("inf"), 0, [p.detach().clone() for p in net.parameters()])
    gen = torch.Generator().manual_seed(seed)
    t0 = time.monotonic()
    history = []
    for epoch in range(epochs):
        net.train()
        order = torch.randperm(len(tx), generator=gen)
        total = 0.0
        for start in range(0, len(tx), batch):
            idx = order[start : start + batch]
            opt.zero_grad()
            xb = tx[idx]
            if input_noise > 0.0:
                # Noise on the (normalised) inputs: a smoother map, less gain for the feedback
                # loop a predictor inside a coupled room closes through its partners.
                xb = xb + input_noise * torch.randn(xb.shape, generator=gen)
            loss = loss_fn(net(xb), ty[idx])
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        net.eval()
        with torch.no_grad():
            val = float(loss_fn(net(vx), vy))
        sched.step(val)
        history.append({"epoch": epoch + 1, "train_loss": total / len(tx), "val_loss": val})
        if val < best[0]:
            best = (val, epoch + 1, [p.detach().clone() for p in net.parameters()])
        if progress is not None:
            progress(
                (epoch + 1) / epochs,
                f"{spec.channel}: epoch {epoch + 1} train {total / len(tx):.4f} val {val:.4f}",
            )
        if epoch + 1 - best[1] >= patience:
            break
    with torch.no_grad():
        for p, b in zip(net.parameters(), best[2], strict=True):
            p.copy_(b)
    params = [p.detach().double().numpy() for p in net.parameters()]
    mlp = NumpyMLP(params[0::2], params[1::2], "tanh")
    # Validation error in physical units, against the constant-velocity baseline.
    yv = y[is_val]
    pred = mlp((x[is_val] - x_mean) / x_std) * y_std + y_mean
    v0 = x[is_val][:, _column(spec, spec.own_velocity)]
    if spec.residual:  # back to absolute velocities: CVMP's own prediction is then v0
        yv = yv + v0[:, None]
        pred = pred + v0[:, None]
    rms = np.sqrt(np.mean((pred - yv) ** 2, axis=0)) * 1000
    rms_cv = np.sqrt(np.mean((v0[:, None] - yv) ** 2, axis=0)) * 1000
    report = {
        "channel": spec.channel,
        "inputs": list(spec.inputs),
        "samples_train": len(tx),
        "samples_val": len(vx),
        "val_trials": sorted(int(v) for v in val_trials),
        "best_epoch": best[1],
        "epochs_run": len(history),
        "seconds": round(time.monotonic() - t0, 1),
        "val_rms_mm_s": round(float(np.mean(rms)), 3),
        "val_rms_mm_s_by_step": [round(float(v), 3) for v in rms],
        "cvmp_val_rms_mm_s": round(float(np.mean(rms_cv)), 3),
        "history": history,
    }
    return ChannelModel(spec, mlp), report


def _column(spec: FeatureSpec, name: str) -> int:
    """Index of the latest sample of ``name`` in the input vector."""
    i = spec.inputs.index(name)
    return i * spec.history + spec.history - 1
