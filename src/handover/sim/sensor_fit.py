"""Fit the body-tracker model to real recordings, and measure a recording like the fit does.

What is measured (:func:`measure_track`, :func:`measure_pair`), per joint class — ``hands``
(WRIST, HAND, HANDTIP, THUMB of both sides) apart from ``torso`` (PELVIS, SPINE_NAVEL,
SPINE_CHEST, NECK):

* the frame period and how many frames were dropped (time intervals of 1.5 periods or more),
  only when the file has real timestamps;
* the third difference ``Δ³x = x₃ − 3x₂ + 3x₁ − x₀`` over four consecutive, evenly spaced
  frames (confidence ≥ MEDIUM where the file has it): white noise of scale σ gives
  ``var(Δ³x) = 20 σ²`` per axis, while slow motion and slow (correlated) noise contribute
  little to it, so its robust spread measures the per-frame jitter and its tail (how much
  heavier than a Gaussian's) the tracker's occasional snaps;
* the jerk the paper's eq. 3 sees on the HAND joints, ``‖Δ³x‖ / Δt³`` (m/s³);
* frame-to-frame steps (m): motion plus noise, so they describe the recorded activity as much
  as the sensor (reported, compared, not fitted);
* how often the SDK says LOW / NONE, how long a LOW spell lasts, and how often a LOW joint is
  an exact repeat of its previous position, where the file carries the SDK's confidence;
* for two sensors that saw the same person at the same instants (a synchronised pair): after a
  robust rigid fit on the torso, shoulders, hips and head (the four torso joints alone lie
  almost on a line), the distance between the sensors' joints, split into a per-joint constant
  offset (bias) and the scatter around it, and the scatter's correlation time when the
  timestamps are real.

What is fitted (:func:`fit_tracker_noise`): for each class the white jitter's scale and its
Student-t degrees of freedom (by matching the median and the 99th percentile of ``‖Δ³x‖`` to
simulated t noise through the same statistic), and from pairs the correlated noise and the
per-joint bias (``var = 2(σ_bias² + σ_corr² + σ_white²)`` per axis between two sensors of one
kind). What the recordings cannot identify keeps the prior and is listed as such.

Pure: arrays in, frozen values out (no files, no clock).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from handover.k4abt import NUM_JOINTS, RIGID_TORSO_JOINTS, Confidence, Joint
from handover.spatial import FloatArray

__all__ = [
    "CLASSES",
    "HAND_JOINTS_ALL",
    "TORSO_JOINTS_FIT",
    "ClassNoiseFit",
    "ClassStatistics",
    "PairStatistics",
    "RealTrack",
    "TrackStatistics",
    "build_real_track",
    "fit_tracker_noise",
    "ks_distance",
    "measure_pair",
    "measure_track",
    "quantile_table",
    "student_t_third_difference_ratio",
]


TORSO_JOINTS_FIT: tuple[int, ...] = tuple(
    int(j) for j in (Joint.PELVIS, Joint.SPINE_NAVEL, Joint.SPINE_CHEST, Joint.NECK)
)
HAND_JOINTS_ALL: tuple[int, ...] = tuple(
    int(Joint[f"{n}_{s}"]) for s in ("LEFT", "RIGHT") for n in ("WRIST", "HAND", "HANDTIP", "THUMB")
)
#: The joints eq. 3 weighs (the hand position the fusion uses).
EQ3_JOINTS: tuple[int, ...] = (int(Joint.HAND_LEFT), int(Joint.HAND_RIGHT))
#: Joints of the rigid fit between two sensors: well spread in all three axes.
_ALIGN_JOINTS: tuple[int, ...] = RIGID_TORSO_JOINTS
CLASSES: dict[str, tuple[int, ...]] = {"hands": HAND_JOINTS_ALL, "torso": TORSO_JOINTS_FIT}
#: Quantile levels of the committed distribution tables (for KS distances).
QUANTILE_LEVELS = np.linspace(0.005, 0.995, 199)
#: Δ³ windows whose spacing deviates more than this from the period are not "evenly spaced".
_EVEN_TOL = 0.25


@dataclass(frozen=True, slots=True, eq=False)
class RealTrack:
    """One sensor's recording of one person: what the statistics need, nothing else.

    ``positions_m`` (N, 32, 3) is NaN where no body was tracked; ``confidence`` (N, 32) holds
    the SDK's levels (meaningful only when ``confidence_known``); ``time_known`` is False for
    files whose timestamps were made up from a frame rate.
    """

    name: str
    times_ns: NDArray[np.int64]
    positions_m: FloatArray
    confidence: NDArray[np.uint8]
    confidence_known: bool
    time_known: bool

    def __post_init__(self) -> None:
        n = len(self.times_ns)
        if self.positions_m.shape != (n, NUM_JOINTS, 3) or self.confidence.shape != (n, NUM_JOINTS):
            raise ValueError(
                f"{self.name}: expected (N, 32, 3) positions and (N, 32) confidence for "
                f"{n} times, got {self.positions_m.shape} and {self.confidence.shape}"
            )
        if n and np.any(np.diff(self.times_ns) <= 0):
            raise ValueError(f"{self.name}: times must increase strictly")

    @property
    def tracked(self) -> NDArray[np.bool_]:
        return np.asarray(np.isfinite(self.positions_m).all(axis=(1, 2)))

    @property
    def period_s(self) -> float:
        if len(self.times_ns) < 2:
            return math.nan
        return float(np.median(np.diff(self.times_ns))) / 1e9


def build_real_track(
    name: str,
    times_ns: Sequence[int],
    bodies: Sequence[tuple[FloatArray, NDArray[np.uint8]] | None],
    *,
    confidence_known: bool,
    time_known: bool,
) -> RealTrack:
    """A :class:`RealTrack` from per-frame (positions (32, 3) m, confidence (32,)) or None."""
    n = len(times_ns)
    pos = np.full((n, NUM_JOINTS, 3), np.nan)
    conf = np.zeros((n, NUM_JOINTS), dtype=np.uint8)
    for i, b in enumerate(bodies):
        if b is not None:
            pos[i] = b[0]
            conf[i] = b[1]
    return RealTrack(
        name, np.asarray(times_ns, dtype=np.int64), pos, conf, confidence_known, time_known
    )


def quantile_table(values: FloatArray) -> list[float]:
    """The values at :data:`QUANTILE_LEVELS` (what the committed statistics keep)."""
    if values.size == 0:
        return []
    return [float(v) for v in np.quantile(values, QUANTILE_LEVELS)]


def ks_distance(
    sample: FloatArray, reference: FloatArray | Sequence[float], reference_is_quantiles: bool
) -> float:
    """Two-sample Kolmogorov-Smirnov distance ``sup |F_a − F_b|``.

    ``reference`` is either a sample, or (``reference_is_quantiles``) a table at
    :data:`QUANTILE_LEVELS` whose CDF is taken as linear between the tabulated points.
    """
    a = np.sort(np.asarray(sample, dtype=np.float64))
    if a.size == 0:
        return math.nan
    if not reference_is_quantiles:
        b = np.sort(np.asarray(reference, dtype=np.float64))
        if b.size == 0:
            return math.nan
        grid = np.concatenate([a, b])
        fa = np.searchsorted(a, grid, side="right") / a.size
        fb = np.searchsorted(b, grid, side="right") / b.size
        return float(np.max(np.abs(fa - fb)))
    q = np.asarray(reference, dtype=np.float64)
    if q.size != QUANTILE_LEVELS.size:
        raise ValueError(f"expected a table of {QUANTILE_LEVELS.size} quantiles, got {q.size}")
    grid = np.concatenate([a, q])
    fa = np.searchsorted(a, grid, side="right") / a.size
    # the reference CDF: interpolated between its quantiles, 0 / 1 beyond the table
    fb = np.interp(grid, q, QUANTILE_LEVELS, left=0.0, right=1.0)
    return float(np.max(np.abs(fa - fb)))


# --------------------------------------------------------------------------------------------
# One recording
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class ClassStatistics:
    """What one joint class did in one recording (SI units)."""

    #: Δ³x per axis, stacked over the class's joints (m); the source of the white-noise fit.
    third_differences_m: FloatArray
    #: ‖Δ³x‖ / Δt³ on the eq. 3 joints (hands) or the class's joints (torso), m/s³.
    jerk_m_s3: FloatArray
    #: ‖x_{k+1} − x_k‖ between consecutive evenly spaced frames (m).
    steps_m: FloatArray
    #: Fraction of the class's joint-frames (of tracked frames) the SDK marked LOW / NONE.
    low_fraction: float
    none_fraction: float
    #: Mean length of a LOW spell (frames), and the share of LOW joint-frames that repeat
    #: their previous position exactly.
    low_run_mean_frames: float
    low_repeat_fraction: float
    medium_repeat_fraction: float


@dataclass(frozen=True, slots=True, eq=False)
class TrackStatistics:
    name: str
    frames: int
    tracked_frames: int
    period_s: float
    #: Fraction of frame intervals of ≥ 1.5 periods (dropped frames); NaN without real time.
    drop_fraction: float
    time_known: bool
    confidence_known: bool
    classes: dict[str, ClassStatistics] = field(default_factory=dict)


def _run_lengths(flags: NDArray[np.bool_]) -> list[int]:
    runs: list[int] = []
    n = 0
    for f in flags:
        if f:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    if n:
        runs.append(n)
    return runs


def measure_track(
    track: RealTrack, joints_by_class: dict[str, tuple[int, ...]] = CLASSES
) -> TrackStatistics:
    """The statistics of one recording (module docstring)."""
    t = track.times_ns.astype(np.float64) / 1e9
    period = track.period_s
    tracked = track.tracked
    n = len(t)
    drop = math.nan
    if track.time_known and n > 1:
        drop = float(np.mean(np.diff(t) >= 1.5 * period))
    classes: dict[str, ClassStatistics] = {}
    good_conf = track.confidence >= int(Confidence.MEDIUM)
    if not track.confidence_known:
        good_conf = np.ones_like(good_conf, dtype=bool)
    # evenly spaced consecutive pairs / quadruples of tracked frames
    dt = np.diff(t) if n > 1 else np.zeros(0)
    even = np.abs(dt - period) <= _EVEN_TOL * period if n > 1 else np.zeros(0, dtype=bool)
    pair_ok = even & tracked[:-1] & tracked[1:] if n > 1 else np.zeros(0, dtype=bool)
    quad_ok = pair_ok[:-2] & pair_ok[1:-1] & pair_ok[2:] if n > 3 else np.zeros(0, dtype=bool)
    for cname, joints in joints_by_class.items():
        j = np.array(joints)
        d3_rows: list[FloatArray] = []
        jerks: list[FloatArray] = []
        steps: list[FloatArray] = []
        if quad_ok.size:
            idx = np.flatnonzero(quad_ok)
            p = track.positions_m[:, j, :]
            d3 = p[idx + 3] - 3 * p[idx + 2] + 3 * p[idx + 1] - p[idx]  # (K, J, 3)
            ok = (
                good_conf[idx][:, j]
                & good_conf[idx + 1][:, j]
                & good_conf[idx + 2][:, j]
                & good_conf[idx + 3][:, j]
            )
            d3_rows.append(d3[ok])
            span = (t[idx + 3] - t[idx]) / 3.0
            eq3 = [k for k, jj in enumerate(joints) if jj in EQ3_JOINTS] or list(range(len(j)))
            for k in eq3:
                sel = ok[:, k]
                jerks.append(np.linalg.norm(d3[sel, k, :], axis=1) / span[sel] ** 3)
        if pair_ok.size:
            idx = np.flatnonzero(pair_ok)
            st = track.positions_m[idx + 1][:, j, :] - track.positions_m[idx][:, j, :]
            ok = good_conf[idx][:, j] & good_conf[idx + 1][:, j]
            steps.append(np.linalg.norm(st, axis=2)[ok])
        low = none = run_mean = low_rep = med_rep = math.nan
        if track.confidence_known and tracked.any():
            c = track.confidence[tracked][:, j]
            low = float(np.mean(c == int(Confidence.LOW)))
            none = float(np.mean(c == int(Confidence.NONE)))
            runs = [r for k in range(len(j)) for r in _run_lengths(c[:, k] == int(Confidence.LOW))]
            run_mean = float(np.mean(runs)) if runs else 0.0
            if pair_ok.size:
                idx = np.flatnonzero(pair_ok)
                same = np.all(
                    track.positions_m[idx + 1][:, j, :] == track.positions_m[idx][:, j, :], axis=2
                )
                cl = track.confidence[idx + 1][:, j]
                is_low = cl == int(Confidence.LOW)
                low_rep = float(np.mean(same[is_low])) if is_low.any() else math.nan
                is_med = cl >= int(Confidence.MEDIUM)
                med_rep = float(np.mean(same[is_med])) if is_med.any() else math.nan
        classes[cname] = ClassStatistics(
            third_differences_m=np.concatenate(d3_rows).reshape(-1, 3)
            if d3_rows
            else np.zeros((0, 3)),
            jerk_m_s3=np.concatenate(jerks) if jerks else np.zeros(0),
            steps_m=np.concatenate(steps) if steps else np.zeros(0),
            low_fraction=low,
            none_fraction=none,
            low_run_mean_frames=run_mean,
            low_repeat_fraction=low_rep,
            medium_repeat_fraction=med_rep,
        )
    return TrackStatistics(
        track.name,
        n,
        int(tracked.sum()),
        period,
        drop,
        track.time_known,
        track.confidence_known,
        classes,
    )


# --------------------------------------------------------------------------------------------
# A synchronised pair
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class PairStatistics:
    """Two sensors on the same person at the same instants (distances in m)."""

    name: str
    frames: int
    #: Distance between the sensors' joints after the rigid fit, per class (all joint-frames
    #: where both are ≥ MEDIUM, or all when the files carry no confidence).
    distances_m: dict[str, FloatArray]
    #: Hands with one sensor LOW and the other MEDIUM (the SDK disagreeing with itself).
    distances_one_low_m: FloatArray
    #: Per class: the median over joints of the norm of the joint's median offset (bias), and
    #: the per-axis scatter around it (robust: 1.4826 × MAD, RMS over joints and axes).
    bias_m: dict[str, float]
    scatter_axis_m: dict[str, float]
    #: Per class: 1/e time of the scatter's autocorrelation (s); NaN without real time.
    correlation_time_s: dict[str, float]
    #: Per class: the scatter's correlation between the joints of one frame (the share of its
    #: variance the joints have in common; NaN with too few frames of two or more joints).
    joint_correlation: dict[str, float]
    #: Hand joint-frames one sensor marks LOW while the other says MEDIUM (confidence known).
    low_disagreement_fraction: float
    rotation_deg: float
    time_known: bool


def _align_frames(a: RealTrack, b: RealTrack) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Index pairs of simultaneous frames: by time (within half a period) when both have real
    time, else by index (frame-synchronous files)."""
    both_real = a.time_known and b.time_known
    if not both_real:
        n = min(len(a.times_ns), len(b.times_ns))
        ia = np.arange(n)
        return ia, ia
    ta, tb = a.times_ns, b.times_ns
    k = np.clip(np.searchsorted(tb, ta), 1, len(tb) - 1)
    near = np.where(np.abs(tb[k - 1] - ta) <= np.abs(tb[k] - ta), k - 1, k)
    tol = 0.5 * min(a.period_s, b.period_s) * 1e9
    ok = np.abs(tb[near] - ta) <= tol
    return np.flatnonzero(ok), near[ok]


