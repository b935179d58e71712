"""What a governor tick works with and decides: the margins of one ``(x, v)`` (:class:`Evaluation`), the
tick between proposing and deciding (:class:`Tick`), and its result (:class:`GovernorResult`). The governor
itself is :class:`cerg_gym.governor.Governor`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cerg_gym.info import CergInfo
from cerg_gym.prediction import Trajectory


@dataclass(frozen=True)
class Evaluation:
    """The safety margins of one ``(x, v)``.

    Attributes:
        delta: the composed margin ``Delta`` [rad/s] (the mode's composition).
        delta_hard, delta_soft: the hard and soft margins on the prediction [rad/s].
        delta_energy: ``kappa_E (E_c - W) / E_c`` [rad/s], ``W = V + S`` against the contact energy limit.
            (``delta_soft`` and ``delta_energy`` are ``+inf`` where a mode or a missing surface makes a
            term vacuous.)
        binding: which term sets ``delta``: ``"hard:<component>"`` or ``"soft:<surface>"`` (free motion),
            ``"energy"`` (contact, ``E_max`` the limit) or ``"energy:<component>"`` (contact, the limit set
            by that hard component).
        energy: ``V(x, v)`` [J].
        surface_energy: ``S`` [J], what the soft surfaces store at the measured ``q`` (by their stiffness).
        contact_energy_limit: ``E_c`` [J], the largest ``W`` allowed in contact: ``E_max (1 - margin)``, or
            less where the hard limits' bound over ``{V <= E}`` at ``v`` breaks first; ``inf`` without a
            soft surface.
        contact_energy_binding: ``"E_max"`` or the hard component that sets ``contact_energy_limit``.
        trajectory: the prediction the margins were computed on: its first samples alone where the early
            stop decided (``stopped_early``).
        stopped_early: the early stop decided (``Governor.evaluate_early``: energy set ``delta``, exactly);
            ``delta_hard``, ``delta_soft`` and ``trajectory`` are then the first samples' (the margins upper
            bounds of the whole horizon's).
    """

    delta: float
    delta_hard: float
    delta_soft: float
    delta_energy: float
    binding: str
    energy: float
    surface_energy: float
    contact_energy_limit: float
    contact_energy_binding: str
    trajectory: Trajectory
    stopped_early: bool = False


@dataclass(frozen=True)
class GovernorResult:
    """What one governor tick decided.

    Attributes:
        v: the applied reference [rad], shape (n,) (read-only).
        feasible: ``v`` is certified: its margin from the measured state is ``>= 0``.
        held: the candidate failed certification and the previous ``v`` was kept.
        correction: ``|v - r|`` [rad], how far the applied reference is from the requested one.
        clipped: the requested reference was clipped to the joint range first.
        evaluation: the margins of the applied ``v`` from the measured state.
        recovering: ``v`` was moved towards the measured configuration because it had stayed uncertified
            (``GovernorConfig.recovery_ticks``), not by the navigation field.
    """

    v: np.ndarray
    feasible: bool
    held: bool
    correction: float
    clipped: bool
    evaluation: Evaluation
    recovering: bool = False

    def as_info(self, nonfinite_action: bool = False) -> CergInfo:
        """The ``info["cerg"]`` record; ``nonfinite_action``: the wrapper held ``v`` on a NaN/inf action."""
        ev = self.evaluation
        return CergInfo(
            v=self.v.copy(), delta=ev.delta, delta_hard=ev.delta_hard, delta_soft=ev.delta_soft,
            delta_energy=ev.delta_energy, binding=ev.binding, energy=ev.energy, surface_energy=ev.surface_energy,
            contact_energy_limit=ev.contact_energy_limit, contact_energy_binding=ev.contact_energy_binding,
            feasible=self.feasible, held=self.held, recovering=self.recovering, correction=self.correction,
            clipped=self.clipped, nonfinite_action=bool(nonfinite_action), stopped_early=ev.stopped_early,
        )


@dataclass(frozen=True)
class Tick:
    """One tick between :meth:`~cerg_gym.governor.Governor.begin_tick` and :meth:`~cerg_gym.governor.Governor.finish_tick`.

    Attributes:
        q, qd: the checked measured state [rad, rad/s], shapes (n,).
        r: the requested reference as given [rad], shape (n,).
        clipped: ``r`` had to be clipped to the joint range.
        v_old: the last applied reference [rad], shape (n,).
        candidates: the references to certify in order (the step, then its halvings; or, recovering, the
            moves towards ``q``); empty when ``v`` does not move.
        recovering: the candidates are the recovery's (:data:`cerg_gym.governor.RECOVERY_FRACTIONS`).
    """

    q: np.ndarray
    qd: np.ndarray
    r: np.ndarray
    clipped: bool
    v_old: np.ndarray
    candidates: tuple[np.ndarray, ...]
    recovering: bool = False
