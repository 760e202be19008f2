"""Tests of the Hanyang 2025 dynamic-run comparison (epochs, flags, metrics, real data)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from conftest import require_data

from uwbml.evaluation.hanyang_dynamic import (
    choose_dims,
    form_epochs,
    hanyang_dynamic_comparison,
    position_metrics,
    power_nlos_flag,
    truth_at,
)

# ---- epoch formation on a hand-made schedule -------------------------------------
# anchor 0 (reference) ranges at 0.0, 0.1, 0.2, 0.3; anchor 1 a few ms later in every
# cycle; anchor 2 misses the cycle at 0.2 (its nearest range, at 0.108 or 0.31, is
# more than 0.05 s away); anchor 1 also has an extra range far from any epoch.
TIMES = np.array([0.000, 0.003, 0.006, 0.100, 0.103, 0.106, 0.200, 0.203, 0.300, 0.302, 0.31, 0.9])
ANCHOR = np.array([0, 1, 2, 0, 1, 2, 0, 1, 0, 1, 2, 1])


def test_epochs_known_schedule() -> None:
    perm = np.random.default_rng(0).permutation(len(TIMES))  # input order must not matter
    ep = form_epochs(TIMES[perm], ANCHOR[perm], 3, reference=0)
    inv = np.argsort(perm)  # original row i sits at perm position inv[i]
    expected = inv[np.array([[0, 1, 2], [3, 4, 5], [8, 9, 10]])]
    np.testing.assert_array_equal(ep.rows, expected)
    np.testing.assert_allclose(ep.time_s, [0.0, 0.1, 0.3])
    assert ep.n_candidates == 4
    assert ep.n_dropped_stale == 1
    np.testing.assert_array_equal(ep.stale_by_anchor, [0, 0, 1])


def test_epochs_default_reference_and_tolerance() -> None:
    ep = form_epochs(TIMES, ANCHOR, 3)
    assert ep.reference == 1  # anchor 1 has the most ranges (5)
    # its range at 0.9 has no partner within 0.05 s; the one at 0.203 lacks anchor 2
    assert ep.n_candidates == 5 and ep.n_dropped_stale == 2
    wide = form_epochs(TIMES, ANCHOR, 3, reference=0, max_dt_s=0.2)
    assert wide.n_dropped_stale == 0 and len(wide.time_s) == 4


def test_epochs_errors() -> None:
    with pytest.raises(ValueError, match="equal length"):
        form_epochs([0.0, 1.0], [0], 1)
    with pytest.raises(ValueError, match="anchor_index must hold integers"):
        form_epochs([0.0, 1.0], [0, 3], 2)
    with pytest.raises(ValueError, match="max_dt_s"):
        form_epochs([0.0], [0], 1, max_dt_s=0.0)
    with pytest.raises(ValueError, match="reference"):
        form_epochs([0.0], [0], 1, reference=2)
    with pytest.raises(ValueError, match="finite"):
        form_epochs([np.nan], [0], 1)


# ---- flags, dims, metrics ------------------------------------------------------------
def test_power_flag() -> None:
    rx = np.array([-80.0, -80.0, -80.0, np.nan])
    fp = np.array([-85.0, -86.5, -95.0, -90.0])
    np.testing.assert_array_equal(power_nlos_flag(rx, fp), [False, True, True, False])
    np.testing.assert_array_equal(power_nlos_flag(rx, fp, 10.0), [False, False, True, False])


def test_choose_dims() -> None:
    flat = [[0, 0, 1.0], [5, 0, 1.0], [5, 5, 1.01], [0, 5, 1.0]]
    assert choose_dims(flat) == 2
    hanyang = [[0.69, 0.87, 0.5], [2.5775, 0.87, 1.97], [2.5775, -0.87, 1.97], [2.5775, -0.87, 0.5]]
    assert choose_dims(hanyang) == 3
    with pytest.raises(ValueError, match="shape"):
        choose_dims([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])


def test_position_metrics_closed_form() -> None:
    truth = np.zeros((4, 3))
    est = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [np.nan, 0, 0], [0.0, 0.0, 0.0]])
    m = position_metrics(est, truth, 3)
    # errors 5, 1, 0 (one failed row): rmse sqrt(26/3), horizontal sqrt(25/3)
    np.testing.assert_allclose(m["rmse_m"], np.sqrt(26 / 3), rtol=1e-12)
    np.testing.assert_allclose(m["rmse_h_m"], np.sqrt(25 / 3), rtol=1e-12)
    np.testing.assert_allclose(m["mean_m"], 2.0, rtol=1e-12)
    assert m["n_epochs"] == 3 and m["n_failed"] == 1


def test_absent_data_returns_empty(tmp_path: Path) -> None:
    with pytest.warns(UserWarning, match="not found"):
        assert hanyang_dynamic_comparison(tmp_path) == []


# ---- the shared measured data -----------------------------------------------------------
def _dataset() -> Path:
    require_data("hanyang2025", "Dynamic_measurements", what="hanyang2025 dynamic runs")
    return require_data("hanyang2025")


@pytest.fixture(scope="module")
def quick_rows() -> tuple[list[dict], float]:
    _dataset()
    t0 = time.perf_counter()
    rows = hanyang_dynamic_comparison(quick=True)
    return rows, time.perf_counter() - t0


def test_truth_matches_importer_frame() -> None:
    from uwbml.io.importers.hanyang2025 import read_hanyang2025_dynamic

    path = _dataset()
    res = read_hanyang2025_dynamic(path)
    run = "LOS/Trajectory_A/Case_1"
    rows = res.frame[res.frame["session"] == f"dynamic/{run}"]
    got = truth_at(path / "Dynamic_measurements" / run, res.counts["frames"][run], rows["time_s"])
    want = rows[["tag_x_m", "tag_y_m", "tag_z_m"]].to_numpy()
    np.testing.assert_allclose(got, want, atol=1e-9)  # one truth for every method


def test_quick_comparison_on_real_data(quick_rows) -> None:
    rows, seconds = quick_rows
    assert seconds < 20.0
    dyn = _dataset() / "Dynamic_measurements"
    runs = sorted(p.relative_to(dyn).as_posix() for p in dyn.glob("*/Trajectory_*/Case_*"))
    by = {(r["run"], r["method"]): r for r in rows}
    assert sorted({r["run"] for r in rows}) == runs
    for run in runs:
        ours = by[(run, "none")]
        assert ours["dims"] == 3 and ours["n_epochs"] > 100
        assert np.isfinite(ours["rmse_m"]) and np.isfinite(ours["peb_m"])
        for name in ("LS", "ESKF"):
            if not (dyn / run / f"{name}.csv").is_file():
                continue
            theirs = by[(run, name)]
            assert theirs["author_dims"] == 3  # the authors solve in 3-D: compare in 3-D
            assert np.isfinite(theirs["rmse_m"]) and theirs["n_epochs"] > 100
            # Frame / time sanity, not a ranking (which estimator wins is reported, not
            # asserted): the geometry (four anchors within ~5 m, tag up to ~50 m away)
            # puts every sane estimator at 0.5-4 m RMSE (full runs: ours 1.1-3.3 m, LS
            # 1.0-5.5 m, ESKF 1.0-1.5 m), while a wrong frame, time offset or anchor
            # order gives tens of metres.
            assert ours["rmse_m"] < 10.0 and theirs["rmse_m"] < 10.0, (run, name, ours["rmse_m"], theirs["rmse_m"])


# ---- the registered experiment (uwbml.experiments.hanyang_dynamic) ----------------------
def test_experiment_without_data_writes_an_empty_report(tmp_path: Path) -> None:
    import json

    from uwbml.experiments import run_experiment

    with pytest.warns(UserWarning, match="not found"):
        path = run_experiment("hanyang_dynamic", tmp_path / "o", config={"data_root": str(tmp_path)}, quick=True)
    assert json.loads(path.read_text())["rows"] == []
    assert "No rows" in (tmp_path / "o" / "report.md").read_text()


def test_experiment_markdown_has_one_line_per_row(quick_rows) -> None:
    from uwbml.experiments.hanyang_dynamic import markdown, summary

    rows, _ = quick_rows
    lines = [line for line in markdown({"rows": rows}).splitlines() if line.startswith("| ")]
    assert len(lines) == 1 + len(rows)  # the header, then one per (run, method)
    assert summary({"rows": rows})["rmse_m"]["LOS/Trajectory_A/Case_1"]["none"] == rows[0]["rmse_m"]
