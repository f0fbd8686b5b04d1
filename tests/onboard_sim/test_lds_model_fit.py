"""The fitted LDS measurement model (:mod:`onboard_sim._lds_fit`, ``LdsConfig.fitted``) against the
PCOC image-processing pipeline, the model process against its closed forms, and its selection in
Monte Carlo campaigns (``lds_model: fitted``).

Pipeline side: 128 open-loop trials of 1.2 s (:func:`groundops._bench_cameras.velocity_trial`) at
192 × 192 on the small trial terrains of seeds 1-4, Sun 6/10/15/20°, start altitudes 10-120 m
log-uniform, trial draws seed 2024. The stored 192² fit was made on other trials (terrain seeds
5-8, 2.4 s, draws seed 1: ``PCOC_FITTED[192]``'s provenance), so this is an out-of-sample check.
Model side: :class:`onboard_sim.vehicle.DescentCamera` with the fitted configuration read at the
same solution times and heights, 50 descents per trial.

Sampling: the pipeline's errors come in correlated groups (one scene per trial) with a heavy
tail, so its statistics over ~100 trials scatter: a bootstrap over the trials of a 100-trial set
gave ≈ 9 % (RMS) and ≈ 18 % (p99) relative standard deviation, so the 20 % tolerance on p99 is
about one such standard deviation (measured here: RMS −8 %, p99 −9 %). The hand-picked model of
before (bias uniform ±0.05 m/s per axis, 0.02 m/s white noise, capped at 0.1 m/s) gives 2.3 ×
the pipeline's RMS.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from onboard_sim._lds_fit import PCOC_FITTED, collect, compare
from onboard_sim.vehicle import DescentCamera, LdsConfig, VehicleConfig

TOLERANCE = 0.20
"""Issue 7: the model's error statistics match the pipeline's within 20 %."""


@pytest.fixture(scope="module")
def trials():
    return collect(192, 128, 1.2, (1, 2, 3, 4), rng_seed=2024, disk_cache=True)


def _clopper_pearson(k: int, n: int) -> tuple[float, float]:
    from scipy.stats import beta

    lo = 0.0 if k == 0 else float(beta.ppf(0.025, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(0.975, k + 1, n - k))
    return lo, hi


@pytest.mark.timeout(600)   # ~60 s on an idle core
def test_fitted_model_matches_the_pipeline_within_20_percent(trials) -> None:
    """RMS and 99th percentile of the error magnitude of the fitted model within 20 % of the
    pipeline's over the same samples; the model's dropout fraction inside the pipeline's
    binomial 95 % interval (a fraction near 0.5 % in ~600 solutions: a relative tolerance would
    mean nothing)."""
    c = compare(trials, LdsConfig.fitted(192), replicas=50, seed=1)
    p, m = c["pipeline"], c["model"]
    print(f"\npipeline: RMS {p['rms_mps']:.4f} p99 {p['p99_mps']:.4f} m/s, dropout "
          f"{p['dropout']:.4f} ({p['n']} solutions); model: RMS {m['rms_mps']:.4f} p99 "
          f"{m['p99_mps']:.4f} m/s, dropout {m['dropout']:.4f}")
    assert len(trials) == 128 and p["n"] >= 600
    assert abs(m["rms_mps"] / p["rms_mps"] - 1.0) <= TOLERANCE
    assert abs(m["p99_mps"] / p["p99_mps"] - 1.0) <= TOLERANCE
    k = round(p["dropout"] * p["n_after_first"])
    lo, hi = _clopper_pearson(k, p["n_after_first"])
    assert lo <= m["dropout"] <= hi


def test_the_old_hand_picked_model_fails_the_same_check(trials) -> None:
    """``LdsConfig()`` (bias ±0.05 m/s uniform, 0.02 m/s noise): RMS ≈ 0.050 m/s against the
    pipeline's ≈ 0.02 m/s, more than twice; it would fail the 20 % check."""
    c = compare(trials, LdsConfig(), replicas=50, seed=1)
    ratio = c["model"]["rms_mps"] / c["pipeline"]["rms_mps"]
    print(f"\nhand-picked model: RMS {c['model']['rms_mps']:.4f} m/s, {ratio:.2f} × the pipeline's")
    # closed form: √2 · √(0.05²/3 + 0.02²) = 0.0497 m/s before the 0.1 m/s cap
    assert c["model"]["rms_mps"] == pytest.approx(0.0497, rel=0.05)
    assert ratio > 1.0 + TOLERANCE


def _read_series(cfg: LdsConfig, heights: np.ndarray, n_descents: int, seed: int
                 ) -> np.ndarray:
    """(descents, samples, 2) errors of DescentCamera at rest over a flat terrain, 5 Hz."""
    from onboard_sim.environment import R_MOON_M
    from onboard_sim.terrain import default_site, flat_terrain

    site = default_site()
    terr = flat_terrain(site)
    up = np.array(site.up_M)
    out = np.zeros((n_descents, len(heights), 2))
    for d in range(n_descents):
        cam = DescentCamera(cfg, terr, np.random.default_rng([seed, d]))
        for k, h in enumerate(heights):
            r = tuple(float(x) for x in up * (R_MOON_M + site.elevation_m + h))
            out[d, k] = cam.read(k * 200_000_000, r, (0.0, 0.0, 0.0)).v_lateral_en_mps
    return out


