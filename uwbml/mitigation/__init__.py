"""Using labels and predictions to correct ranges and positions; calibration.

* :mod:`.calibration` -- range calibration (P2's linear model, ...);
* :mod:`.nlos` -- NLOS mitigation in the localization step (P4 Algorithm 1, LOS-only, Chen 1999);
* :mod:`.self_learning` -- :class:`~.self_learning.SelfLearningNlos`, P4's deployment workflow
  (self-labelled initial phase, then constant-cost classification and mitigation).
"""

__all__: list[str] = []
