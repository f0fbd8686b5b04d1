"""Statistical model of the PCOC lateral-velocity errors, fitted to the open-loop pipeline trials
(issue 7), for Monte Carlo runs on the fast measurement model
(:class:`onboard_sim.vehicle.LdsConfig`, :meth:`LdsConfig.fitted`).

Model (per axis e, n; h the CoM height above the terrain)::

    error(t) = σ(h) · k · (√f · b + √(1 − f) · x(t)),   σ(h) = σ_ref (h / h_ref)^−γ

* k: per-descent scale, lognormal with E k² = 1 (log-σ s_k): some scenes (relief in view,
  long shadows) give several times the typical error, which makes the tail heavier than a
  Gaussian's (the pipeline's p99/RMS of the magnitude is 2.5-3.5, a 2-D Gaussian's 2.15);
* b: per-descent N(0, 1) constant; f its share of the variance;
* x(t): unit first-order Gauss-Markov process, correlation time τ (consecutive solutions share
  the 0.4-1.0 s keyframe);
* a solution is invalid with probability p (after the first, which has no keyframe).

Fit (:func:`fit`, method of moments on the trials' per-solution errors, heights and times):

1. γ, σ_ref: least squares of log(mean square per axis) against log h over height bins with
   equal counts, weighted by counts;
2. z = error / σ(h); f and τ: weighted least squares of the autocorrelation of z at the
   within-trial lags 0.2 s … (pairs of the same trial) to f + (1 − f) exp(−lag / τ), on a grid;
3. s_k from the spread of the trials' log mean square of z: Var ln(mean z²) = 4 s_k² + the
   spread the Gaussian process of step 2 gives with k = 1 at the trials' sample times
   (simulated, 50 per trial);
4. p = invalid / delivered solutions after each trial's first.

:func:`compare` runs :class:`onboard_sim.vehicle.DescentCamera` with a model over the same
solution times and heights as trials (many descents per trial) and returns both sides' RMS and
99th percentile of the error magnitude and the dropout fraction.

Re-run a fit: the command in its provenance, e.g. ``python -m onboard_sim._lds_fit --size 512
--set 100:1.2:7 --set 48:4.0:7`` (runs the trials of :mod:`groundops._bench_cameras`, prints the
fitted parameters as a :data:`PCOC_FITTED` entry and the in-sample comparison).

Validity: the open-loop trials give the pipeline the exact TRN-plane normal (0, 0, 1) and the
trial set-up's attitude / height / Δv errors. In the closed loop the descent GNC hands the PCOC
the normal of the plane through the four SLRF ground points (1.4 m apart), which jumps by
several degrees from frame to frame over the 5 cm relief: the closed-loop errors measured by
:mod:`groundops._terminal_campaign` are several times these (0.15-0.25 m/s RMS above 20 m), and
this model does not include that. The error does not depend on the lateral speed in this model
(the trials show a weak growth with speed, 1-2 % of it); the first solution after the start
(0.2 s baseline) is ≈ 40 % worse at 192² and is not treated apart.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ._terrain_synth import terrain_cache_off

if TYPE_CHECKING:
    from .vehicle import LdsConfig

PCOC_FITTED: dict[int, dict[str, Any]] = {}
"""Fitted parameters by frame size (px), with their provenance (filled below)."""


@dataclass(frozen=True)
class LdsFit:
    """A fitted error model (module docstring) and what it was fitted to.

    Attributes:
        size_px: Frame size of the trials, px.
        sigma_ref_mps: σ_ref, per-axis RMS at ``ref_height_m``, m/s.
        ref_height_m: h_ref, m.
        height_exponent: γ.
        bias_fraction: f.
        corr_time_s: τ, s.
        scale_log_sigma: s_k.
        dropout_prob: p.
        trials, solutions: Fit data size.
        rms_mps, p99_mps: The trials' RMS and 99th percentile of the error magnitude, m/s.
        provenance: Where the trials came from (seeds, Sun, duration, date).
    """

    size_px: int
    sigma_ref_mps: float
    ref_height_m: float
    height_exponent: float
    bias_fraction: float
    corr_time_s: float
    scale_log_sigma: float
    dropout_prob: float
    trials: int = 0
    solutions: int = 0
    rms_mps: float = math.nan
    p99_mps: float = math.nan
    provenance: str = ""

    def config(self, **overrides: Any) -> LdsConfig:
        """The :class:`onboard_sim.vehicle.LdsConfig` of this fit: the PCOC's envelope (camera
        3-150 m above the plane, 0.56 m below the CoM), no magnitude cap."""
        from dataclasses import replace

        from .vehicle import LdsConfig

        c = LdsConfig(min_altitude_m=3.6, max_altitude_m=150.0, bias_max_mps=0.0,
                      noise_sigma_mps=0.0, error_max_mps=math.inf,
                      fit_sigma_mps=self.sigma_ref_mps, fit_ref_height_m=self.ref_height_m,
                      fit_height_exponent=self.height_exponent,
                      fit_bias_fraction=self.bias_fraction, fit_corr_time_s=self.corr_time_s,
                      fit_scale_log_sigma=self.scale_log_sigma, dropout_prob=self.dropout_prob)
        return replace(c, **overrides)


def fitted_config(size_px: int = 512) -> LdsConfig:
    """:class:`LdsConfig` of the stored fit at ``size_px`` (:data:`PCOC_FITTED`).

    Raises:
        KeyError: No fit at that size (the message lists the fitted sizes).
    """
    try:
        d = PCOC_FITTED[int(size_px)]
    except KeyError:
        raise KeyError(f"no fitted LDS model at {size_px} px; fitted sizes: "
                       f"{sorted(PCOC_FITTED)} (fit one with python -m onboard_sim._lds_fit "
                       f"--size {size_px})") from None
    return LdsFit(**d).config()


# --- the fit -------------------------------------------------------------------------------------


def _arrays(trials: Sequence[Any]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per trial with solutions: (times s (n,), heights m (n,), errors m/s (n, 2))."""
    out = []
    for t in trials:
        if len(t.errors_mps):
            out.append((np.asarray(t.times_s, float), np.asarray(t.height_m, float),
                        np.asarray(t.errors_mps, float)))
    return out


