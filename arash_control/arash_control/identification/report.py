"""Plots and figures of an identification (``identify.sh --report DIR``). No rclpy.

Writes into ``DIR``:

* ``torques.png``: per joint, the measured (filtered) effort of the identification data against
  the identified model's prediction, and their difference;
* ``validation_<k>.png``: the same on each ``--validate`` data set;
* ``residual_spectrum.png``: per joint, the amplitude spectrum of the residual (Hann window, the
  decimated rate of the rows), identification data and validation data;
* ``parameters.png``: the base parameters identified (error bars: 2 standard deviations) beside
  those of ``cad`` and of the published ``identified`` set, each normalised by the largest
  magnitude of the three; and the joint losses beside the published ones;
* ``report.json``: the fit and validation figures, the base parameters of the three sets.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from arash_dynamics.config import JOINT_NAMES
from arash_dynamics.model import ConsoleModel

from .least_squares import IdentificationResult
from .regressor import ClosedChainRegressor
from .samples import SessionSamples
from .validation import predict, validate

UNITS = ("N m", "N m", "N")


def _plot_torques(
    path: Path, data: Sequence[SessionSamples], predicted: Sequence[np.ndarray], title: str
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(6, 1, figsize=(11, 13), sharex=True)
    offset = 0.0
    for d, p in zip(data, predicted):
        t = d.time - d.time[0] + offset
        for j in range(3):
            axes[2 * j].plot(
                t,
                d.tau[:, j],
                color="C0",
                lw=1.0,
                label="measured (filtered)" if offset == 0 else None,
            )
            axes[2 * j].plot(
                t,
                p[:, j],
                color="C1",
                lw=0.8,
                ls="--",
                label="identified model" if offset == 0 else None,
            )
            axes[2 * j + 1].plot(t, d.tau[:, j] - p[:, j], color="C3", lw=0.8)
        offset = t[-1] + 1.0
    for j, name in enumerate(JOINT_NAMES):
        axes[2 * j].set_ylabel(f"{name} [{UNITS[j]}]")
        axes[2 * j + 1].set_ylabel("residual")
        axes[2 * j].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s] (data sets one after another)")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _spectrum(residual: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    window = np.hanning(len(residual))
    amplitude = 2.0 * np.abs(np.fft.rfft((residual - residual.mean()) * window)) / window.sum()
    return np.fft.rfftfreq(len(residual), period), amplitude


def _plot_spectra(path: Path, sets: Mapping[str, tuple[SessionSamples, np.ndarray]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for label, (d, p) in sets.items():
        step = float(np.median(np.diff(d.time)))
        for j in range(3):
            f, a = _spectrum(d.tau[:, j] - p[:, j], step)
            axes[j].semilogy(f[1:], a[1:], lw=0.9, label=label)
    for j, name in enumerate(JOINT_NAMES):
        axes[j].set_ylabel(f"|residual| {name} [{UNITS[j]}]")
        axes[j].legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("frequency [Hz]")
    axes[0].set_title("residual amplitude spectra (Hann window)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _plot_parameters(
    path: Path,
    result: IdentificationResult,
    others: Mapping[str, np.ndarray],
    published_losses: np.ndarray,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [result.base.names[i] for i in result.base.independent]
    values = np.vstack([result.beta] + list(others.values()))
    scale = np.max(np.abs(values), axis=0)
    scale[scale == 0] = 1.0
    x = np.arange(len(names))
    width = 0.27
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(13, 10))
    ax.bar(
        x - width,
        result.beta / scale,
        width,
        yerr=2 * result.beta_std / scale,
        capsize=2,
        label="identified (+- 2 std)",
    )
    for k, (label, beta) in enumerate(others.items()):
        ax.bar(x + k * width, beta / scale, width, label=label)
    ax.set_xticks(x, [f"base[{n}]" for n in names], rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("value / max |value| of the three")
    ax.axhline(0, color="k", lw=0.5)
    ax.legend(fontsize=8)
    ax.set_title("base parameters")
    loss_names = [f"{t}_{j}" for t in ("Fv", "Fc", "Ke") for j in JOINT_NAMES]
    lscale = np.maximum(np.abs(result.losses), np.abs(published_losses))
    lscale[lscale == 0] = 1.0
    x2 = np.arange(9)
    ax2.bar(
        x2 - 0.2,
        result.losses / lscale,
        0.4,
        yerr=2 * result.losses_std / lscale,
        capsize=2,
        label="identified (+- 2 std)",
    )
    ax2.bar(x2 + 0.2, published_losses / lscale, 0.4, label="published (mechanism.yaml)")
    ax2.set_xticks(x2, loss_names)
    ax2.set_ylabel("value / max |value|")
    ax2.legend(fontsize=8)
    ax2.set_title("joint losses")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def write_report(
    result: IdentificationResult,
    data: Sequence[SessionSamples],
    validation: Mapping[str, SessionSamples],
    out: Path,
) -> Path:
    """Write the plots and ``report.json`` (module docstring) into ``out``; returns ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    predicted = [predict(result, d) for d in data]
    _plot_torques(
        out / "torques.png", data, predicted, "identification data: measured vs identified model"
    )
    sets = {f"fit: {d.source}": (d, p) for d, p in zip(data, predicted)}
    figures = {}
    for k, (name, d) in enumerate(validation.items()):
        p = predict(result, d)
        _plot_torques(out / f"validation_{k}.png", [d], [p], f"validation: {name}")
        sets[f"validation: {name}"] = (d, p)
        figures[name] = validate(result, d).as_mapping()
    _plot_spectra(out / "residual_spectrum.png", sets)
    regressor = ClosedChainRegressor(ConsoleModel.load(result.settings.prior))
    others = {}
    for name in ("cad", "identified"):
        model = ConsoleModel.load(name)
        others[f"{name} set"] = result.base.from_standard(
            regressor.standard_parameters(model.params)
        )
    losses = regressor.model.mechanism.losses
    published = np.concatenate([losses.viscous, losses.coulomb, losses.elasticity])
    _plot_parameters(out / "parameters.png", result, others, published)
    report = {
        "sources": list(result.sources),
        "fit": result.fit.as_mapping(),
        "validation": figures,
        "condition_number": result.condition_number,
        "base_parameters": {
            f"base[{result.base.names[i]}]": {
                "identified": float(result.beta[k]),
                "std": float(result.beta_std[k]),
                **{label: float(beta[k]) for label, beta in others.items()},
            }
            for k, i in enumerate(result.base.independent)
        },
        "joint_losses": {
            name: {"identified": float(v), "std": float(s), "published": float(p)}
            for name, v, s, p in zip(
                [f"{t}_{j}" for t in ("viscous", "coulomb", "elasticity") for j in JOINT_NAMES],
                result.losses,
                result.losses_std,
                published,
            )
        },
        "consistency": result.consistency.method,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    return out
