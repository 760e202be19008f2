"""The vectorised CIR features of issue 18 against verbatim copies of the code they replace.

``tests/_legacy_features.py`` holds the functions of commit 41ebd01 unchanged.  The fast code
computes the same expressions on the same arrays (windowed sums still run over full-width
rows, the medians are exact order statistics, the peaks follow the same rules), so every
comparison here is bit for bit: ``assert_array_equal`` with NaN equal to NaN, and the sign of
zeros checked for the float64 features.  No tolerance is needed and none is used.

Cases: random complex / real / energy CIRs (TDSR's 61 ps period makes the 2 ns peak
separation bind), quantised CIRs with plateaus, all-zero CIRs, TOAs at the first and last
sample, magnitude-only complex rows (``cir_im`` null), simulated rows of every chip, rows
with NaN samples / missing buffers / bad ``fp_index`` for the row checks, and NaN / missing
diagnostic registers.
"""

from __future__ import annotations

import _legacy_features as legacy
import numpy as np
import pandas as pd
import pytest

from uwbml.features import cir, cir_kernels, cir_windows, diagnostics
from uwbml.features.representation import make_representation
from uwbml.models.predictor import cir_row_status, represent

DEVICES = ("dw1000", "dw3000", "3db", "tdsr")


def assert_same(new, old, what=""):
    """Bit-identical arrays (or dicts of arrays): values, NaNs, dtypes and the sign of zeros."""
    if isinstance(old, dict):
        assert set(new) == set(old), what
        for k in old:
            assert_same(new[k], old[k], f"{what}[{k}]")
        return
    if isinstance(old, tuple):
        assert len(new) == len(old), what
        for i, (a, b) in enumerate(zip(new, old, strict=True)):
            assert_same(a, b, f"{what}[{i}]")
        return
    new, old = np.asarray(new), np.asarray(old)
    assert new.dtype == old.dtype and new.shape == old.shape, what
    np.testing.assert_array_equal(new, old, err_msg=what)
    if old.dtype.kind == "f":
        np.testing.assert_array_equal(np.signbit(new), np.signbit(old), err_msg=f"{what} (sign of zero)")


# ---- the array functions ------------------------------------------------------------------
def _random_cases():
    rng = np.random.default_rng(18)
    n = 150
    cplx = rng.normal(size=(n, 1016)) + 1j * rng.normal(size=(n, 1016))
    cplx *= rng.lognormal(0.0, 2.0, (n, 1))
    cplx[:, 740:760] *= 30.0  # a first path above the noise
    toa = rng.uniform(0, 1015, n)
    toa[:3] = [0.0, 1015.0, 1014.999]  # the edges of the buffer
    tdsr = rng.normal(size=(60, 1632)) * np.exp(-np.arange(1632) / 900.0)
    energy = np.round(np.abs(rng.normal(size=(80, 256))) * 2) / 2  # quantised: plateaus and ties
    plateau = np.round(np.abs(rng.normal(size=(60, 300))) * 3)  # plateaus at 0.25 ns: the 2 ns rule binds
    zeros = np.zeros((4, 64))
    return [
        ("complex DW1000", cplx, 1.0016025641, toa, "amplitude"),
        ("TDSR real", tdsr, 0.061, rng.uniform(0, 1631, 60), "amplitude"),
        ("3db energy", energy, 1.0, rng.uniform(0, 255, 80), "energy"),
        ("plateaus", plateau, 0.25, rng.uniform(0, 299, 60), "amplitude"),
        ("all zero", zeros, 1.0, np.array([0.0, 1.5, 31.0, 63.0]), "amplitude"),
    ]