def fit(trials: Sequence[Any], size_px: int, ref_height_m: float = 30.0,
        provenance: str = "") -> LdsFit:
    """Fit the model (module docstring) to :class:`groundops._bench_cameras.TrialResult` s.

    Raises:
        ValueError: Fewer than 20 trials with solutions, or trials without the per-solution
            times and heights.
    """
    arr = _arrays(trials)
    if len(arr) < 20:
        raise ValueError(f"need at least 20 trials with solutions to fit, got {len(arr)}")
    if any(len(t) != len(e) or len(h) != len(e) for t, h, e in arr):
        raise ValueError("trials need times_s and height_m per solution (groundops."
                         "_bench_cameras.velocity_trial records them)")
    h = np.concatenate([a[1] for a in arr])
    e = np.concatenate([a[2] for a in arr])
    ms = np.mean(e ** 2, axis=1)                  # per-solution mean square over the axes
    # 1. height law over equal-count bins
    nb = int(min(8, max(3, len(h) // 80)))
    edges = np.quantile(h, np.linspace(0.0, 1.0, nb + 1))
    idx = np.clip(np.searchsorted(edges, h, side="right") - 1, 0, nb - 1)
    lh, lm, w = [], [], []
    for b in range(nb):
        m = idx == b
        if m.sum() >= 5:
            lh.append(math.log(float(np.exp(np.mean(np.log(h[m]))))))
            lm.append(math.log(float(np.mean(ms[m]))))
            w.append(float(m.sum()))
    W = np.diag(w)
    X = np.column_stack([np.ones(len(lh)), np.array(lh) - math.log(ref_height_m)])
    coef = np.linalg.solve(X.T @ W @ X, X.T @ W @ np.array(lm))
    gamma = -0.5 * float(coef[1])
    sigma_ref = math.exp(0.5 * float(coef[0]))
    # 2. autocorrelation of the normalised errors within trials
    def sig(hh: np.ndarray) -> np.ndarray:
        return sigma_ref * (np.maximum(hh, 0.1) / ref_height_m) ** (-gamma)

    zs = [(t, ee / sig(hh)[:, None]) for t, hh, ee in arr]
    c0 = float(np.mean(np.concatenate([z for _, z in zs]) ** 2))
    acc: dict[int, list[float]] = {}
    for t, z in zs:
        for i in range(len(t)):
            for j in range(i + 1, len(t)):
                lag = int(round((t[j] - t[i]) / 0.2))
                acc.setdefault(lag, []).extend((z[i] * z[j]).tolist())
    lags = np.array(sorted(k for k in acc if k >= 1 and len(acc[k]) >= 20), dtype=float)
    rho = np.array([np.mean(acc[int(k)]) / c0 for k in lags])
    cnt = np.array([len(acc[int(k)]) for k in lags], dtype=float)
    best = (math.inf, 0.0, 0.0)
    for tau in np.geomspace(0.05, 20.0, 200):
        g = np.exp(-lags * 0.2 / tau)
        # weighted least squares in f for this τ: rho ≈ f + (1 − f) g
        a = 1.0 - g
        f = float(np.sum(cnt * a * (rho - g)) / max(1e-12, np.sum(cnt * a * a)))
        f = min(1.0, max(0.0, f))
        r = float(np.sum(cnt * (rho - f - (1.0 - f) * g) ** 2))
        if r < best[0]:
            best = (r, f, float(tau))
    _, f_b, tau = best
    # 3. per-descent scale: spread of the trials' log mean squares beyond what the Gaussian
    # process above gives with k = 1 at the same sample times (simulated)
    rng = np.random.default_rng(0)
    obs, sim = [], []
    for t, z in zs:
        if len(t) < 3:
            continue
        obs.append(math.log(float(np.mean(z ** 2))))
        dt = np.diff(t)
        phi = np.exp(-dt / tau)
        for _ in range(50):
            b = rng.standard_normal(2)
            x = np.empty((len(t), 2))
            x[0] = rng.standard_normal(2)
            for i, ph in enumerate(phi):
                x[i + 1] = ph * x[i] + math.sqrt(1.0 - ph * ph) * rng.standard_normal(2)
            zz = math.sqrt(f_b) * b + math.sqrt(1.0 - f_b) * x
            sim.append(math.log(float(np.mean(zz ** 2))))
    s_k = math.sqrt(max(0.0, (float(np.var(obs)) - float(np.var(sim))) / 4.0))
    # 4. dropouts after the first solution of each trial
    seq = [list(t.valid_seq)[1:] for t in trials]
    n_after = sum(len(s) for s in seq)
    p = sum(1 for s in seq for v in s if not v) / n_after if n_after else 0.0
    mag = np.hypot(e[:, 0], e[:, 1])
    return LdsFit(int(size_px), round(sigma_ref, 5), float(ref_height_m), round(gamma, 3),
                  round(f_b, 3), round(tau, 3), round(s_k, 3), round(p, 4), len(arr), len(e),
                  round(float(np.sqrt(np.mean(mag ** 2))), 5),
                  round(float(np.percentile(mag, 99.0)), 5), provenance)


# --- the model over the trials' samples --------------------------------------------------------


def simulate(config: LdsConfig, trials: Sequence[Any], replicas: int = 20, seed: int = 0
             ) -> tuple[np.ndarray, int, int]:
    """Run :class:`onboard_sim.vehicle.DescentCamera` with ``config`` over each trial's solution
    times and heights (at rest over a flat terrain, so a reading is its error), ``replicas``
    descents per trial.

    Returns:
        ((m, 2) errors of the valid readings m/s, valid readings after each descent's first,
        invalid ones after the first).
    """
    from .environment import R_MOON_M
    from .terrain import default_site, flat_terrain
    from .vehicle import DescentCamera

    site = default_site()
    terr = flat_terrain(site)
    up = np.array(site.up_M)
    errs: list[tuple[float, float]] = []
    n_ok = n_bad = 0
    for i, t in enumerate(trials):
        times = np.asarray(t.times_s, float)
        hs = np.asarray(t.height_m, float)
        if not len(times):
            continue
        for r in range(replicas):
            cam = DescentCamera(config, terr, np.random.default_rng([int(seed), i, r]))
            for k, (ts, hh) in enumerate(zip(times, hs)):
                rm = tuple(float(x) for x in up * (R_MOON_M + site.elevation_m + hh))
                rd = cam.read(int(round(ts * 1e9)), rm, (0.0, 0.0, 0.0))
                if rd.valid:
                    errs.append(rd.v_lateral_en_mps)
                if k:
                    n_ok += rd.valid
                    n_bad += not rd.valid
    return np.array(errs).reshape(-1, 2), n_ok, n_bad


def error_stats(e: np.ndarray) -> dict[str, float]:
    """RMS and 99th percentile of the error magnitude of (n, 2) errors, m/s."""
    mag = np.hypot(e[:, 0], e[:, 1])
    return {"rms_mps": float(np.sqrt(np.mean(mag ** 2))),
            "p99_mps": float(np.percentile(mag, 99.0))}


def compare(trials: Sequence[Any], config: LdsConfig, replicas: int = 20, seed: int = 0
            ) -> dict[str, dict[str, float]]:
    """The pipeline's and the model's error statistics over the same samples (module docstring):
    ``{"pipeline": {...}, "model": {...}}`` with ``rms_mps``, ``p99_mps``, ``dropout`` (fraction
    of the solutions after each trial's first) and ``n``."""
    arr = _arrays(trials)
    pe = np.concatenate([a[2] for a in arr])
    seq = [list(t.valid_seq)[1:] for t in trials]
    n_after = sum(len(s) for s in seq)
    p_drop = sum(1 for s in seq for v in s if not v) / max(1, n_after)
    me, ok, bad = simulate(config, trials, replicas, seed)
    return {"pipeline": {**error_stats(pe), "dropout": p_drop, "n": int(len(pe)),
                         "n_after_first": int(n_after)},
            "model": {**error_stats(me), "dropout": bad / max(1, ok + bad), "n": int(len(me))}}


# --- re-running the fit ---------------------------------------------------------------------------


def collect(size_px: int, n: int, duration_s: float, seeds: Sequence[int],
            elevations: Sequence[float] = (6.0, 10.0, 15.0, 20.0), rng_seed: int = 1,
            altitudes: tuple[float, float] = (10.0, 120.0), disk_cache: bool = False
            ) -> list[Any]:
    """``n`` open-loop trials of :func:`groundops._bench_cameras.velocity_trial` of
    ``duration_s`` spread over the small trial terrains of ``seeds`` × Sun ``elevations``,
    start altitudes log-uniform; the terrains come from / go to the disk cache only with
    ``disk_cache`` (26 MB a seed)."""
    from groundops._bench_cameras import sun_vector, trial_terrain, velocity_trial

    from .cameras import TerrainScene

    rng = np.random.default_rng(rng_seed)
    out: list[Any] = []
    per = int(math.ceil(n / (len(seeds) * len(elevations))))
    for s in seeds:
        with terrain_cache_off() if not disk_cache else contextlib.nullcontext():
            terr = trial_terrain(int(s), True)
        for el in elevations:
            scene = TerrainScene(terr, sun_vector(el), seed=int(s))
            for _ in range(per):
                if len(out) >= n:
                    break
                alt = float(math.exp(rng.uniform(math.log(altitudes[0]),
                                                 math.log(altitudes[1]))))
                out.append(velocity_trial(scene, rng, alt, size_px, duration_s=duration_s,
                                          seed=int(s)))
            del scene
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m onboard_sim._lds_fit``: collect trials, fit, print the entry and the check."""
    import datetime

    p = argparse.ArgumentParser(prog="python -m onboard_sim._lds_fit",
                                description="fit the LDS measurement model to the PCOC pipeline")
    p.add_argument("--size", type=int, default=512, help="frame size, px")
    p.add_argument("--set", action="append", default=None, metavar="N:DURATION:SEED",
                   help="a trial set: N trials of DURATION s drawn with SEED (repeat for "
                        "several; default 192:2.4:1)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4],
                   help="terrain seeds of the trials")
    args = p.parse_args(argv)
    import cv2

    cv2.setNumThreads(1)
    trials: list[Any] = []
    sets = []
    for spec in args.set or ["192:2.4:1"]:
        try:
            n, dur, rs = spec.split(":")
            sets.append((int(n), float(dur), int(rs)))
        except ValueError:
            p.error(f"--set {spec!r}: expected N:DURATION:SEED, e.g. 192:2.4:1")
    for n, dur, rs in sets:
        trials += collect(args.size, n, dur, args.seeds, rng_seed=rs, disk_cache=True)
    desc = " + ".join(f"{n} × {dur} s (draws seed {rs})" for n, dur, rs in sets)
    prov = (f"{len(trials)} open-loop trials at {args.size}² px: {desc}; terrain seeds "
            f"{list(args.seeds)} (small trial terrains), Sun 6/10/15/20°, start altitudes "
            f"10-120 m log-uniform; fitted {datetime.date.today().isoformat()} "
            f"(python -m onboard_sim._lds_fit --size {args.size} "
            + " ".join(f"--set {n}:{dur}:{rs}" for n, dur, rs in sets) + ")")
    f = fit(trials, args.size, provenance=prov)
    print(f"PCOC_FITTED[{args.size}] = {asdict(f)!r}")
    print(compare(trials, f.config(), replicas=20))
    return 0


# --- stored fits ----------------------------------------------------------------------------------
# Re-run with the command in each provenance and paste the printed entry. Both fits are on the
# small trial terrains of seeds 1-4 (the issue-7 velocity trials); on seeds 5-8 the 192² pipeline
# was worse (RMS 0.030, p99 0.112 m/s over 320 trials of 2.4 s; seed 8 at Sun 6-10°: p99
# 0.23-0.28 m/s) and this model under-predicts it by 31 % (RMS) and 48 % (p99).

PCOC_FITTED[192] = {
    "size_px": 192, "sigma_ref_mps": 0.01456, "ref_height_m": 30.0, "height_exponent": 0.101,
    "bias_fraction": 0.301, "corr_time_s": 0.493, "scale_log_sigma": 0.398,
    "dropout_prob": 0.0, "trials": 484, "solutions": 5720, "rms_mps": 0.021,
    "p99_mps": 0.05902,
    "provenance": "484 open-loop trials at 192² px: 320 × 2.4 s (draws seed 1) + 100 × 1.2 s "
                  "(draws seed 7) + 64 × 4.0 s (draws seed 7); terrain seeds [1, 2, 3, 4] "
                  "(small trial terrains), Sun 6/10/15/20°, start altitudes 10-120 m "
                  "log-uniform; fitted 2026-12-13 (python -m onboard_sim._lds_fit --size 192 "
                  "--set 320:2.4:1 --set 100:1.2:7 --set 64:4.0:7)"}
"""The 192² fit (the test size of the pipeline trials)."""

PCOC_FITTED[512] = {
    "size_px": 512, "sigma_ref_mps": 0.0156, "ref_height_m": 30.0, "height_exponent": 0.371,
    "bias_fraction": 0.668, "corr_time_s": 0.354, "scale_log_sigma": 0.491,
    "dropout_prob": 0.0051, "trials": 148, "solutions": 1552, "rms_mps": 0.02377,
    "p99_mps": 0.09595,
    "provenance": "148 open-loop trials at 512² px: 100 × 1.2 s (draws seed 7) + 48 × 4.0 s "
                  "(draws seed 7); terrain seeds [1, 2, 3, 4] (small trial terrains), Sun "
                  "6/10/15/20°, start altitudes 10-120 m log-uniform; fitted 2026-12-13 "
                  "(python -m onboard_sim._lds_fit --size 512 --set 100:1.2:7 --set 48:4.0:7)"}
"""The 512² fit (the flight frame size; ``LdsConfig.fitted()``'s default and Monte Carlo's
``lds_model: fitted``)."""


if __name__ == "__main__":
    sys.exit(main())