def test_model_process_has_its_closed_form_statistics() -> None:
    """Without the lognormal scale: per-axis RMS σ_ref (h/h_ref)^−γ (h = 10 and 90 m, γ = 0.5:
    a factor 3), lag-1 correlation f + (1 − f) e^(−0.2 s / τ) and the share f of the variance
    constant over a descent; with s_k = 0.6, E k² = 1 and the log-variance of the
    per-descent error 4 s_k² + π²/6; dropouts at their probability (binomial 4σ)."""
    base = LdsConfig(bias_max_mps=0.0, noise_sigma_mps=0.0, error_max_mps=math.inf,
                     fit_sigma_mps=0.02, fit_ref_height_m=30.0, fit_height_exponent=0.5,
                     fit_bias_fraction=0.4, fit_corr_time_s=0.5)
    for h, expect in ((10.0, 0.02 * 3 ** 0.5), (90.0, 0.02 / 3 ** 0.5)):
        e = _read_series(base, np.full(20, h), 400, 1)
        assert float(np.sqrt(np.mean(e ** 2))) == pytest.approx(expect, rel=0.06)
    e = _read_series(base, np.full(20, 30.0), 1000, 2)
    x = e.reshape(-1, 20, 2)
    a, b = x[:, :-1], x[:, 1:]
    r1 = float(np.sum(a * b) / np.sqrt(np.sum(a ** 2) * np.sum(b ** 2)))
    assert r1 == pytest.approx(0.4 + 0.6 * math.exp(-0.2 / 0.5), abs=0.03)
    # per-descent constant: the covariance at lags ≥ 2 s (τ 0.5 s: e^−4 left) is f σ²
    far = float(np.mean(x[:, :5] * x[:, -5:]))
    assert far / 0.02 ** 2 == pytest.approx(0.4 + 0.6 * math.exp(-3.0 / 0.5), abs=0.06)
    # lognormal scale, all the variance in the per-descent constant: |e|² = σ² k² χ²₂, so
    # Var ln|e|² = 4 s_k² + π²/6 and E k² = 1 gives E|e|² = 2σ²
    heavy = LdsConfig(bias_max_mps=0.0, noise_sigma_mps=0.0, error_max_mps=math.inf,
                      fit_sigma_mps=0.02, fit_bias_fraction=1.0, fit_scale_log_sigma=0.6,
                      dropout_prob=0.05)
    e = _read_series(heavy, np.full(5, 30.0), 4000, 3)
    ok = np.any(e != 0.0, axis=2)                   # invalid readings carry (0, 0)
    first = np.array([row[np.argmax(k)] for row, k in zip(e, ok) if k.any()])
    m2 = np.sum(first ** 2, axis=1)
    assert float(np.mean(m2)) == pytest.approx(2 * 0.02 ** 2, rel=0.1)
    s_k = math.sqrt((float(np.var(np.log(m2))) - math.pi ** 2 / 6) / 4)
    assert s_k == pytest.approx(0.6, abs=0.05)
    drop = 1.0 - float(ok.mean())
    assert abs(drop - 0.05) < 4 * math.sqrt(0.05 * 0.95 / ok.size)


def test_stored_fits_and_their_provenance() -> None:
    """Each stored fit names its trials (count, seeds, size, date) and gives a model whose
    per-axis RMS at the reference height is a few cm/s; ``fitted`` refuses a size without a fit,
    naming the fitted ones."""
    assert {192, 512} <= set(PCOC_FITTED)
    for size, d in PCOC_FITTED.items():
        assert d["size_px"] == size and d["trials"] >= 100
        assert f"{size}² px" in d["provenance"] and "seeds" in d["provenance"]
        cfg = LdsConfig.fitted(size)
        assert 0.005 < cfg.fit_sigma_mps < 0.05 and cfg.error_max_mps == math.inf
        assert cfg.min_altitude_m == pytest.approx(3.6)
    with pytest.raises(KeyError, match="fitted sizes"):
        LdsConfig.fitted(333)


def test_monte_carlo_campaigns_select_the_fitted_model() -> None:
    """``lds_model: fitted`` in a campaign file is accepted (anything else is refused, named),
    and the run's vehicle then carries the 512² fit with the scenario's safe-spot settings."""
    from groundops.montecarlo._campaign import Campaign, use_fitted_lds
    from groundops.montecarlo.errors import CampaignError
    from onboard_sim.terrain import default_site, flat_terrain

    assert Campaign.from_mapping({"lds_model": "fitted"}).lds_model == "fitted"
    assert Campaign().lds_model == "default"
    with pytest.raises(CampaignError, match="lds_model"):
        Campaign.from_mapping({"lds_model": "perfect"})
    terr = flat_terrain(default_site())
    old = LdsConfig(safe_spot_offset_en_m=(3.0, 4.0))
    veh = SimpleNamespace(camera=DescentCamera(old, terr, np.random.default_rng(0)),
                          config=VehicleConfig(terrain_seed=None, lds=old), terrain=terr)
    use_fitted_lds(SimpleNamespace(vehicle=veh), np.random.default_rng(1))
    cfg = veh.camera.config
    assert cfg.fit_sigma_mps == PCOC_FITTED[512]["sigma_ref_mps"]
    assert cfg.safe_spot_offset_en_m == (3.0, 4.0) and veh.config.lds is cfg
    with pytest.raises(CampaignError, match="measurement model"):
        use_fitted_lds(SimpleNamespace(vehicle=SimpleNamespace(camera=None)),
                       np.random.default_rng(1))