def _joint_correlation(centred: FloatArray) -> float:
    """The share of the scatter's variance common to the joints of a frame, by the estimator
    ``handover calibrate sensors`` uses (``centred``: (frames, joints, 3), NaN where a joint is
    not confident), after leaving out residuals beyond 5 robust σ (a flipped joint); NaN
    without ten frames of two or more joints."""
    from handover.perception.calibration.residual import estimate_joint_correlation

    x = centred.copy()
    if not np.isfinite(x).any():
        return math.nan
    scale = 1.482602218505602 * float(np.nanmedian(np.abs(x)))
    if not scale > 0.0:
        return math.nan
    # a joint-frame with any component that far out goes as a whole: a half-masked joint would
    # count towards the frame's joints on one axis and not on another
    x[(np.abs(x) > 5.0 * scale).any(axis=-1)] = np.nan
    if int((np.isfinite(x[..., 0]).sum(axis=1) >= 2).sum()) < 10:
        return math.nan
    return estimate_joint_correlation(x, math.sqrt(float(np.nanmean(x * x))))


def _per_hand_rows(centred: FloatArray, joints: NDArray[np.intp]) -> FloatArray:
    """(frames, joints, 3) of the hands' class as (2·frames, 4, 3): each frame's left hand
    joints, then its right hand joints, as rows of their own."""
    sides = [
        [k for k, jj in enumerate(joints) if Joint(int(jj)).name.endswith(f"_{side}")]
        for side in ("LEFT", "RIGHT")
    ]
    if len(sides[0]) != len(sides[1]):
        raise ValueError(f"the hands' class is not two equal sides: {sides}")
    return np.concatenate([centred[:, ks, :] for ks in sides], axis=0)


