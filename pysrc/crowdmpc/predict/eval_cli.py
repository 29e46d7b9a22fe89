"""``crowdmpc eval-prediction``: open-loop ETH/UCY metrics of SI and CV (the SI paper's protocol).

Per window, each predictor draws ``--samples`` (20) joint samples for ADE/FDE and, separately,
``--amd-samples`` (1000) for AMD/AMV/KDE-NLL, as SI's ``test_ade_fde.py`` / ``test_amd_amv_kde.py``
do. ADE/FDE are averaged over pedestrians; AMD, AMV and KDE-NLL over windows (each window's value
is itself a mean over its 12 steps × M pedestrians). Seeds are derived from ``--seed`` and the
window index, so a run is reproducible and ``--max-windows`` runs are prefixes of the full run.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from crowdmpc import paths
from crowdmpc.metrics import amd_amv_detail, displacement_errors, kde_nll
from crowdmpc.predict import STEP_S, Predictor, available_predictors, load_predictor

log = logging.getLogger(__name__)

SI_MODEL_FILE = "si_eth.onnx"


@dataclass(frozen=True)
class EvalSettings:
    """What one evaluation run does (recorded in the JSON)."""

    dataset: str = "eth"
    split: str = "test"
    data_dir: str | None = None
    samples: int = 20
    amd_samples: int = 1000
    max_windows: int | None = None
    seed: int = 0


def window_seed(seed: int, window: int, purpose: int) -> int:
    """Independent, reproducible seed per (run seed, window, purpose)."""
    return int(np.random.SeedSequence([seed, window, purpose]).generate_state(1)[0])


STANDING_STEP_M = 0.01
"""A pedestrian whose last observed step is shorter than this (2.5 cm/s) counts as standing."""

SPEED_BAND_EDGES_MPS = (0.025, 0.25, 1.5, 2.25, 3.0)
"""Edges of the speed bands of the AMD breakdown, max observed speed in m/s: the paper zones'
edges (0.01, 0.1 and 1.2 m per 0.4 s step) with the walkers' zone split at 1.5 and 2.25 m/s."""


def window_metrics(fut: np.ndarray, many: np.ndarray, standing: np.ndarray, seed: int) -> dict[str, Any]:
    """AMD, AMV, KDE-NLL (and diagnostics) of one window: ``fut (M, 12, 2)``, ``many (K, M, 12, 2)``.

    Per prediction step also the mean distance (``amd_per_step``, whose mean is ``amd``) and the
    mean largest mixture eigenvalue (``spread_per_step``, m²): AMD averages the steps evenly,
    while AMV is dominated by the widest (last) steps, so the two show where a gap comes from.
    """
    gt_tm = np.transpose(fut, (1, 0, 2))  # (12, M, 2), SI's layout
    samples_tmk = np.transpose(many, (2, 1, 0, 3))  # (12, M, K, 2)
    detail = amd_amv_detail(gt_tm, samples_tmk, seed=seed)
    moving = ~standing
    return {
        "amd": detail.amd,
        "amv": detail.amv,
        "amd_si_code": detail.amd_reference,
        "kde_nll": kde_nll(gt_tm, samples_tmk),
        "amd_moving": float(detail.distances[:, moving].mean()) if moving.any() else float("nan"),
        "amd_gaussian": float(detail.gaussian_distances.mean()),
        "amd_per_step": detail.distances.mean(axis=1),
        "spread_per_step": np.linalg.eigvalsh(detail.mixture_cov)[..., -1].mean(axis=1),
        "agent_distance": detail.distances.mean(axis=0),
        "agent_gaussian": detail.gaussian_distances.mean(axis=0),
    }


def last_step_length(obs: np.ndarray) -> np.ndarray:
    """``(M,)`` length [m] of each pedestrian's last observed step; below
    :data:`STANDING_STEP_M` the pedestrian counts as standing."""
    return np.linalg.norm(obs[:, -1] - obs[:, -2], axis=-1)


def max_observed_speed(obs: np.ndarray) -> np.ndarray:
    """``(M,)`` largest observed speed [m/s] of each pedestrian: the paper zones' speed."""
    return np.linalg.norm(np.diff(obs, axis=1), axis=-1).max(axis=1) / STEP_S


