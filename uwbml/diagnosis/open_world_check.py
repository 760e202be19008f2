"""Checking a diagnosis report against the truth of an open-world case (:func:`check_case`).

``final_ok``: final RMSE <= ``tol`` x reference.  ``matched`` (per component): some step
names it with the expected ``explained`` label, or is ``"ambiguous"`` and names it itself
or through one of its ``alternatives``; a hypothesis names a component when its
``(mechanism, scope)`` is accepted (and, for a component that lists covariates, one of
them is among the hypothesis's; a joint hypothesis ``"scale + offset"`` /
``"anchor_id + region"`` names what any of its parts names).  ``wrong``: steps labelled
``"library"`` with a part that names no component and is no background step.
``ok = final_ok and all(matched) and not wrong``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from ..errors import InvalidValueError
from .open_world_core import OpenWorldCase, TruthComponent

__all__ = ["check_case", "summarize_steps"]


def _pairs(hyp: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The (mechanism, scope) pairs of a hypothesis.

    A joint hypothesis written ``mechanism="scale + offset", scope="anchor_id + region"``
    gives one pair per part (a single scope is shared by every part).
    """
    mechs = [m.strip() for m in str(hyp.get("mechanism")).split("+")]
    scopes = [c.strip() for c in str(hyp.get("scope")).split("+")]
    if len(scopes) == 1:
        scopes = scopes * len(mechs)
    if len(scopes) != len(mechs):
        return [(m, c) for m in mechs for c in scopes]
    return list(zip(mechs, scopes, strict=True))


def _names(
    comp: TruthComponent, hyp: Mapping[str, Any], pair: tuple[str, str] | None = None
) -> bool:
    """Whether a hypothesis (a step or an alternative; or one ``pair`` of it) names ``comp``."""
    if not any(p in comp.accept for p in ([pair] if pair else _pairs(hyp))):
        return False
    if not comp.covariates:
        return True
    covs = [str(c) for c in (hyp.get("covariates") or [])]
    return any(want in c for want in comp.covariates for c in covs)


def _step_text(step: Mapping[str, Any]) -> str:
    mech = step.get("mechanism", step.get("effect", "?"))
    covs = ",".join(map(str, step.get("covariates") or []))
    text = f"{mech}/{step.get('scope', '?')}[{covs}]:{step.get('explained', '?')}"
    alts = step.get("alternatives") or []
    if alts:
        text += " (alt " + ", ".join(f"{a.get('mechanism')}/{a.get('scope')}" for a in alts) + ")"
    return text


def summarize_steps(rep: Mapping[str, Any]) -> list[str]:
    """One ``mechanism/scope[covariates]:explained (alt ...)`` string per step of a report."""
    return [_step_text(s) for s in rep.get("steps") or []]


def check_case(
    rep: Mapping[str, Any],
    case: OpenWorldCase,
    *,
    tol: float = 1.3,
    reference_m: float | None = None,
    background: Iterable[Mapping[str, Any]] = (),
) -> dict[str, Any]:
    """Compare a diagnosis report with a case's truth.

    Parameters
    ----------
    rep : dict
        ``diagnose(case.frame, ...)``: ``final.rmse_m`` and ``steps`` (each with
        ``mechanism``, ``scope``, ``covariates``, ``explained``, ``alternatives``).
    case : OpenWorldCase
    tol : float, default 1.3
        Largest accepted ratio of the final RMSE to the reference.
    reference_m : float, optional
        The reference when ``case.noise_m`` is NaN (real data: the loop's final RMSE on
        the clean frame), m.
    background : iterable of dict, default ()
        Steps that are not wrong answers although no component accepts them (for real
        data: the clean frame's report steps; compared by (mechanism, scope)).

    Returns
    -------
    dict
        ``ok`` (``final_ok and all(matched) and not wrong``); ``final_ok``; ``final_m``,
        ``reference_m``, ``ratio``, ``tol``; ``matched`` (one bool per component: some step
        with the component's expected ``explained`` label names it, or an ``"ambiguous"``
        step names it itself or through one of its ``alternatives``; "names" = its
        (mechanism, scope) is accepted and, where the component lists covariates, one of
        them appears in the step's; a joint hypothesis ``"scale + offset"`` /
        ``"anchor_id + region"`` names what any of its parts names); ``matched_step`` (index
        of that step or None);
        ``wrong`` (texts of the steps labelled ``"library"`` with a part that names no
        component and is not background: a wrong claimed explanation); ``steps`` (:func:`summarize_steps`);
        ``message`` (all of it in one line, for assertion messages).

    Raises
    ------
    ValueError
        No finite reference (a real case without ``reference_m``).
    """
    ref = case.noise_m if np.isfinite(case.noise_m) else reference_m
    if ref is None or not np.isfinite(ref) or ref <= 0:
        raise InvalidValueError(
            f"{case.name}: no reference RMSE; noise_m is {case.noise_m} so pass reference_m "
            "(the loop's final RMSE on the clean frame, real_frame())"
        )
    final = float(rep["final"]["rmse_m"])
    steps = list(rep.get("steps") or [])
    matched_step: list[int | None] = []
    for comp in case.components:
        hit = None
        for i, s in enumerate(steps):
            ex = s.get("explained")
            alts = s.get("alternatives") or []
            if (ex == comp.explained and _names(comp, s)) or (
                ex == "ambiguous" and (_names(comp, s) or any(_names(comp, a) for a in alts))
            ):
                hit = i
                break
        matched_step.append(hit)
    bg = {p for s in background for p in _pairs(s)}
    wrong = [
        _step_text(s)
        for s in steps
        if s.get("explained") == "library"
        and any(
            p not in bg and not any(_names(c, s, p) for c in case.components) for p in _pairs(s)
        )
    ]
    ratio = final / float(ref)
    final_ok = bool(ratio <= tol)
    matched = [m is not None for m in matched_step]
    ok = final_ok and all(matched) and not wrong
    comps = (
        "; ".join(
            f"[{'found' if m else 'MISSED'}] {c.description} (rms {c.amplitude_m:.3f} m, accept "
            f"{', '.join('/'.join(p) for p in c.accept)}: {c.explained})"
            for c, m in zip(case.components, matched, strict=True)
        )
        or "none (null case)"
    )
    text = summarize_steps(rep)
    message = (
        f"{case.name}: final {final:.4f} m vs reference {ref:.4f} m (x{ratio:.2f}, tol x{tol}"
        f"{'' if final_ok else ', TOO HIGH'}); baseline {rep.get('baseline', {}).get('rmse_m', math.nan):.4f} m; "
        f"verdict {rep.get('verdict', '?')}; steps: {text or 'none'}; components: {comps}"
        + (f"; WRONG library claims: {wrong}" if wrong else "")
        + f"; case: {case.description}"
    )
    return {
        "ok": bool(ok),
        "final_ok": final_ok,
        "final_m": final,
        "reference_m": float(ref),
        "ratio": ratio,
        "tol": tol,
        "matched": matched,
        "matched_step": matched_step,
        "wrong": wrong,
        "steps": text,
        "message": message,
    }