def measure_pair(name: str, a: RealTrack, b: RealTrack) -> PairStatistics:
    """Disagreement between two sensors of a synchronised pair (module docstring)."""
    from handover.perception.calibration import solve_horn_robust

    ia, ib = _align_frames(a, b)
    ok = a.tracked[ia] & b.tracked[ib]
    ia, ib = ia[ok], ib[ok]
    if ia.size < 5:
        raise ValueError(f"{name}: {ia.size} simultaneous tracked frames; need at least 5")
    known = a.confidence_known and b.confidence_known
    ca = (
        a.confidence[ia] >= int(Confidence.MEDIUM)
        if known
        else np.ones((ia.size, NUM_JOINTS), bool)
    )
    cb = (
        b.confidence[ib] >= int(Confidence.MEDIUM)
        if known
        else np.ones((ia.size, NUM_JOINTS), bool)
    )
    both = ca & cb
    al = np.array(_ALIGN_JOINTS)
    pa = a.positions_m[ia][:, al, :][both[:, al]]
    pb = b.positions_m[ib][:, al, :][both[:, al]]
    fit = solve_horn_robust(pa, pb)
    tr = fit.transform
    pb_in_a = tr.apply(b.positions_m[ib].reshape(-1, 3)).reshape(ia.size, NUM_JOINTS, 3)
    res = a.positions_m[ia] - pb_in_a  # (K, 32, 3)
    dist = np.linalg.norm(res, axis=2)
    distances: dict[str, FloatArray] = {}
    bias: dict[str, float] = {}
    scatter: dict[str, float] = {}
    corr: dict[str, float] = {}
    rho: dict[str, float] = {}
    ta = a.times_ns[ia].astype(np.float64) / 1e9
    for cname, joints in CLASSES.items():
        j = np.array(joints)
        m = both[:, j]
        distances[cname] = dist[:, j][m]
        offs, spread, taus = [], [], []
        centred = np.full((ia.size, j.size, 3), np.nan)
        for k, jj in enumerate(j):
            sel = m[:, k]
            if sel.sum() < 5:
                continue
            r = res[sel, jj, :]
            # robust: a few gross errors (a hand tip flipping) must not set the typical spread
            mean = np.median(r, axis=0)
            centred[sel, k, :] = r - mean
            offs.append(float(np.linalg.norm(mean)))
            mad = 1.482602218505602 * np.median(np.abs(r - mean), axis=0)
            spread.append(float(np.mean(np.square(mad))))
            if a.time_known and b.time_known:
                taus.append(_correlation_time(ta[sel], r - mean, a.period_s))
        bias[cname] = float(np.median(offs)) if offs else math.nan
        scatter[cname] = float(np.sqrt(np.mean(spread))) if spread else math.nan
        finite = [x for x in taus if math.isfinite(x)]
        corr[cname] = float(np.median(finite)) if finite else math.nan
        # The model's common wander is one per group (the body; each hand), so each hand's
        # joints are measured as a group of their own: pooled, the two hands' eight joints
        # would read a within-hand ρ as 3ρ/7.
        rho[cname] = _joint_correlation(centred if cname != "hands" else _per_hand_rows(centred, j))
    h = np.array(HAND_JOINTS_ALL)
    one_low = (ca[:, h] ^ cb[:, h]) if known else np.zeros((ia.size, h.size), bool)
    low_dis = float(np.mean(one_low)) if known else math.nan
    return PairStatistics(
        name,
        int(ia.size),
        distances,
        dist[:, h][one_low],
        bias,
        scatter,
        corr,
        rho,
        low_dis,
        math.degrees(tr.rotation_angle_rad),
        a.time_known and b.time_known,
    )