def along_track(obs: np.ndarray, fut: np.ndarray, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether a miss is a bias or a spread: per pedestrian, at the last predicted step,
    ``overshoot (M,)`` [m], the sample mean's displacement minus the truth's, both projected on
    the direction in which the truth moved (positive: the prediction ran ahead), and
    ``speed_ratio (M,)``, the truth's net speed over the horizon divided by the last observed
    speed (1: kept its speed, < 1: slowed down; NaN for a pedestrian standing at the end of its
    observation). ``obs (M, T, 2)``, ``fut (M, P, 2)``, ``samples (K, M, P, 2)``."""
    last = obs[:, -1]
    truth = fut[:, -1] - last
    travelled = np.linalg.norm(truth, axis=-1)
    direction = truth / np.maximum(travelled, 1e-9)[:, None]
    ahead = np.einsum("mi,mi->m", samples[:, :, -1].mean(axis=0) - last, direction)
    last_step = last_step_length(obs)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(last_step >= STANDING_STEP_M, (travelled / fut.shape[1]) / last_step, np.nan)
    return ahead - travelled, ratio


def amd_by_speed(distance: np.ndarray, gaussian: np.ndarray, speed: np.ndarray,
                 overshoot: np.ndarray | None = None, speed_ratio: np.ndarray | None = None) -> dict[str, Any]:
    """Where the agents' Mahalanobis distances come from: per speed band (see
    :data:`SPEED_BAND_EDGES_MPS`) the agent count, the mean distance with and without the
    mixture and the band's share of the distance sum; and the share of the 10 % most distant
    agents. Means over agents, not the per-window mean that AMD is. With :func:`along_track`'s
    ``overshoot`` and ``speed_ratio`` per agent, each band also gets their means."""
    band = np.digitize(speed, SPEED_BAND_EDGES_MPS)
    edges = (0.0, *SPEED_BAND_EDGES_MPS, math.inf)
    finite = np.isfinite(distance)
    total = float(distance[finite].sum())
    rows = []
    for b in range(len(edges) - 1):
        sel = (band == b) & finite
        rows.append({
            "band_mps": [edges[b], edges[b + 1] if math.isfinite(edges[b + 1]) else None],  # None: open
            "agents": int(sel.sum()),
            "amd": float(distance[sel].mean()) if sel.any() else float("nan"),
            "amd_gaussian": float(gaussian[sel].mean()) if sel.any() else float("nan"),
            "share": float(distance[sel].sum() / total) if total > 0 else float("nan"),
        })
        for key, values in (("overshoot_m", overshoot), ("speed_ratio", speed_ratio)):
            if values is not None:
                v = values[sel][np.isfinite(values[sel])]
                rows[-1][key] = float(v.mean()) if v.size else float("nan")
    ranked = np.sort(distance[finite])[::-1]
    top = max(1, int(math.ceil(0.1 * ranked.size))) if ranked.size else 0
    return {"bands": rows, "top10_share": float(ranked[:top].sum() / total) if total > 0 else float("nan")}


def _window_job(job: tuple[np.ndarray, np.ndarray, np.ndarray, int]) -> dict[str, Any]:
    return window_metrics(*job)


def evaluate(
    predictor: Predictor,
    windows: Any,
    settings: EvalSettings,
    progress: Any = None,
    task: Any = None,
    jobs: int = 1,
) -> dict[str, Any]:
    """All metrics of ``predictor`` over the first ``max_windows`` windows of ``windows``.

    ``jobs > 1`` fits the per-window mixtures in that many processes; the numbers do not change
    (every window has its own seeds).
    """
    n_windows = windows.num_windows if settings.max_windows is None else min(settings.max_windows, windows.num_windows)
    per_agent: dict[str, list[np.ndarray]] = {"ade": [], "fde": [], "mean_ade": [], "mean_fde": []}
    jobs_in: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []
    speeds: list[np.ndarray] = []
    overshoots: list[np.ndarray] = []
    ratios: list[np.ndarray] = []
    agents = standing_agents = 0
    t0 = time.perf_counter()
    t_predict = 0.0
    for s in range(n_windows):
        obs, fut = windows.window(s)
        tp = time.perf_counter()
        few = predictor.predict(obs, num_samples=settings.samples, seed=window_seed(settings.seed, s, 0))
        many = predictor.predict(obs, num_samples=settings.amd_samples, seed=window_seed(settings.seed, s, 1))
        t_predict += time.perf_counter() - tp
        de = displacement_errors(fut, few)
        per_agent["ade"].append(de.min_ade)
        per_agent["fde"].append(de.min_fde)
        per_agent["mean_ade"].append(de.mean_ade)
        per_agent["mean_fde"].append(de.mean_fde)
        standing = last_step_length(obs) < STANDING_STEP_M
        jobs_in.append((fut, many, standing, settings.seed))
        speeds.append(max_observed_speed(obs))
        overshoot, ratio = along_track(obs, fut, many)
        overshoots.append(overshoot)
        ratios.append(ratio)
        agents += obs.shape[0]
        standing_agents += int(standing.sum())
    per_window: list[dict[str, Any]] = []
    if jobs > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: the parent may hold ONNX Runtime / torch thread pools.
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            for row in pool.map(_window_job, jobs_in, chunksize=1):
                per_window.append(row)
                if progress is not None:
                    progress.advance(task)
    else:
        for job in jobs_in:
            per_window.append(_window_job(job))
            if progress is not None:
                progress.advance(task)
    result: dict[str, Any] = {key: float(np.mean(np.concatenate(v))) for key, v in per_agent.items()}
    for key in ("amd", "amv", "amd_si_code", "kde_nll", "amd_moving", "amd_gaussian"):
        values = np.array([row[key] for row in per_window])
        result[key] = float(np.nanmean(values)) if np.any(np.isfinite(values)) else float("nan")
    for key in ("amd_per_step", "spread_per_step"):
        result[key] = np.mean([row[key] for row in per_window], axis=0).tolist()
    result["amd_by_speed"] = amd_by_speed(
        np.concatenate([row["agent_distance"] for row in per_window]),
        np.concatenate([row["agent_gaussian"] for row in per_window]),
        np.concatenate(speeds),
        np.concatenate(overshoots),
        np.concatenate(ratios),
    )
    result.update(
        windows=n_windows,
        agents=agents,
        standing_agents=standing_agents,
        kde_undefined_windows=int(sum(not math.isfinite(row["kde_nll"]) for row in per_window)),
        predict_s=t_predict,
        total_s=time.perf_counter() - t0,
    )
    return result


def build_predictor(name: str, args: argparse.Namespace) -> Predictor:
    """The named predictor; ``si`` needs the exported ONNX model (clear error if it is missing)."""
    if name == "cv":
        return load_predictor("cv", angle_sigma=args.cv_angle_sigma, speed_sigma=args.cv_speed_sigma)
    if name in ("si", "si-torchscript"):
        model = Path(args.si_model) if args.si_model else paths.models_dir() / SI_MODEL_FILE
        if name == "si-torchscript" and not args.si_model:
            model = model.with_suffix(".pt")
        if not model.is_file():
            raise FileNotFoundError(
                f"SI model {model} not found: train and export it (`crowdmpc train`, `crowdmpc export`), "
                f"pass --si-model PATH, or evaluate only --predictors cv"
            )
        return load_predictor(name, model_path=model)
    return load_predictor(name)


def _fmt(value: float) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.3f}"


COLUMNS = [
    ("ADE", "ade"), ("FDE", "fde"), ("mean ADE", "mean_ade"), ("mean FDE", "mean_fde"),
    ("AMD", "amd"), ("AMV", "amv"), ("KDE-NLL", "kde_nll"), ("AMD (SI code)", "amd_si_code"),
    ("AMD (moving)", "amd_moving"), ("AMD (1 Gaussian)", "amd_gaussian"),
]


def to_markdown(report: dict[str, Any]) -> str:
    """The result table and the settings behind it."""
    st = report["settings"]
    n_steps = max(len(r["amd_per_step"]) for r in report["results"].values())
    lines = [
        f"# Open-loop prediction metrics: {st['dataset']} / {st['split']}",
        "",
        f"ADE/FDE best-of-{st['samples']} per pedestrian (and mean over the {st['samples']} samples); "
        f"AMD/AMV/KDE-NLL from {st['amd_samples']} samples, averaged over windows. Metres (AMV: m²).",
        "",
        "| predictor | " + " | ".join(c for c, _ in COLUMNS) + " | windows | agents | time [s] |",
        "|---" * (len(COLUMNS) + 4) + "|",
    ]
    for name, r in report["results"].items():
        cells = [_fmt(r[k]) for _, k in COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {r['windows']} | {r['agents']} | {r['total_s']:.1f} |")
    lines += [
        "",
        f"seed {st['seed']}, max windows {st['max_windows']}, data {st['data_dir'] or 'shipped ETH split'}, "
        f"commit {report['git']['commit']}{' (dirty)' if report['git']['dirty'] else ''}.",
        "AMD (SI code) counts steps whose linear-space integrals underflow as 0, as SI's script does; "
        f"AMD (moving) leaves out pedestrians standing at the end of their observation (last step < {STANDING_STEP_M} m; "
        + ", ".join(f"{n}: {r['standing_agents']}" for n, r in report["results"].items())
        + " agents); AMD (1 Gaussian) is the plain Mahalanobis distance under the samples' mean and "
        "covariance, without the mixture; see docs/prediction.md.",
        "",
        "Per prediction step: mean Mahalanobis distance (AMD is their mean) and, in brackets, the mean",
        "largest mixture eigenvalue [m²] (AMV is the largest eigenvalue of the mean covariance, so the",
        "last, widest steps dominate it).",
        "",
        "| predictor | " + " | ".join(f"{STEP_S * (t + 1):.1f} s" for t in range(n_steps)) + " |",
        "|---" * (1 + n_steps) + "|",
    ]
    for name, r in report["results"].items():
        cells = [f"{a:.2f} ({v:.2f})" for a, v in zip(r["amd_per_step"], r["spread_per_step"])]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "By max observed speed (the paper zones' speed, m/s): agents, their mean Mahalanobis distance",
        "with and without the mixture, and the band's share of the distance sum (means over agents,",
        "not per window as AMD). Last column: the share of the 10 % most distant agents.",
        "",
        *_band_table(report, lambda b: f"{b['agents']}: {_fmt(b['amd'])} / {_fmt(b['amd_gaussian'])} ({100 * b['share']:.0f} %)",
                     ("top 10 %", lambda r: f"{100 * r['amd_by_speed']['top10_share']:.0f} %")),
        "",
        f"Along the truth's direction at {STEP_S * n_steps:.1f} s, per speed band: the truth's net speed over the",
        "horizon / its last observed speed (1: kept its speed), and how far the sample mean ran ahead of",
        "the truth [m] (negative: behind). A large distance with a large overshoot is a bias, not a spread.",
        "",
        *_band_table(report, lambda b: f"{_fmt(b['speed_ratio'])} / {b['overshoot_m']:+.2f} m"),
        "",
    ]
    return "\n".join(lines)


def _band_table(report: dict[str, Any], cell: Callable[[dict[str, Any]], str],
                last: tuple[str, Callable[[dict[str, Any]], str]] | None = None) -> list[str]:
    """A table with one row per predictor and one column per speed band: ``cell`` of the band
    (``0`` for a band without agents), then optionally a last column (header, value of the
    predictor's result)."""
    bands = _bands(report)
    lines = [
        "| predictor | " + " | ".join(_band_label(b["band_mps"]) for b in bands) + (f" | {last[0]}" if last else "") + " |",
        "|---" * (1 + len(bands) + (last is not None)) + "|",
    ]
    for name, r in report["results"].items():
        cells = [cell(b) if b["agents"] else "0" for b in r["amd_by_speed"]["bands"]]
        if last is not None:
            cells.append(last[1](r))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def _bands(report: dict[str, Any]) -> list[dict[str, Any]]:
    return next(iter(report["results"].values()))["amd_by_speed"]["bands"]


def _band_label(band: list[float | None]) -> str:
    lo, hi = band
    return f"≥ {lo:g}" if hi is None else f"{lo:g}–{hi:g}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """CLI options of ``eval-prediction``."""
    parser.add_argument("--dataset", default="eth", help="ETH/UCY test set (default eth)")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"))
    parser.add_argument("--data-dir", default=None, help="Social-GAN data root (default: shipped ETH split)")
    parser.add_argument("--samples", type=int, default=20, help="samples for best-of-K ADE/FDE")
    parser.add_argument("--amd-samples", type=int, default=1000, help="samples for AMD/AMV/KDE-NLL")
    parser.add_argument("--predictors", default="si,cv", help=f"comma list from {available_predictors()}")
    parser.add_argument("--max-windows", type=int, default=None, help="evaluate only the first N windows")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/eval-prediction", help="folder for JSON and Markdown")
    parser.add_argument("--jobs", type=int, default=1, help="processes for the mixture fits (same numbers)")
    parser.add_argument("--si-model", default=None, help="SI model file (default models/si_eth.onnx)")
    parser.add_argument("--cv-angle-sigma", type=float, default=None, help="CV heading noise [rad]")
    parser.add_argument("--cv-speed-sigma", type=float, default=None, help="CV log speed noise")


def _check_args(args: argparse.Namespace) -> list[str]:
    names = [n.strip() for n in args.predictors.split(",") if n.strip()]
    if not names:
        raise ValueError("--predictors must name at least one predictor")
    unknown = [n for n in names if n not in available_predictors()]
    if unknown:
        raise ValueError(f"--predictors: unknown {unknown}; choose from {available_predictors()}")
    if args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}")
    if args.amd_samples < 2:
        raise ValueError(f"--amd-samples must be >= 2 (a distribution), got {args.amd_samples}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    if args.max_windows is not None and args.max_windows < 1:
        raise ValueError(f"--max-windows must be >= 1, got {args.max_windows}")
    return names


def run(args: argparse.Namespace) -> int:
    """Evaluate, print the table, write ``prediction_<dataset>_<split>.{json,md}`` under ``--out``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from crowdmpc.bench.predict import git_info, machine_info
    from crowdmpc.datasets import load_windows

    if args.cv_angle_sigma is None or args.cv_speed_sigma is None:
        from crowdmpc.predict.cv import DEFAULT_ANGLE_SIGMA_RAD, DEFAULT_SPEED_SIGMA

        args.cv_angle_sigma = DEFAULT_ANGLE_SIGMA_RAD if args.cv_angle_sigma is None else args.cv_angle_sigma
        args.cv_speed_sigma = DEFAULT_SPEED_SIGMA if args.cv_speed_sigma is None else args.cv_speed_sigma
    try:
        names = _check_args(args)
        predictors = {name: build_predictor(name, args) for name in names}  # fail before any work
    except (ValueError, FileNotFoundError) as exc:
        log.error("%s", exc)
        return 2
    settings = EvalSettings(
        dataset=args.dataset, split=args.split, data_dir=args.data_dir, samples=args.samples,
        amd_samples=args.amd_samples, max_windows=args.max_windows, seed=args.seed,
    )
    try:
        windows = load_windows(args.dataset, args.split, data_dir=args.data_dir)
    except (ValueError, OSError) as exc:
        log.error("--dataset/--split/--data-dir: %s", exc)
        return 2
    n = windows.num_windows if args.max_windows is None else min(args.max_windows, windows.num_windows)
    results: dict[str, dict[str, Any]] = {}
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, transient=True) as progress:
        for name, predictor in predictors.items():
            task = progress.add_task(f"{name}: {args.dataset}/{args.split}", total=n)
            results[name] = evaluate(predictor, windows, settings, progress, task, jobs=args.jobs)
            log.info("%s done in %.1f s", name, results[name]["total_s"])
    report = {
        "settings": asdict(settings),
        "cv_options": {"angle_sigma": args.cv_angle_sigma, "speed_sigma": args.cv_speed_sigma},
        "results": results,
        "git": git_info(),
        "machine": machine_info(),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"prediction_{args.dataset}_{args.split}"
    (out / f"{stem}.json").write_text(json.dumps(report, indent=2, allow_nan=True) + "\n")
    (out / f"{stem}.md").write_text(to_markdown(report))
    table = Table(title=f"{args.dataset}/{args.split}: {n} windows, ADE/FDE best-of-{args.samples}, AMD/AMV/KDE from {args.amd_samples}")
    table.add_column("predictor")
    for title, _ in COLUMNS:
        table.add_column(title, justify="right")
    table.add_column("agents", justify="right")
    for name, r in results.items():
        table.add_row(name, *[_fmt(r[k]) for _, k in COLUMNS], str(r["agents"]))
    Console(width=None if sys.stdout.isatty() else 160).print(table)
    log.info("wrote %s/%s.{json,md}", out, stem)
    return 0