@pytest.mark.parametrize("case", _random_cases(), ids=lambda c: c[0])
def test_p4_features_statistics_and_peaks_are_bit_identical(case, monkeypatch):
    name, x, period, toa, kind = case
    old_p4 = legacy.p4_features(x, period, toa, kind=kind)
    old_stats = legacy.cir_statistics(x, period, toa, kind=kind)
    old_peaks = legacy.significant_peaks(x, period, kind=kind)
    assert_same(cir.p4_features(x, period, toa, kind=kind), old_p4, name)
    assert_same(cir.cir_statistics(x, period, toa, kind=kind), old_stats, name)
    assert_same(cir.significant_peaks(x, period, kind=kind), old_peaks, name)
    # chunks of a few rows (windows of different widths, the last chunk short) change nothing
    monkeypatch.setattr(cir_kernels, "CHUNK_ROWS", 7)
    assert_same(cir.p4_features(x, period, toa, kind=kind), old_p4, f"{name}, chunks of 7")
    assert_same(cir.significant_peaks(x, period, kind=kind), old_peaks, f"{name}, chunks of 7")


def test_peak_rule_parameters_are_bit_identical():
    x = np.abs(np.random.default_rng(3).normal(size=(40, 400)))
    toa = np.full(40, 50.5)
    for kw in ({"rel_height": 0.0}, {"rel_height": 0.9}, {"min_separation_ns": 0.0}, {"min_separation_ns": 7.3}):
        assert_same(cir.cir_statistics(x, 0.5, toa, **kw), legacy.cir_statistics(x, 0.5, toa, **kw), str(kw))
    for kw in ({"first_path_samples": 1}, {"first_path_samples": 40}, {"rise_fraction": 1.0}):
        assert_same(cir.p4_features(x, 0.5, toa, **kw), legacy.p4_features(x, 0.5, toa, **kw), str(kw))