def _correlation_time(t_s: FloatArray, r: FloatArray, period_s: float) -> float:
    """1/e time of the autocorrelation of an (uneven) residual series, by binning pairs."""
    if len(t_s) < 20:
        return math.nan
    x = r - r.mean(axis=0)
    var = float(np.mean(np.sum(x * x, axis=1)))
    if var <= 0:
        return math.nan
    max_lag = min(len(t_s) // 3, 150)
    for lag in range(1, max_lag):
        dtl = t_s[lag:] - t_s[:-lag]
        even = np.abs(dtl - lag * period_s) <= _EVEN_TOL * lag * period_s
        if even.sum() < 10:
            continue
        c = float(np.mean(np.sum(x[lag:][even] * x[:-lag][even], axis=1))) / var
        if c < math.exp(-1.0):
            return lag * period_s
    return math.nan


# --------------------------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------------------------

_T_DOF_GRID = (2.2, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0, 12.0, 20.0, 50.0, math.inf)
_RATIO_SAMPLES = 200_000


def student_t_third_difference_ratio(dof: float, rng: np.random.Generator) -> tuple[float, float]:
    """For unit-scale iid Student-t (``dof``; inf: Gaussian) noise on three axes: the median
    of ‖Δ³x‖ and its 99th percentile over the median."""
    shape = (_RATIO_SAMPLES + 3, 3)
    e = rng.standard_normal(shape) if math.isinf(dof) else rng.standard_t(dof, shape)
    d3 = e[3:] - 3 * e[2:-1] + 3 * e[1:-2] - e[:-3]
    m = np.linalg.norm(d3, axis=1)
    med = float(np.median(m))
    return med, float(np.quantile(m, 0.99)) / med


@dataclass(frozen=True, slots=True)
class ClassNoiseFit:
    """The fitted noise of one joint class, with how it was identified."""

    white_sigma_m: float
    white_dof: float
    correlated_sigma_m: float | None
    correlation_time_s: float | None
    #: The wander's share common to the joints of a frame (the pairs' scatter correlation,
    #: with the per-joint jitter's part taken out).
    joint_correlation: float | None
    bias_sigma_m: float | None
    low_fraction: float | None
    low_run_mean_frames: float | None
    #: What the data could not identify (kept at the prior), in words.
    not_identified: tuple[str, ...]
    samples: int


def fit_tracker_noise(
    tracks: Sequence[TrackStatistics],
    pairs: Sequence[PairStatistics] = (),
    *,
    seed: int = 0,
) -> dict[str, ClassNoiseFit]:
    """Per class, the white jitter (scale, tail), and from pairs the correlated noise and bias.

    The white fit pools the third differences of every recording with real timestamps and a
    30 Hz-class rate (frame period ≤ 50 ms; at a lower rate the motion's own jerk would pass
    for noise). The tail: the degrees of freedom whose t noise gives the pooled ratio
    ``p99/p50`` of ‖Δ³x‖ (Gaussian when the data's tail is no heavier); the scale then makes
    the medians agree.
    """
    rng = np.random.default_rng(seed)
    table = [(dof, *student_t_third_difference_ratio(dof, rng)) for dof in _T_DOF_GRID]
    out: dict[str, ClassNoiseFit] = {}
    for cname in CLASSES:
        usable = [s for s in tracks if s.time_known and s.period_s <= 0.05 and cname in s.classes]
        d3 = (
            np.concatenate([s.classes[cname].third_differences_m for s in usable])
            if usable
            else np.zeros((0, 3))
        )
        missing: list[str] = []
        if d3.shape[0] < 100:
            raise ValueError(
                f"{cname}: {d3.shape[0]} clean third differences from recordings with real "
                "timestamps at ≥ 20 Hz; need at least 100 to fit the jitter"
            )
        mag = np.linalg.norm(d3, axis=1)
        med = float(np.median(mag))
        ratio = float(np.quantile(mag, 0.99)) / med
        # ratio falls as dof grows: pick the grid point whose ratio is nearest in log
        best = min(table, key=lambda r: abs(math.log(r[2]) - math.log(ratio)))
        dof, unit_median, _ = best
        sigma = med / unit_median
        conf_tracks = [s for s in usable if s.confidence_known] or [
            s for s in tracks if s.confidence_known and cname in s.classes
        ]
        low = run = None
        if conf_tracks:
            w = np.array([s.tracked_frames for s in conf_tracks], dtype=np.float64)
            low = float(np.average([s.classes[cname].low_fraction for s in conf_tracks], weights=w))
            run = float(
                np.average([s.classes[cname].low_run_mean_frames for s in conf_tracks], weights=w)
            )
        else:
            missing.append("LOW rate (no recording carries the SDK's confidence)")
        corr = tau = bias = rho = None
        pair_stats = [
            p for p in pairs if cname in p.scatter_axis_m and math.isfinite(p.scatter_axis_m[cname])
        ]
        if pair_stats:
            scat2 = float(np.mean([p.scatter_axis_m[cname] ** 2 for p in pair_stats]))
            corr = math.sqrt(max(scat2 / 2.0 - sigma * sigma, 0.0))
            rhos = [
                p.joint_correlation[cname]
                for p in pair_stats
                if math.isfinite(p.joint_correlation.get(cname, math.nan))
            ]
            if rhos and corr > 0.0:
                # the pair's scatter per axis: 2(σ_c² + σ_w²), of which 2ρσ_c² is common
                share = (corr * corr + sigma * sigma) / (corr * corr)
                rho = min(max(float(np.median(rhos)) * share, 0.0), 0.95)
            else:
                missing.append("joint correlation (no pair frame with two confident joints)")
            b = float(np.median([p.bias_m[cname] for p in pair_stats]))
            # |mean offset| of the difference of two sensors' biases: 3-D, σ√2 per axis
            bias = b / (math.sqrt(2.0) * 1.5382)
            taus = [
                p.correlation_time_s[cname]
                for p in pair_stats
                if math.isfinite(p.correlation_time_s[cname])
            ]
            if taus:
                tau = float(np.median(taus))
            else:
                missing.append("correlation time (no pair with real timestamps)")
        else:
            missing += ["correlated noise", "correlation time", "per-joint bias (no pair)"]
        out[cname] = ClassNoiseFit(
            white_sigma_m=sigma,
            white_dof=dof,
            correlated_sigma_m=corr,
            correlation_time_s=tau,
            joint_correlation=rho,
            bias_sigma_m=bias,
            low_fraction=low,
            low_run_mean_frames=run,
            not_identified=tuple(missing),
            samples=int(d3.shape[0]),
        )
    return out
