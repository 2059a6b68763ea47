"""Clustering of the antecedent samples: K-means, fuzzy C-means and SKFCM (paper section 3.1).

The scheduler of the fuzzy multi-model needs one centre ``c_l`` and one width ``s_l`` per rule,
and the number of rules. This package finds them from the antecedent samples ``Z``, one module
per step:

- :func:`kmeans` (``kmeans.py``) — Lloyd's algorithm from given centres (eqs 14–15).
- :func:`fcm` (``fcm.py``) — fuzzy C-means (eqs 16–18), from given centres or from a random
  membership matrix (the classic FCM the paper criticises); :func:`fcm_membership` (eq 17) and
  :func:`fuzzy_widths`.
- :func:`satisfactory_candidates` (``candidates.py``) — the weighted farthest-point candidate
  search of the satisfactory FCM (Table 1, step 2).
- :class:`SatisfactoryFCM` (``candidates.py``) — candidates, then FCM.
- :class:`SKFCM` (``skfcm.py``) — candidates, K-means refinement, FCM, and growth of the rule
  count (Table 1, steps 2–3; SPEC §3).

The kernels they share (``_kernels.py``) and their input checks (``_checks.py``) are private.

Everything runs in torch, vectorised over samples, in the dtype and on the device of ``Z``, with
O(N·c) memory (no N×N matrix). Nothing is random unless ``fcm`` is asked for a random initial
membership through ``random_state``.

Shape:
    - ``Z``: ``(N, d)`` antecedent samples, one row per time step (the estimators expect them
      standardised, e.g. with training statistics).
    - centres: ``(c, d)``; memberships: ``(N, c)`` with rows summing to 1; widths: ``(c,)``.
"""

from .candidates import CandidateResult, SatisfactoryFCM, satisfactory_candidates
from .fcm import FCMResult, fcm, fcm_membership, fuzzy_widths
from .kmeans import EMPTY_CLUSTER_STRATEGIES, KMeansResult, kmeans
from .skfcm import CRITERIA, SKFCM, STOP_RULES, StopRule

__all__ = [
    "CRITERIA",
    "EMPTY_CLUSTER_STRATEGIES",
    "SKFCM",
    "STOP_RULES",
    "CandidateResult",
    "FCMResult",
    "KMeansResult",
    "SatisfactoryFCM",
    "StopRule",
    "fcm",
    "fcm_membership",
    "fuzzy_widths",
    "kmeans",
    "satisfactory_candidates",
]
