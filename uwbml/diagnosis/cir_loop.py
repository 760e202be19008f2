"""The CIR-level loop: find what tells simulated CIRs from measured ones, add the effect, repeat.

Issue 13, item 5.  On the *fit* half of the sessions
(:func:`~uwbml.diagnosis.cir_level.split_sessions`; the held-out half is never
used to choose or fit anything):

1. **test** -- simulate a CIR for every measured row under the current setup,
   compute the interpretable features (:data:`~uwbml.features.cir_shape.CIR_ALL_FEATURES`)
   on both, and run the classifier two-sample test
   (:func:`~uwbml.diagnosis.cir_twosample.classifier_test`: AUC with folds of
   whole sessions, permutation importance of every feature) and the
   per-feature Wasserstein/IQR distances;
2. **trace** -- rank the features by permutation importance (ties within
   ``importance_tol`` -- common when several features separate the sets on their
   own, so that permuting one leaves the AUC at 1 -- by their Wasserstein/IQR)
   and look up, for the ``top_features`` first features that have any, their
   candidate effects in :data:`~uwbml.diagnosis.cir_effects.TRACE_TABLE`;
3. **fit and try** -- fit every such candidate on the fit half
   (:data:`~uwbml.diagnosis.cir_effects.CANDIDATES`: data-driven estimators,
   a matched gain, or a short search) and re-run the test with the candidate
   added, with the same random numbers for every candidate;
4. **add** the best candidate: the lowest fit-half AUC; within ``auc_tol`` of
   each other (the AUC is saturated near 1 while several features still
   separate on their own) the lower mean Wasserstein/IQR.  It is added only if
   it beats the current setup by the same rule (AUC lower by more than
   ``auc_tol``, or AUC within ``auc_tol`` and the mean Wasserstein/IQR lower by
   ``distance_gain``) and does not raise the mean Wasserstein/IQR by more than
   ``distance_tol`` (a lower AUC bought by moving the feature distributions
   apart is not a better model); if none does, the candidates of the other
   features are tried (``fallback``), and if none of those does either the
   loop stops;
5. **report** every step on the *held-out* sessions: AUC (session folds, and
   the row-fold AUC for reference), per-feature Wasserstein/IQR, their
   maximum, the top features by permutation importance, what was added,
   which feature it was traced from, and its fitted parameters.

The loop also stops when the goal (AUC <= ``goal_auc`` and every feature's
Wasserstein/IQR <= ``goal_w_iqr``) is met on the fit half, or after
``max_steps``.  Every added effect is a set of :meth:`CirSetup.with_overrides`
keys; their union (``overrides``) reproduces the final setup from the
starting one.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from ..errors import InvalidValueError
from ..features.cir_shape import CIR_ALL_FEATURES, cir_level_features
from ..rng import RNGLike, as_generator
from .cir_effects import CANDIDATES, TRACE_TABLE, CirCandidate, FitContext
from .cir_setup import CirSetup, simulate_matching
from .cir_twosample import classifier_test, wasserstein_table

__all__ = ["run_cir_loop", "sampling_floor", "resolve_overrides", "GOAL_AUC", "GOAL_W_IQR"]

#: issue 13 item 5: the goal on the Kolakowski 2018 held-out sessions
GOAL_AUC = 0.75
GOAL_W_IQR = 0.3


def _json_value(v) -> str:
    if hasattr(v, "model_dump"):
        v = v.model_dump(mode="json")
    return json.dumps(v, sort_keys=True, default=float)


@dataclass
class _Evaluator:
    """Simulate-and-test for one set of measured rows, with fixed random numbers."""

    frame: pd.DataFrame
    features: Sequence[str]
    seed: int
    device_id: str | None
    folds: int
    importance_repeats: int

    def __post_init__(self):
        self.meas = cir_level_features(self.frame)

    def rows(self, setup: CirSetup) -> pd.DataFrame:
        return simulate_matching(self.frame, setup=setup, rng=self.seed)

    def simulate(self, setup: CirSetup) -> pd.DataFrame:
        sim = self.rows(setup)
        out = cir_level_features(sim)
        out["session"] = sim["session"].astype(str).to_numpy() if "session" in sim.columns else "s"
        return out

    def condition_distance(self, sim: pd.DataFrame, features: Sequence[str]) -> float:
        """Mean over conditions (and ``features``) of the Wasserstein/IQR distances."""
        if "condition" not in self.meas.columns:
            return wasserstein_table(self.meas, sim, features)["distance"]
        d = [wasserstein_table(self.meas[self.meas["condition"] == c], sim[sim["condition"] == c], features)["distance"]
             for c in sorted(set(self.meas["condition"]) & set(sim["condition"]))]
        d = [x for x in d if np.isfinite(x)]
        return float(np.mean(d)) if d else float("nan")

    def assess(self, setup: CirSetup, *, importance: bool, row_folds: bool = False) -> dict[str, Any]:
        sim = self.simulate(setup)
        w = wasserstein_table(self.meas, sim, self.features)
        test = classifier_test(self.meas, sim, self.features, seed=self.seed, folds=self.folds,
                               importance_repeats=self.importance_repeats if importance else 0, row_folds=row_folds)
        norm = w["wasserstein_normalised"]
        finite = [v for v in norm.values() if np.isfinite(v)]
        return {"auc": test["auc"], "auc_rows": test["auc_rows"], "importance": test["importance"],
                "w_iqr": norm, "max_w_iqr": float(max(finite)) if finite else float("nan"),
                "distance": w["distance"], "n_simulated": int(len(sim))}


def resolve_overrides(setup: CirSetup, overrides: Mapping[str, Any], device_id: str | None = None) -> dict[str, Any]:
    """``overrides`` with every ``material.@<label>.<field>`` key resolved to the material the
    label maps to *when the key is applied* (in order, from ``setup``), so that the result can be
    merged with later overrides -- a later ``condition_map`` change included -- in any order."""
    out: dict[str, Any] = {}
    s = setup
    for key, value in overrides.items():
        kind, _, rest = key.partition(".")
        if kind == "material" and rest.startswith("@"):
            name, _, attr = rest.partition(".")
            key = f"material.{s._material_name(name)}.{attr}"
        s = s.with_overrides({key: value}, device_id)
        out.pop(key, None)
        out[key] = value
    return out


def sampling_floor(
    frame: pd.DataFrame,
    setup: CirSetup,
    *,
    features: Sequence[str] = CIR_ALL_FEATURES,
    draws: int = 1,
    rng: RNGLike = 0,
    folds: int = 5,
) -> dict[str, Any]:
    """What a *perfect* simulator would score against these measured rows.

    The measured rows of a session share one static channel, so the measured
    feature distribution is a sample of as many channel realisations as there
    are sessions.  Here the "measurement" is the setup itself: one channel
    draw per session and geometry (:func:`simulate_matching` with
    ``static_sessions``; the buffer position redrawn per frame, as the
    measured ``fp_index`` fractions show) against the usual per-row
    simulation of the same rows.  Their Wasserstein/IQR distances and AUCs are
    the floor the measured-vs-simulated numbers cannot be expected to go
    below with this many sessions, whatever the simulator.

    Returns
    -------
    dict
        ``w_iqr`` (feature -> mean over ``draws``), ``max_w_iqr`` (mean of
        the per-draw maxima), ``auc`` / ``auc_rows`` (means; session and
        random-row folds), ``max_w_iqr_draws``, ``auc_draws``, ``draws``,
        ``n_sessions``.
    """
    gen = as_generator(rng)
    static_setup = setup.with_overrides({"device.toa.first_path_per_frame": True},
                                        str(frame["device"].iloc[0]) if "device" in frame.columns else None)
    ws, mx, aucs, rows = [], [], [], []
    for _ in range(draws):
        seed_a, seed_b = (int(x) for x in gen.integers(2**31 - 1, size=2))
        feats = []
        for sim in (simulate_matching(frame, setup=static_setup, rng=seed_a, static_sessions=True),
                    simulate_matching(frame, setup=setup, rng=seed_b)):
            f = cir_level_features(sim)
            f["session"] = sim["session"].astype(str).to_numpy() if "session" in sim.columns else "s"
            feats.append(f)
        w = wasserstein_table(feats[0], feats[1], features)["wasserstein_normalised"]
        t = classifier_test(feats[0], feats[1], features, seed=seed_a % (2**31 - 1), folds=folds, row_folds=True)
        ws.append(w)
        mx.append(max(v for v in w.values() if np.isfinite(v)))
        aucs.append(t["auc"])
        rows.append(t["auc_rows"])
    return {
        "w_iqr": {f: float(np.nanmean([w[f] for w in ws])) for f in features},
        "max_w_iqr": float(np.mean(mx)),
        "max_w_iqr_draws": [float(x) for x in mx],
        "auc": float(np.mean(aucs)),
        "auc_draws": [float(x) for x in aucs],
        "auc_rows": float(np.mean(rows)),
        "draws": int(draws),
        "n_sessions": int(frame["session"].nunique()) if "session" in frame.columns else 1,
    }


def _ranking(a: Mapping[str, Any], tol: float) -> list[str]:
    """Features by permutation importance, ties (within ``tol``) by Wasserstein/IQR."""
    imp, w = a["importance"], a["w_iqr"]
    feats = list(w)

    def key(f):
        i = imp.get(f, 0.0)
        return (-np.floor(i / tol) if np.isfinite(i) else 0.0, -(w[f] if np.isfinite(w[f]) else -1.0))

    return sorted(feats, key=key)


def _better(a: Mapping[str, Any], b: Mapping[str, Any], auc_tol: float, distance_gain: float) -> bool:
    """Whether assessment ``a`` beats ``b``: lower AUC by more than ``auc_tol``, or an AUC
    within ``auc_tol`` and a mean Wasserstein/IQR lower by a factor ``1 - distance_gain``."""
    if not np.isfinite(a["auc"]):
        return False
    if not np.isfinite(b["auc"]) or a["auc"] < b["auc"] - auc_tol:
        return True
    return a["auc"] <= b["auc"] + auc_tol and a["distance"] < (1.0 - distance_gain) * b["distance"]


def _attempt(pairs, cands, cur: CirSetup, ev: _Evaluator, seed: int, dev_id, tried: list, results: list) -> None:
    """Fit every ``(candidate, traced feature)`` of ``pairs`` on ``ev``'s rows, add it to ``cur``
    and assess it; append a summary to ``tried`` and ``(name, feature, overrides, setup,
    assessment)`` to ``results``."""
    for name, f in pairs:
        ctx = FitContext(frame=ev.frame, features=ev.meas, setup=cur, seed=seed, device_id=dev_id,
                         simulate=ev.simulate, distance=ev.condition_distance, simulate_rows=ev.rows)
        try:
            ov = cands[name].fit(ctx)
        except ValueError as exc:  # the effect needs what these data do not have
            tried.append({"candidate": name, "traced_from": f, "skipped": str(exc)})
            continue
        if not ov or all(_json_value(cur.get(key, dev_id)) == _json_value(v) for key, v in ov.items()):
            tried.append({"candidate": name, "traced_from": f, "skipped": "no change to the current setup"})
            continue
        new = cur.with_overrides(ov, dev_id)
        a = ev.assess(new, importance=False)
        tried.append({"candidate": name, "traced_from": f, "auc_fit": a["auc"], "distance_fit": a["distance"]})
        results.append((name, f, ov, new, a))


def _pick(results: list, current: Mapping[str, Any], auc_tol: float, distance_gain: float, distance_tol: float):
    """The best of ``results`` if it beats ``current`` (:func:`_better`), else None.  A candidate
    that makes the mean Wasserstein/IQR worse by more than ``distance_tol`` (relative) is not
    eligible: a lower AUC bought by moving the feature distributions apart is not a better model."""
    best = None
    for r in results:
        if not r[4]["distance"] <= (1.0 + distance_tol) * current["distance"]:
            continue
        if best is None or _better(r[4], best[4], auc_tol, 0.0):
            best = r
    return best if best is not None and _better(best[4], current, auc_tol, distance_gain) else None


def _goal(a: Mapping[str, Any], goal_auc: float, goal_w_iqr: float) -> bool:
    return bool(np.isfinite(a["auc"]) and a["auc"] <= goal_auc and a["max_w_iqr"] <= goal_w_iqr)


def _record(step: int, added: str, traced_from: str | None, params: Mapping[str, Any], why: str,
            fit: Mapping[str, Any], test: Mapping[str, Any], top: int, tried: list[dict]) -> dict[str, Any]:
    imp = sorted(test["importance"].items(), key=lambda kv: -kv[1])[:top]
    imp_fit = sorted(fit["importance"].items(), key=lambda kv: -kv[1])[:top]
    return {
        "step": step,
        "added": added,
        "traced_from": traced_from,
        "why": why,
        "parameters": dict(params),
        "auc": test["auc"],
        "auc_rows": test["auc_rows"],
        "auc_fit": fit["auc"],
        "w_iqr": dict(test["w_iqr"]),
        "max_w_iqr": test["max_w_iqr"],
        "distance": test["distance"],
        "distance_fit": fit["distance"],
        "top_features": [{"feature": f, "importance": float(v)} for f, v in imp],
        "top_features_fit": [{"feature": f, "importance": float(v)} for f, v in imp_fit],
        "candidates": tried,
    }


def run_cir_loop(
    frame: pd.DataFrame,
    *,
    fit_mask: np.ndarray,
    test_mask: np.ndarray,
    setup: CirSetup | None = None,
    features: Sequence[str] = CIR_ALL_FEATURES,
    candidates: Mapping[str, CirCandidate] | None = None,
    trace: Mapping[str, Sequence[str]] | None = None,
    max_steps: int = 10,
    top_features: int = 3,
    auc_tol: float = 0.005,
    distance_gain: float = 0.02,
    distance_tol: float = 0.1,
    importance_tol: float = 0.005,
    importance_repeats: int = 3,
    folds: int = 5,
    goal_auc: float = GOAL_AUC,
    goal_w_iqr: float = GOAL_W_IQR,
    fallback: bool = True,
    rng: RNGLike = 0,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Run the CIR-level loop (module docstring) from ``setup``.

    Parameters
    ----------
    frame : DataFrame
        Measured data-contract rows with CIRs.
    fit_mask, test_mask : ndarray of bool, shape (len(frame),)
        The fit and held-out rows (whole sessions: :func:`split_sessions`).
    setup : CirSetup, optional
        Starting setup (step 0).
    features : sequence of str
        Features of the two-sample test.
    candidates : mapping name -> CirCandidate, optional
        Default :data:`~uwbml.diagnosis.cir_effects.CANDIDATES`.
    trace : mapping feature -> candidate names, optional
        Default :data:`~uwbml.diagnosis.cir_effects.TRACE_TABLE`.
    max_steps : int
        Most effects added.
    top_features : int
        How many of the top-ranked features (that have candidates) are traced per step.
    auc_tol, distance_gain, distance_tol, importance_tol : float
        Acceptance and ranking tolerances (module docstring).
    importance_repeats, folds : int
        Classifier test settings (:func:`classifier_test`).
    goal_auc, goal_w_iqr : float
    fallback : bool
        When no candidate of the top features is added, try those of every other
        feature before stopping.
    rng : Generator, int or None
    progress : bool or None
        tqdm bar over the steps (None: only on a terminal).

    Returns
    -------
    dict
        ``steps`` (step 0 the start; keys ``step``, ``added``, ``traced_from``,
        ``why``, ``parameters``, ``auc``, ``auc_rows``, ``auc_fit``,
        ``w_iqr``, ``max_w_iqr``, ``distance``, ``distance_fit``,
        ``top_features`` / ``top_features_fit`` (``feature``,
        ``importance``), ``candidates`` tried), ``goal`` (``auc_max``,
        ``w_iqr_max``, ``met`` on the held-out sessions at the last step),
        ``features``, ``overrides`` (all added keys, in order), ``setup``
        (the final :class:`CirSetup`, not JSON-able), ``stop_reason``.

    Raises
    ------
    ValueError
        A mask has no rows or the masks overlap.
    """
    from tqdm.auto import tqdm

    fit_mask, test_mask = np.asarray(fit_mask, bool), np.asarray(test_mask, bool)
    if len(fit_mask) != len(frame) or len(test_mask) != len(frame):
        raise InvalidValueError(f"fit_mask / test_mask must have len(frame) = {len(frame)} entries")
    if not fit_mask.any() or not test_mask.any():
        raise InvalidValueError("run_cir_loop needs rows in both the fit and the held-out half (split_sessions)")
    if (fit_mask & test_mask).any() and not (fit_mask == test_mask).all():
        raise InvalidValueError("fit_mask and test_mask overlap; the held-out sessions must not be used for fitting")
    cands = dict(candidates or CANDIDATES)
    table = dict(trace or TRACE_TABLE)
    unknown = sorted({c for v in table.values() for c in v} - set(cands))
    if unknown:
        raise InvalidValueError(f"trace table names unknown candidate(s) {unknown}; known: {sorted(cands)}")
    seed = int(as_generator(rng).integers(2**31 - 1))
    dev_id = str(frame["device"].iloc[0]) if "device" in frame.columns else None
    setup = setup or CirSetup()
    ev_fit = _Evaluator(frame[fit_mask].reset_index(drop=True), features, seed, dev_id, folds, importance_repeats)
    ev_test = _Evaluator(frame[test_mask].reset_index(drop=True), features, seed + 1, dev_id, folds, importance_repeats)

    cur = setup
    cur_fit = ev_fit.assess(cur, importance=True)
    steps = [_record(0, "start", None, {}, "the starting setup", cur_fit,
                     ev_test.assess(cur, importance=True, row_folds=True), 5, [])]
    overrides: dict[str, Any] = {}
    stop = f"max_steps ({max_steps}) reached"
    bar = tqdm(total=max_steps, desc="CIR loop", disable=None if progress is None else not progress, leave=False)
    for k in range(1, max_steps + 1):
        if _goal(cur_fit, goal_auc, goal_w_iqr):
            stop = "goal met on the fit sessions"
            break
        ranking = _ranking(cur_fit, importance_tol)
        order, seen, traced = [], set(), 0
        for f in ranking:
            names = [c for c in table.get(f, ()) if c not in seen]
            if not table.get(f):
                continue
            order += [(c, f) for c in names]
            seen.update(names)
            traced += 1
            if traced >= top_features:
                break
        tried, results = [], []
        _attempt(order, cands, cur, ev_fit, seed, dev_id, tried, results)
        best = _pick(results, cur_fit, auc_tol, distance_gain, distance_tol)
        if best is None and fallback:  # the top features' candidates do not help: try the others
            rest, named = [], set(seen)
            for f in ranking:
                for c in table.get(f, ()):
                    if c not in named:
                        rest.append((c, f))
                        named.add(c)
            _attempt(rest, cands, cur, ev_fit, seed, dev_id, tried, results)
            best = _pick(results, cur_fit, auc_tol, distance_gain, distance_tol)
        if best is None:
            stop = "no candidate lowers the fit-half AUC (or, at a saturated AUC, the mean Wasserstein/IQR)"
            break
        name, f, ov, new, _ = best
        for key, value in resolve_overrides(cur, ov, dev_id).items():
            overrides.pop(key, None)
            overrides[key] = value
        cur = new
        w_before = cur_fit["w_iqr"].get(f, float("nan"))
        cur_fit = ev_fit.assess(cur, importance=True)
        why = (f"{cands[name].description}; traced from {f} (fit-half Wasserstein/IQR {w_before:.3f} -> "
               f"{cur_fit['w_iqr'].get(f, float('nan')):.3f})")
        steps.append(_record(k, name, f, ov, why, cur_fit, ev_test.assess(cur, importance=True, row_folds=True), 5,
                             tried))
        bar.update(1)
    bar.close()
    last = steps[-1]
    return {
        "steps": steps,
        "goal": {"auc_max": goal_auc, "w_iqr_max": goal_w_iqr,
                 "met": bool(np.isfinite(last["auc"]) and last["auc"] <= goal_auc and last["max_w_iqr"] <= goal_w_iqr)},
        "features": list(features),
        "overrides": overrides,
        "setup": cur,
        "stop_reason": stop,
    }