@pytest.mark.parametrize(("taps", "period"), [(1016, 1.0016025641), (256, 1.0), (1632, 0.061), (599, 1.0), (600, 1.0)])
def test_noise_floor_is_bit_identical(taps, period):
    rng = np.random.default_rng(taps)
    n = 120
    p = rng.exponential(size=(n, taps)) * rng.lognormal(0.0, 3.0, (n, 1))
    p[:, taps // 2 :] += 50.0 * rng.exponential(size=(n, taps - taps // 2))  # paths after the noise region
    p[::9, 5] = 1e6  # a stray path in the noise region
    fp = rng.uniform(0, taps - 1, n)
    fp[:2] = [0.0, taps - 1.0]
    ties = np.round(p)  # integer powers: equal samples around the median
    with_nan = ties.copy()
    with_nan[::7, ::5] = np.nan  # nanmedian skips them
    for what, x, kw in [("float64", p, {}), ("float32", p.astype(np.float32), {}), ("ties", ties, {}),
                        ("NaN samples", with_nan, {}), ("ints", ties.astype(np.int64), {}),
                        ("no guard", p, {"guard_ns": 0.0, "min_noise_ns": 0.0}), ("long guard", p, {"guard_ns": 500.0})]:
        assert_same(cir_windows.noise_floor(x, fp, period, **kw), legacy.noise_floor(x, fp, period, **kw), what)
    zero = np.zeros((3, taps))
    assert_same(cir_windows.noise_floor(zero, fp[:3], period), legacy.noise_floor(zero, fp[:3], period), "zeros")


# ---- data-contract frames -------------------------------------------------------------------
@pytest.fixture(scope="module")
def frames() -> dict[str, pd.DataFrame]:
    from uwbml.sim.testing import line_frame

    conds = ("los", "los", "drywall", "concrete", "human", "metal")
    out = {d: line_frame(d, 90, 11, conditions=conds, n_sessions=3) for d in DEVICES}
    # DW1000 rows stored as magnitudes (eWINE style: |h| in cir_re, cir_im null), mixed with complex rows
    mag = out["dw1000"].iloc[:30].copy()
    mag["cir_re"] = [np.hypot(r, i).astype(np.float32) for r, i in zip(mag["cir_re"], mag["cir_im"], strict=True)]
    mag["cir_im"] = None
    out["magnitude_only"] = pd.concat([mag, out["dw1000"].iloc[30:]], ignore_index=True)
    # a CIR of zeros and TOAs on the first and last sample
    edge = out["dw1000"].iloc[:6].copy().reset_index(drop=True)
    edge.at[0, "cir_re"] = np.zeros(1016, np.float32)
    edge.at[0, "cir_im"] = np.zeros(1016, np.float32)
    edge["fp_index"] = [0.0, 1015.0, 0.0, 1015.0, 1014.5, 0.5]
    out["edges"] = edge
    out["mixed"] = pd.concat([out[d].iloc[:25] for d in DEVICES], ignore_index=True).iloc[::-1].reset_index(drop=True)
    return out


CASES = (*DEVICES, "magnitude_only", "edges", "mixed")


@pytest.mark.parametrize("chunk", [cir_kernels.CHUNK_ROWS, 7])
@pytest.mark.parametrize("case", CASES)
def test_p4_and_extended_representations_are_bit_identical(frames, case, chunk, monkeypatch):
    monkeypatch.setattr(cir_kernels, "CHUNK_ROWS", chunk)  # 7: many chunks, buffers reused across them
    df = frames[case]
    assert_same(make_representation("p4_features").transform(df), legacy.p4_transform(df), case)
    assert_same(make_representation("extended_features").transform(df), legacy.extended_transform(df), case)


@pytest.mark.parametrize("chunk", [cir_kernels.CHUNK_ROWS, 7])
@pytest.mark.parametrize("case", CASES)
def test_windows_and_agnostic_power_are_bit_identical(frames, case, chunk, monkeypatch):
    monkeypatch.setattr(cir_kernels, "CHUNK_ROWS", chunk)
    df = frames[case]
    assert_same(cir_windows.toa_window(df), legacy.toa_window(df), case)
    assert_same(cir_windows.toa_window(df, 5, 50, 0.5), legacy.toa_window(df, 5, 50, 0.5), case)
    for kw in ({}, {"guard_ns": 5.0}):
        assert_same(cir_windows.agnostic_power(df, 30, 100, **kw), legacy.agnostic_power(df, 30, 100, **kw), case)
    for dev, _, pos in legacy.device_groups(df):
        assert_same(cir_windows.cir_amplitude(df, pos, dev), legacy.cir_amplitude(df, pos, dev), f"{case} {dev.id}")
    assert [(d.id, p, pos.tolist()) for d, p, pos in cir_windows.device_groups(df)] == [
        (d.id, p, pos.tolist()) for d, p, pos in legacy.device_groups(df)]


def _with(buffer, i: int, value: float) -> np.ndarray:
    x = np.array(buffer)
    x[i] = value
    return x


def _bad_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Rows of every kind cir_row_status names, among good ones."""
    bad = df.iloc[:12].copy().reset_index(drop=True)
    bad.at[0, "cir_re"] = None  # missing_cir
    bad.at[1, "cir_re"] = _with(bad.at[1, "cir_re"], 100, np.nan)  # invalid_cir
    bad.at[2, "cir_im"] = _with(bad.at[2, "cir_im"], 7, np.inf)  # invalid_cir (imaginary part)
    bad.at[3, "cir_im"] = np.asarray(bad.at[3, "cir_im"])[:-1]  # invalid_cir: lengths differ
    bad.at[4, "cir_im"] = None  # missing_cir: complex chip, cir_re has negative samples
    bad.at[5, "cir_im"] = None
    bad.at[5, "cir_re"] = np.abs(bad.at[5, "cir_re"])  # ok: a magnitude-only row
    bad.at[6, "fp_index"] = np.nan  # missing_fp_index
    bad.at[7, "fp_index"] = 1016.0  # fp_index_out_of_range
    bad.at[8, "cir_period_ns"] = -1.0  # invalid_cir
    bad.at[9, "cir_re"] = np.zeros(0, np.float32)  # invalid_cir: empty buffer
    bad.at[10, "cir_re"] = np.asarray(bad.at[10, "cir_re"])[:992]  # a shorter buffer (PRF 16): its own block
    bad.at[10, "cir_im"] = np.asarray(bad.at[10, "cir_im"])[:992]
    return pd.concat([bad, df.iloc[12:]], ignore_index=True)


def test_row_checks_and_the_represent_path_are_bit_identical(frames):
    df = pd.concat([_bad_rows(frames["dw1000"]), frames["3db"].iloc[:10], frames["tdsr"].iloc[:10]], ignore_index=True)
    status = cir_row_status(df)
    assert_same(status.astype(str), legacy.cir_row_status(df).astype(str))
    assert {"missing_cir", "invalid_cir", "missing_fp_index", "fp_index_out_of_range", "ok"} <= set(status)
    for name in ("p4_features", "extended_features", "naive_window", "agnostic_features"):
        rep = make_representation(name).fit(df[status == "ok"])
        X, st = represent(rep, df)
        ok = st == "ok"
        assert_same(st, status, name)  # no row fails in the representation
        assert_same(X[ok], rep.transform(df[ok]), name)
        assert np.isnan(X[~ok]).all()
    ok = status == "ok"
    assert_same(represent(make_representation("extended_features"), df)[0][ok], legacy.extended_transform(df[ok]))


def _nan_diag(diag):
    """Every fifth row without a diag map, every third with NaN registers (the CIR fills them in)."""
    out = []
    for i, d in enumerate(diag):
        items = list(d.items()) if isinstance(d, dict) else list(d) if d is not None else None
        out.append(None if i % 5 == 0 or items is None else [(k, np.nan if i % 3 == 0 else v) for k, v in items])
    return out


def test_diagnostic_registers_read_off_the_cir_are_bit_identical(frames, monkeypatch):
    df = pd.concat([frames["dw3000"], frames["dw1000"].iloc[:20], frames["3db"].iloc[:5]], ignore_index=True)
    df.at[3, "fp_index"] = np.nan  # no first path: NaN registers
    df.at[4, "cir_im"] = None
    regs = ["fp_ampl1", "fp_ampl2", "fp_ampl3", "noise_std"]
    assert_same(diagnostics._from_cir(df, regs), legacy._from_cir(df, regs))
    short = df.copy()
    short.at[5, "cir_im"] = np.asarray(short.at[5, "cir_im"])[:-3]  # numpy's stacking error, as before
    for fn in (diagnostics._from_cir, legacy._from_cir):
        with pytest.raises(ValueError, match="same shape"):
            fn(short, regs)
    df["diag"] = _nan_diag(df["diag"])
    rep = make_representation("diagnostic_features").fit(frames["dw1000"])
    new = rep.transform_status(df)
    monkeypatch.setattr(diagnostics, "_from_cir", legacy._from_cir)
    old = rep.transform_status(df)
    assert_same(new[0], old[0])
    assert_same(new[1].astype(str), old[1].astype(str))
    assert (new[1] == "ok").any() and (new[1] == "missing_diagnostics").any()


def test_the_documented_array_recipe_gives_the_extended_features(frames):
    """docs/models.md tells a device without pandas how to compute ``extended_features`` from the
    CIR arrays (the ONNX graphs take that matrix): the recipe gives the representation's bits."""
    for dev in DEVICES:
        df = frames[dev]
        re = np.stack(df["cir_re"].to_numpy()).astype(np.float64)
        complex_chip = dev in ("dw1000", "dw3000")
        cir_ = re + 1j * np.stack(df["cir_im"].to_numpy()).astype(np.float64) if complex_chip else re
        kind = "energy" if dev == "3db" else "amplitude"
        # the representation groups rows by the period rounded to 1e-9 ns (the float32 column's noise)
        period = float(np.round(df["cir_period_ns"].to_numpy(dtype=float)[0], 9))
        fp = df["fp_index"].to_numpy(dtype=float)
        f = cir.p4_features(cir_, period, fp, kind=kind)
        f["first_last_ns"] = cir.cir_statistics(cir_, period, fp, kind=kind)["first_last_ns"]
        p = np.abs(cir_) ** 2 if kind == "amplitude" else np.abs(cir_)
        noise = cir_windows.noise_floor(p, fp, period)
        after = np.arange(p.shape[1])[None, :] >= np.floor(fp)[:, None]
        excess = np.where(after, p / noise[:, None] - 1.0, 0.0).sum(axis=1)
        f["noise_energy_db"] = 10.0 * np.log10(np.maximum(excess, 1.0))
        rep = make_representation("extended_features")
        X = np.column_stack([f[k] for k in rep.feature_names]).astype(np.float32)
        X = np.nan_to_num(X, nan=0.0, posinf=0.0, neginf=0.0)
        assert_same(X, rep.transform(df), dev)
