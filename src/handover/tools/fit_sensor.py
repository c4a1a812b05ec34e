"""``handover sim fit-sensor``: fit the body-tracker model to real recordings, compare, write.

Reads recordings (``.json``: the offline_processor JSON and the tools built on it; ``.csv``:
SDK joint exports, see :mod:`handover.perception.k4abt_csv`), measures them and fits the
tracker model (:mod:`handover.sim.sensor_fit`), then writes a sensor model file
(``[noise]``, ``[noise.hands]``, ``[tracker]``, ``[provenance]``) that a scenario names with
``sensor_model = ...``, the measured distributions (``--stats``: quantile tables, what the
tests compare the simulation with), and a figure of real against simulated distributions with
their Kolmogorov-Smirnov distances (``--figure``).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from handover.msgs import BodyFrame
from handover.perception.k4abt_csv import parse_k4abt_csv
from handover.perception.k4abt_json import K4abtRecording, parse_k4abt_json
from handover.sim.scenario import Scenario, load_scenario, with_sensor_model
from handover.sim.sensor_fit import (
    CLASSES,
    ClassNoiseFit,
    PairStatistics,
    RealTrack,
    TrackStatistics,
    build_real_track,
    fit_tracker_noise,
    ks_distance,
    measure_pair,
    measure_track,
    quantile_table,
)

__all__ = [
    "Comparison",
    "compare_with_simulation",
    "distributions",
    "load_recording_track",
    "real_statistics",
    "simulated_tracks",
    "write_sensor_model",
]


def load_recording_track(path: Path, *, time_known: bool | None = None) -> RealTrack:
    """One recording as a :class:`RealTrack` of its most frequently tracked body."""
    text = path.read_text()
    synthetic = False
    rec: K4abtRecording
    if path.suffix.lower() == ".csv":
        rec, report = parse_k4abt_csv(text)
        synthetic = report.time_synthetic
    else:
        rec = parse_k4abt_json(text)
    ids = Counter(b.body_id for f in rec.frames for b in f.bodies)
    if not ids:
        raise ValueError(f"{path}: no tracked body in any frame")
    body_id = ids.most_common(1)[0][0]
    bodies: list[tuple[Any, Any] | None] = []
    for f in rec.frames:
        b = f.body(body_id)
        bodies.append(None if b is None else (b.positions_in_camera_m, b.confidence))
    return build_real_track(
        path.name,
        [f.time_ns for f in rec.frames],
        bodies,
        confidence_known=rec.confidence_known,
        time_known=(not synthetic) if time_known is None else time_known,
    )


def real_statistics(
    files: Sequence[Path],
    pairs: Sequence[tuple[Path, Path]],
    *,
    frame_synchronous: bool = False,
) -> tuple[list[TrackStatistics], list[PairStatistics]]:
    tracks = [measure_track(load_recording_track(f)) for f in files]
    pair_stats = []
    for a, b in pairs:
        tk = False if frame_synchronous else None
        ta = load_recording_track(a, time_known=tk)
        tb = load_recording_track(b, time_known=tk)
        pair_stats.append(measure_pair(f"{a.name} + {b.name}", ta, tb))
    return tracks, pair_stats


def distributions(
    tracks: Sequence[TrackStatistics], pairs: Sequence[PairStatistics]
) -> dict[str, np.ndarray]:
    """The distributions the comparison uses, pooled (30 Hz-class recordings for jerk)."""
    fast = [s for s in tracks if s.time_known and s.period_s <= 0.05]
    out: dict[str, np.ndarray] = {}
    for cname in CLASSES:
        jerk = [s.classes[cname].jerk_m_s3 for s in fast]
        steps = [s.classes[cname].steps_m for s in fast]
        if jerk:
            out[f"jerk_{cname}_m_s3"] = np.concatenate(jerk)
        if steps:
            out[f"step_{cname}_m"] = np.concatenate(steps)
        dis = [p.distances_m[cname] for p in pairs if p.distances_m[cname].size]
        if dis:
            out[f"disagreement_{cname}_m"] = np.concatenate(dis)
    return out


def _prior_tables(name: str) -> dict[str, Any]:
    text = resources.files("handover.scenarios").joinpath("sensors", f"{name}.toml").read_text()
    return tomllib.loads(text)


def _fmt(v: float) -> str:
    if math.isinf(v):
        return "inf"
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e6 else f"{v:.6g}"


def write_sensor_model(
    path: Path,
    fits: dict[str, ClassNoiseFit],
    tracks: Sequence[TrackStatistics],
    pairs: Sequence[PairStatistics],
    sources: Sequence[str],
    *,
    prior: str = "prior",
    notes: Sequence[str] = (),
) -> str:
    """The sensor model file: fitted values, the prior's where the data are silent, and the
    provenance of each. Returns the text written."""
    base = _prior_tables(prior)
    noise, tracker = dict(base["noise"]), dict(base["tracker"])
    torso, hands = fits["torso"], fits["hands"]

    def cls(f: ClassNoiseFit, prior_noise: dict[str, Any]) -> dict[str, tuple[float, str]]:
        out = {
            "white_sigma_m": (f.white_sigma_m, f"fitted: Δ³x of {f.samples} clean windows"),
            "white_dof": (f.white_dof, "fitted: p99/p50 of ‖Δ³x‖ against Student-t noise"),
        }
        if f.correlated_sigma_m is not None:
            out["correlated_sigma_m"] = (f.correlated_sigma_m, "fitted: pair scatter − jitter")
        else:
            out["correlated_sigma_m"] = (float(prior_noise["correlated_sigma_m"]), "prior: no pair")
        out["correlation_order"] = (
            3.0,
            "the recordings' Δ³x shows no Ornstein-Uhlenbeck increments: a smooth wander",
        )
        if f.correlation_time_s is not None:
            out["correlation_time_s"] = (f.correlation_time_s, "fitted: pair autocorrelation")
        else:
            out["correlation_time_s"] = (
                float(prior_noise["correlation_time_s"]),
                "prior: no pair with real timestamps",
            )
        if f.joint_correlation is not None:
            out["joint_correlation"] = (
                f.joint_correlation,
                "fitted: pair scatter correlated between the joints of a frame's group (the body; "
                "each hand), jitter removed",
            )
        else:
            out["joint_correlation"] = (
                float(prior_noise.get("joint_correlation", 0.0)),
                "prior: not identified",
            )
        if f.bias_sigma_m is not None:
            out["bias_sigma_m"] = (f.bias_sigma_m, "fitted: per-joint mean offset of pairs")
        return out

    lines = [
        "# Body-tracker model fitted to real Azure Kinect recordings by `handover sim fit-sensor`.",
        "# Each value says where it comes from: fitted (and from what), or the prior model's",
        f"# (scenarios/sensors/{prior}.toml) where the recordings cannot identify it.",
        "",
        "[provenance]",
        f"prior = {json.dumps(prior)}",
        "recordings = [",
        *[f"    {json.dumps(s)}," for s in sources],
        "]",
        "notes = [",
        *[f"    {json.dumps(n)}," for n in notes],
        "]",
        "",
        "[noise]",
    ]
    for k, (v, why) in cls(torso, noise).items():
        lines.append(f"{k} = {_fmt(v)}  # {why}")
    if torso.bias_sigma_m is not None:
        lines.append(
            "systematic_const_m = 0.0  # replaced by the fitted per-joint bias (bias_sigma_m)"
        )
    else:
        lines.append(
            f"systematic_const_m = {_fmt(float(noise['systematic_const_m']))}  # prior: spec sheet"
        )
    lines.append(
        f"systematic_fraction = {_fmt(float(noise['systematic_fraction']))}  "
        "# prior: spec sheet (0.1 % of distance; a pair at one distance cannot identify it)"
    )
    lines += ["", "[noise.hands]"]
    for k, (v, why) in cls(hands, noise).items():
        lines.append(f"{k} = {_fmt(v)}  # {why}")
    lines += ["", "[tracker]"]
    for k, v in tracker.items():
        lines.append(f"{k} = {_fmt(float(v)) if not isinstance(v, int) else v}  # prior")
    if hands.low_fraction is not None and hands.low_run_mean_frames is not None:
        period = float(np.median([s.period_s for s in tracks if s.confidence_known]))
        lines.append(
            f"spurious_low_fraction = {_fmt(hands.low_fraction)}  # fitted: share of hand "
            "joint-frames the SDK marked LOW (includes what occluded them there)"
        )
        lines.append(
            f"spurious_low_mean_s = {_fmt(max(hands.low_run_mean_frames * period, 1e-3))}  "
            "# fitted: mean LOW spell"
        )
    lines += ["", "[statistics]  # what was measured (medians and p99 in SI units)"]
    for s in tracks:
        for cname, c in s.classes.items():
            if c.jerk_m_s3.size:
                q = np.quantile(c.jerk_m_s3, [0.5, 0.99])
                lines.append(f'"{s.name} {cname} jerk_p50_p99_m_s3" = [{q[0]:.0f}, {q[1]:.0f}]')
    for p in pairs:
        for cname, d in p.distances_m.items():
            if d.size:
                lines.append(f'"{p.name} {cname} disagreement_p50_m" = {float(np.median(d)):.4f}')
    text = "\n".join(lines) + "\n"
    tomllib.loads(text)  # what we write must read back
    path.write_text(text)
    return text


# --------------------------------------------------------------------------------------------
# The simulation, measured the same way
# --------------------------------------------------------------------------------------------


def _track_from_frames(name: str, frames: Sequence[BodyFrame]) -> RealTrack:
    bodies = []
    times = []
    for f in frames:
        times.append(f.sensor_time_ns)
        b = f.body
        bodies.append(
            None
            if b is None
            else (np.asarray(b.position_in_camera_m, dtype=np.float64), np.asarray(b.confidence))
        )
    return build_real_track(name, times, bodies, confidence_known=True, time_known=True)


def simulated_tracks(sc: Scenario, seed: int, seconds: float) -> dict[str, RealTrack]:
    from handover.sim.sessions import simulate_tracking_session

    frames = simulate_tracking_session(sc, seed, seconds)
    return {sid: _track_from_frames(f"sim {sid}", fr) for sid, fr in frames.items()}


@dataclass(frozen=True, slots=True)
class Comparison:
    """KS distances real ↔ simulated per distribution, and the samples for a figure."""

    ks: dict[str, float]
    real: dict[str, np.ndarray]
    simulated: dict[str, np.ndarray]


def compare_with_simulation(
    real: dict[str, np.ndarray] | dict[str, list[float]],
    sc: Scenario,
    *,
    seed: int = 0,
    seconds: float = 60.0,
    real_is_quantiles: bool = False,
) -> Comparison:
    """Simulate a tracking session with ``sc``'s sensor model, measure it like the real
    recordings, and compute the KS distance of each distribution."""
    tracks = simulated_tracks(sc, seed, seconds)
    stats = [measure_track(t) for t in tracks.values()]
    ids = list(tracks)
    pairs = []
    if len(ids) >= 2:
        a, b = tracks[ids[0]], tracks[ids[1]]
        # the simulated hosts' clocks: pair on sensor time (both sensors on one time base)
        pairs.append(measure_pair("sim pair", a, b))
    sim = distributions(stats, pairs)
    ks = {}
    for k, ref in real.items():
        if k in sim and len(ref):
            ks[k] = ks_distance(sim[k], np.asarray(ref), reference_is_quantiles=real_is_quantiles)
    return Comparison(ks, {k: np.asarray(v) for k, v in real.items()}, sim)


def write_statistics(path: Path, dists: dict[str, np.ndarray], sources: Sequence[str]) -> None:
    """The real distributions as quantile tables (derived data: no recording in it)."""
    doc = {
        "sources": list(sources),
        "quantile_levels": "numpy.linspace(0.005, 0.995, 199)",
        "n": {k: int(v.size) for k, v in dists.items()},
        "quantiles": {k: quantile_table(v) for k, v in dists.items()},
    }
    path.write_text(json.dumps(doc, indent=1) + "\n")


def plot_comparison(cmp: Comparison, path: Path, real_is_quantiles: bool) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from handover.sim.sensor_fit import QUANTILE_LEVELS

    keys = [k for k in cmp.real if k in cmp.simulated]
    cols = 3
    rows = max(1, math.ceil(len(keys) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, k in zip(axes.flat, keys, strict=False):
        sim = np.sort(cmp.simulated[k])
        ax.plot(sim, np.arange(1, sim.size + 1) / sim.size, label="simulated")
        if real_is_quantiles:
            ax.plot(cmp.real[k], QUANTILE_LEVELS, label="real")
        else:
            r = np.sort(cmp.real[k])
            ax.plot(r, np.arange(1, r.size + 1) / r.size, label="real")
        scale = "log" if "jerk" in k else "linear"
        ax.set_xscale(scale)
        ax.set_title(f"{k}\nKS = {cmp.ks.get(k, math.nan):.2f}", fontsize=9)
        ax.set_ylabel("CDF")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(keys) :]:
        ax.axis("off")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fit_sensor_command(
    files: Sequence[Path],
    pairs: Sequence[tuple[Path, Path]],
    output: Path,
    *,
    frame_synchronous: bool,
    stats_out: Path | None,
    figure: Path | None,
    scenario: str,
    seconds: float,
    notes: Sequence[str] = (),
) -> list[str]:
    """What ``handover sim fit-sensor`` does; returns the lines it reports."""
    for path in [*files, *[p for pr in pairs for p in pr]]:
        if not path.is_file():
            raise ValueError(f"no such recording {path}")
    tracks, pair_stats = real_statistics(files, pairs, frame_synchronous=frame_synchronous)
    fits = fit_tracker_noise(tracks, pair_stats)
    sources = [f.name for f in files] + [f"{a.name} + {b.name} (pair)" for a, b in pairs]
    write_sensor_model(output, fits, tracks, pair_stats, sources, notes=notes)
    report = [f"wrote {output}"]
    for cname, f in fits.items():
        report.append(
            f"  {cname}: white σ {f.white_sigma_m * 1000:.2f} mm (t dof {_fmt(f.white_dof)}), "
            f"correlated σ "
            + (
                f"{f.correlated_sigma_m * 1000:.1f} mm"
                if f.correlated_sigma_m is not None
                else "prior"
            )
            + (
                f" (joint correlation {f.joint_correlation:.2f})"
                if f.joint_correlation is not None
                else ""
            )
            + ", bias σ "
            + (f"{f.bias_sigma_m * 1000:.1f} mm" if f.bias_sigma_m is not None else "prior")
            + (f", LOW {f.low_fraction:.1%}" if f.low_fraction is not None else "")
            + (f"; not identified: {', '.join(f.not_identified)}" if f.not_identified else "")
        )
    dists = distributions(tracks, pair_stats)
    if stats_out is not None:
        write_statistics(stats_out, dists, sources)
        report.append(f"wrote {stats_out}")
    if figure is not None:
        sc = with_sensor_model(load_scenario(scenario), str(output.resolve()))
        cmp = compare_with_simulation(dists, sc, seconds=seconds)
        plot_comparison(cmp, figure, real_is_quantiles=False)
        report.append(f"wrote {figure}")
        for k, v in cmp.ks.items():
            report.append(f"  KS {k}: {v:.3f}")
    return report
