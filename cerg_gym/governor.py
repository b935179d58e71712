"""The (compliant) explicit reference governor: ``v_dot = max(Delta(x, v), 0) * rho(v, r)`` (eq. 7).

Each tick takes the measured state and the desired reference ``r`` and returns the applied reference
``v`` for the controller. Discretisation is made sound by *certification*: a candidate ``v`` is applied
only if its safety margin, predicted from the measured state, is non-negative. The candidate is the
Euler step of eq. 7 using the margin certified at the previous tick, so a tick costs one prediction;
a candidate that fails is halved (``max_backtracks`` times) and otherwise the last certified ``v`` is
held and the result says so. The raw reference is never passed through.

A tick has two halves, :meth:`Governor.begin_tick` (check the inputs, propose the candidates) and
:meth:`Governor.finish_tick` (apply a certified one or hold), with :meth:`Governor.evaluate_trajectory`
certifying a candidate on a prediction made elsewhere: :class:`cerg_gym.batch.BatchGovernor` predicts
many governors' candidates in one batch between the halves. The certification is the same either way:
every applied ``v`` has ``Delta >= 0`` on a prediction from the measured state under that ``v``.

Speed without changing what is certified (``docs/design.md``): the governor is given its predictor and
its margin reductions by :class:`cerg_gym.backends.Backends` (by default the compiled chain kernel and the
fused margins where the law and constraints allow, the same numbers as the readable path); ``V(x, v)`` and
``V(x_N, v)`` come with the prediction when the predictor records them; the navigation field is kept while
``v`` and ``r`` do not change.

Contact (``docs/contact.md``): the prediction knows no contact, so it certifies the hard constraints only
while nothing can be touched. In ``cerg`` mode the margin is ``max(min(Delta_h, Delta_s), Delta_E)``:
free motion certified by the prediction, or contact certified by the energy ``W = V + S`` (``S`` what the
soft surfaces store, by their declared stiffness), which no passive contact makes grow while ``v`` is
constant, against the contact energy limit ``E_c``: ``E_max``, or less where the hard constraints over
the whole sublevel set ``{V <= E}`` would break first (``Evaluation.contact_energy_binding`` says which).

Recovery: when the applied ``v`` stays uncertified from the measured state for ``recovery_ticks`` ticks (a
disturbance the prediction did not know), the candidates of the next ticks are moves of ``v`` towards the
measured configuration (``RECOVERY_FRACTIONS`` of the way), the first certified one applied, else the one
with the largest margin if it beats the held ``v``'s; the result says ``recovering``.

Modes: ``cerg`` (Theorem 1, made valid in contact), ``erg`` (hard constraints only on the contact-free
prediction, soft surfaces ignored: the paper's baseline, whose hard guarantee does not extend to contact
with a surface it does not know), ``erg-strict`` (soft surfaces treated as hard constraints, so they are
never touched).
"""

from __future__ import annotations

from typing import Callable, Iterator, Sequence

import numpy as np

from cerg_gym.backends import DEFAULT, Backends, MarginBackend
from cerg_gym.config import GovernorConfig
from cerg_gym.constraints import Constraint, HalfSpace, SoftSurface, SublevelBound, points_of
from cerg_gym.controllers import ControllerLaw, GovernedLaw
from cerg_gym.errors import ConfigError, ModelError
from cerg_gym.margins import Margin, compose, energy_capacity, energy_margin
from cerg_gym.navigation import attraction, energy_weight, hard_repulsion, soft_repulsion
from cerg_gym.prediction import Predictor, Trajectory
from cerg_gym.robot import RobotModel
from cerg_gym.tick import Evaluation, GovernorResult, Tick

__all__ = ["EARLY_STOP_SAMPLES", "Evaluation", "Governor", "GovernorResult", "MIN_STEP_SCALE", "RECOVERY_FRACTIONS",
           "Tick", "check_governed", "governed_constraints"]


# how far towards the measured configuration a recovering governor tries to move v, in order
RECOVERY_FRACTIONS = (0.25, 0.5, 1.0)
# where the early stop (Governor.evaluate_early) asks whether energy decides: once, after the first step. An ask
# costs the margins so far (about 100 us, 130 samples' prediction); over 600 scripted ticks per Panda task 87 /
# 86 / 61 % decided there, an ask at 25 samples none more, asks at 50, 100, 200 samples 1-5 more of 600-762.
EARLY_STOP_SAMPLES = (1,)
# the smallest step scale (begin_tick): held ticks shrink it no further, so that one certified step after
# any run of holds restores it within 24 ticks
MIN_STEP_SCALE = 2.0**-24


def check_governed(law: ControllerLaw) -> None:
    """Raise ``ModelError`` unless ``law`` can be governed (a :class:`GovernedLaw`)."""
    if not isinstance(law, GovernedLaw):
        raise ModelError(
            f"{type(law).__name__} runs on a plant but cannot be governed: it bounds nothing over its energy's "
            f"sublevel sets (a GovernedLaw does), so no constraint can be certified with it"
        )


def governed_constraints(hard: Sequence[Constraint], soft: Sequence[SoftSurface],
                         mode: str) -> tuple[tuple[Constraint, ...], tuple[SoftSurface, ...]]:
    """The hard constraints and the active soft surfaces a governor in ``mode`` certifies: in ``erg-strict``
    the soft surfaces join the hard ones (field and margin), in ``erg`` they do not exist, in ``cerg`` they
    are soft."""
    soft = tuple(soft)
    return tuple(hard) + (soft if mode == "erg-strict" else ()), (soft if mode == "cerg" else ())


class Governor:
    """Filters references ``r`` into certified references ``v`` for ``law`` on ``robot``.

    Args:
        robot: the governor's model of the arm.
        law: the prestabilising controller the plant runs.
        hard: hard constraints, at least one.
        soft: soft surfaces, touched only with ``V <= E_max`` in ``cerg`` mode: the tool's
            ``HalfSpace`` (the soft field sinks ``v`` into it) and any ``SphereHalfSpace`` or ``SphereBox``
            sentinels of the other parts that may touch it (the energy condition covers them; no field).
            Those with a ``stiffness`` add the energy they store to ``V``.
        config: parameters; ``config.mode`` selects cerg / erg / erg-strict.
        predictor: a ``Predictor`` for ``law`` recording the points of every surface (shared by a
            :class:`~cerg_gym.batch.BatchGovernor`'s members); ``None`` builds one with ``backends``.
        backends: the factories of the predictor and of the margin reductions
            (:data:`cerg_gym.backends.DEFAULT`: the fastest that compute ``law`` and the constraints exactly).
    """

    def __init__(
        self,
        robot: RobotModel,
        law: ControllerLaw,
        hard: Sequence[Constraint],
        soft: Sequence[SoftSurface] = (),
        config: GovernorConfig | None = None,
        predictor: Predictor | None = None,
        backends: Backends = DEFAULT,
    ) -> None:
        self.config = config = GovernorConfig() if config is None else config
        check_governed(law)
        if not hard:
            raise ConfigError("a governor needs at least one hard constraint (joint speed, say)")
        for surface in soft:
            if not isinstance(surface, SoftSurface):
                raise ConfigError(f"soft constraints must be SoftSurfaces (constraints that count the energy they store "
                                  f"when pressed: HalfSpace, SphereHalfSpace, SphereBox, ...), got {surface!r}")
        law.check_robot(robot)
        self.robot, self.law = robot, law
        self.soft_surfaces = tuple(soft)
        self.hard_constraints, self.active_soft = governed_constraints(hard, soft, config.mode)
        # the soft field (eq. 18) sinks the tool's HalfSpace; sentinels (spheres against a plane or a box) enter
        # the margins only
        self._field_surfaces = tuple(s for s in self.active_soft if isinstance(s, HalfSpace))
        for constraint in self.hard_constraints + self.active_soft:
            constraint.check(robot, law)
        points = points_of(self.hard_constraints + self.active_soft)
        if predictor is None:
            predictor = backends.predictor(robot, law, config, points)
        missing = set(points) - set(predictor.points)
        if missing:
            raise ConfigError(f"the predictor does not record the constrained points {sorted(map(str, missing))}")
        self.predictor = predictor
        self._stages: tuple[Predictor, tuple[int, ...]] | None = None  # the early stop's, of the predictor
        self._hard_margin: MarginBackend = backends.margin(robot, law, self.hard_constraints)
        self._soft_margin: MarginBackend = backends.margin(robot, law, self.active_soft)
        self._hard_labels = tuple(label for c in self.hard_constraints for label in c.labels(robot))
        self._compliant = tuple(s for s in self.active_soft if s.stiffness is not None)
        self._stored_cache: tuple[bytes, float] | None = None
        self._v: np.ndarray | None = None
        self._last: Evaluation | None = None
        self._uncertified_ticks = 0
        self._step_scale = 1.0
        self._field_cache: tuple[tuple[bytes, bytes, float], np.ndarray] | None = None

    # ------------------------------------------------------------------ state
    @property
    def v(self) -> np.ndarray:
        """The last applied reference [rad]; shape (n,)."""
        if self._v is None:
            raise ConfigError("the governor has no reference yet: call reset(q) first")
        return self._v.copy()

    def reset(self, q: np.ndarray, qd: np.ndarray | None = None, trajectory: Trajectory | None = None) -> Evaluation:
        """Start ``v`` at the measured configuration ``q`` and evaluate it from ``(q, qd)``.

        ``trajectory``: the prediction from ``(q, qd)`` under ``v = q`` when already made (a batch's);
        ``None`` predicts it.
        """
        q = self.robot.check_q(q, "q")
        qd = np.zeros(self.robot.n) if qd is None else self.robot.check_q(qd, "qd")
        self._v = q.copy()
        self._uncertified_ticks, self._step_scale = 0, 1.0
        if trajectory is None:
            trajectory = self.predictor.predict(q, qd, self._v)
        self._last = self.evaluate_trajectory(q, qd, self._v, trajectory)
        return self._last

    # ------------------------------------------------------------------ the two halves of the law
    def evaluate(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> Evaluation:
        """The margins ``Delta_h``, ``Delta_s``, ``Delta_E`` and their composition at ``(x, v)``: by
        :meth:`evaluate_early` where energy decides on a prefix of the prediction, else on the whole horizon
        (the prediction continued from that prefix)."""
        early, rest = self._early(q, qd, v)
        if early is not None:
            return early
        trajectory = next(rest) if rest is not None else self.predictor.predict(q, qd, v)
        return self.evaluate_trajectory(q, qd, v, trajectory)

    def evaluate_early(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> Evaluation | None:
        """:meth:`evaluate` where energy decides ``Delta`` on the prediction's first :data:`EARLY_STOP_SAMPLES`
        samples (``stopped_early``), else ``None`` (always without ``config.early_stop``, a surface in the
        margin or a predictor that stops early, ``Predictor.stops_early``). ``Delta_E`` needs no prediction,
        and once the prefix's ``min(Delta_h, Delta_s)`` is below it no later sample can raise it: ``Delta =
        Delta_E`` exactly (docs/equations.md, E17b), and every term but the prefix's ``delta_hard``,
        ``delta_soft`` and ``trajectory`` is the whole horizon's."""
        return self._early(q, qd, v)[0]

    def _early(self, q, qd, v) -> tuple[Evaluation | None, Iterator[Trajectory] | None]:
        """The early stop's evaluation, or ``None`` and the prediction's remaining stage (``None`` when it
        was not staged)."""
        ends, last = self._stage_ends(), self._last
        # no ask after a tick whose whole horizon set Delta by a hard or soft margin (free motion, where energy
        # seldom decides and a failed ask costs about 100 us): asking changes no Delta, only what is predicted
        if not (self.config.early_stop and len(ends) > 1
                and (last is None or last.stopped_early or last.binding.startswith("energy"))):
            return None, None
        stages = self.predictor.stages(q, qd, v, ends)
        for _ in ends[:-1]:  # the prefixes: the whole horizon is the caller's
            evaluation, decided = self._evaluate(q, qd, v, next(stages), closed=False)
            if decided:
                return evaluation, None
        return None, stages

    def _stage_ends(self) -> tuple[int, ...]:
        """The early stop's stages for the current predictor (a public attribute, which a caller may replace):
        none without a surface in the margin or with a predictor that does not stop early."""
        predictor = self.predictor
        if self._stages is None or self._stages[0] is not predictor:
            ends = ()
            if self.active_soft and predictor.stops_early:
                ends = tuple(k for k in EARLY_STOP_SAMPLES if k < predictor.steps) + (predictor.steps,)
            self._stages = (predictor, ends)
        return self._stages[1]

    def evaluate_trajectory(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray, trajectory: Trajectory) -> Evaluation:
        """:meth:`evaluate` on a prediction already made from ``(q, qd)`` under ``v`` (by this governor's
        predictor, or one batch of it) over the whole horizon: no further prediction. ``V`` comes from the
        trajectory where the predictor records it (``Trajectory.energy``), else from the law."""
        return self._evaluate(q, qd, v, trajectory, closed=True)[0]

    def _evaluate(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray, trajectory: Trajectory,
                  closed: bool) -> tuple[Evaluation, bool]:
        """The evaluation of ``(x, v)`` on ``trajectory`` and whether it decides ``Delta``: ``closed``, the whole
        horizon with its terminal closure, always; else a prefix of it, whose margins are over its samples
        alone, only where energy decides (``min(Delta_h, Delta_s) < Delta_E`` on the prefix, so on the
        horizon too: :meth:`evaluate`)."""
        robot, law, config = self.robot, self.law, self.config
        recorded = trajectory.energy
        energy = float(recorded[0]) if recorded is not None else law.energy(robot, q, qd, v)
        terminal_energy = None
        if config.terminal_closure and closed:
            terminal_energy = (float(recorded[-1]) if recorded is not None
                               else law.energy(robot, trajectory.q[-1], trajectory.qd[-1], v))
        contact = bool(self.active_soft)
        hard, bound = self._margin(self._hard_margin, trajectory, v, terminal_energy, config.kappa_h, bound=contact)
        if not contact:  # no surface to respect (erg, erg-strict, or none in the scene): free motion only
            return Evaluation(hard.value, hard.value, np.inf, np.inf, f"hard:{hard.binding}", energy, 0.0, np.inf, "",
                              trajectory), closed
        soft, _ = self._margin(self._soft_margin, trajectory, v, terminal_energy, config.kappa_s)
        stored = self.stored_energy(q)
        budget = energy + stored  # W = V + S: no passive contact makes it grow while v is constant
        limit, limit_binding = config.E_max * (1.0 - config.margin), "E_max"
        capacity, capacity_binding = energy_capacity(bound, self._hard_labels, config.margin)
        if capacity < limit:  # the hard limits over {V <= E} allow less than E_max
            limit, limit_binding = capacity, capacity_binding
        delta_energy = energy_margin(budget, limit, config.kappa_E)
        delta = compose(hard.value, soft.value, delta_energy)
        if min(hard.value, soft.value) >= delta_energy:
            binding = f"hard:{hard.binding}" if hard.value <= soft.value else f"soft:{soft.binding}"
        else:
            binding = "energy" if limit_binding == "E_max" else f"energy:{limit_binding}"
        evaluation = Evaluation(delta, hard.value, soft.value, delta_energy, binding, energy, stored, limit,
                                limit_binding, trajectory, stopped_early=not closed)
        # on a prefix, a later sample or the closure may still lower min(Delta_h, Delta_s), but not raise it
        return evaluation, closed or min(hard.value, soft.value) < delta_energy

    def stored_energy(self, q: np.ndarray) -> float:
        """``S`` [J]: the energy the soft surfaces with a ``stiffness`` store at ``q`` (0 without one); kept
        for the last ``q`` (every candidate of a tick has the same)."""
        if not self._compliant:
            return 0.0
        key = q.tobytes()
        if self._stored_cache is None or self._stored_cache[0] != key:
            self._stored_cache = (key, float(sum(s.stored_energy(self.robot, q) for s in self._compliant)))
        return self._stored_cache[1]

    def _margin(self, backend: MarginBackend, trajectory, v, terminal_energy, kappa,
                bound: bool = False) -> tuple[Margin, SublevelBound | None]:
        """The margin of one constraint list by its ``backend`` (and, with ``bound``, its sublevel bound at
        ``v``), less the robustness margin ``config.margin``: ``kappa (min(-c) - margin)``."""
        margin, sublevel = backend(trajectory, v, terminal_energy, kappa, bound)
        if self.config.margin:
            margin = Margin(margin.value - kappa * self.config.margin, margin.binding, margin.at_terminal)
        return margin, sublevel

    def field(self, v: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The navigation field ``rho(v, r)`` of this mode; shape (n,). The soft field's energy term reads the
        last tick's evaluation: ``W`` against the contact energy limit (``navigation.energy_weight``).

        The last value is kept: a held or settled ``v`` under an unchanged ``r`` (most ticks at rest)
        costs no gravity, kinematics or Jacobian at ``v``.
        """
        config = self.config
        weight, last = 0.0, self._last
        if self._field_surfaces and last is not None:
            weight = energy_weight(last.energy + last.surface_energy, last.contact_energy_limit, config.energy_repulsion)
        key = (v.tobytes(), r.tobytes(), weight)
        if self._field_cache is not None and self._field_cache[0] == key:
            return self._field_cache[1].copy()
        rho = attraction(v, r, config.eta)
        rho += hard_repulsion(self.robot, self.hard_constraints, v, config.zeta, config.delta_h)
        rho += soft_repulsion(self.robot, self._field_surfaces, v, config.delta_s, weight)
        self._field_cache = (key, rho.copy())
        return rho

    # ------------------------------------------------------------------ one tick
    def clip_reference(self, r: np.ndarray) -> tuple[np.ndarray, bool]:
        """``r`` clipped to the joint range, and whether it had to be."""
        r = self.robot.check_q(r, "reference r")
        clipped = np.clip(r, self.robot.q_lower, self.robot.q_upper)
        return clipped, bool((clipped != r).any())

    def step(self, q: np.ndarray, qd: np.ndarray, r: np.ndarray, dt: float | None = None) -> GovernorResult:
        """One tick from the measured ``(q, qd)`` towards ``r``; ``dt`` [s] defaults to ``config.dt``."""
        tick = self.begin_tick(q, qd, r, dt)
        return self.run_tick(tick, lambda _, candidate: self.evaluate(tick.q, tick.qd, candidate),
                             lambda: self.evaluate(tick.q, tick.qd, tick.v_old))

    def run_tick(self, tick: Tick, evaluate: Callable[[int, np.ndarray], Evaluation],
                 evaluate_held: Callable[[], Evaluation]) -> GovernorResult:
        """The tick's decision, the one routine of :meth:`step` and :class:`~cerg_gym.batch.BatchGovernor`:
        the candidates are evaluated in order (``evaluate(k, candidate)``, however the caller predicts them)
        and the first certified one (``Delta >= 0``) is applied; when none is, the tick settles on the held
        ``v`` (``evaluate_held()``) as :meth:`settle_tick` says."""
        tried = []
        for index, candidate in enumerate(tick.candidates):
            evaluation = evaluate(index, candidate)
            if evaluation.delta >= 0.0:
                return self.finish_tick(tick, candidate, evaluation)
            tried.append((candidate, evaluation))
        return self.settle_tick(tick, tried, evaluate_held())

    # ------------------------------------------------------------------ a tick in two halves (BatchGovernor)
    def begin_tick(self, q: np.ndarray, qd: np.ndarray, r: np.ndarray, dt: float | None = None) -> Tick:
        """Check the inputs and propose this tick's candidates, best first, without predicting anything.

        The step is the Euler step of eq. 7 with the margin certified at the previous tick,
        ``dt * max(Delta, 0) * rho(v, r)``, times a step scale that remembers earlier ticks' halvings; the
        candidates are ``v + scale * step / 2^k``, ``k = 0 .. max_backtracks`` (none when the step is zero).
        After ``config.recovery_ticks`` ticks in a row with an uncertified ``v``, they are ``v + f (q - v)``
        for ``f`` in :data:`RECOVERY_FRACTIONS` instead. Each must then be certified from ``(q, qd)``.

        The scale: a tick that holds halves it on past its last halving (``/ 2^(max_backtracks + 1)``), a
        tick whose ``k``-th halving is certified sets it ``2^(1 - k)`` times larger, at most 1. Where a margin
        falls steeply with ``v`` (a small contact energy limit) the Euler step can overshoot what any of a
        tick's halvings certifies; without the memory the same step would fail at every tick and ``v``
        would never move although ``Delta > 0`` (a small enough step is always certified then).
        """
        if self._v is None or self._last is None:
            self.reset(q, qd)
        q = self.robot.check_q(q, "q")
        qd = self.robot.check_q(qd, "qd")
        r_clipped, clipped = self.clip_reference(r)
        dt = self.config.dt if dt is None else dt
        v_old = self._v
        if self._uncertified_ticks >= self.config.recovery_ticks:
            towards = q - v_old
            candidates = tuple(v_old + fraction * towards for fraction in RECOVERY_FRACTIONS) if towards.any() else ()
            return Tick(q, qd, np.asarray(r, dtype=float), clipped, v_old, candidates, recovering=True)
        step = (self._step_scale * dt * max(self._last.delta, 0.0)) * self.field(v_old, r_clipped)
        moving = bool((step != 0.0).any())
        candidates = tuple(v_old + step / 2.0**halving for halving in range(self.config.max_backtracks + 1)) if moving else ()
        return Tick(q, qd, np.asarray(r, dtype=float), clipped, v_old, candidates)

    def settle_tick(self, tick: Tick, tried: Sequence[tuple[np.ndarray, Evaluation]], held: Evaluation) -> GovernorResult:
        """Finish a tick none of whose candidates was certified: ``tried`` are the candidates with their
        evaluations (in order), ``held`` the evaluation of the held ``v``. Holds ``v``, except when
        recovering: then the candidate with the largest margin is applied if it beats the held ``v``'s."""
        if tick.recovering and tried:
            best_v, best = max(tried, key=lambda pair: pair[1].delta)
            if best.delta > held.delta:
                return self.finish_tick(tick, best_v, best)
        return self.finish_tick(tick, None, held)

    def finish_tick(self, tick: Tick, accepted_v: np.ndarray | None, evaluation: Evaluation) -> GovernorResult:
        """Apply the candidate ``accepted_v`` with its ``evaluation``, or, with ``None``, hold ``v`` with
        ``evaluation`` the margins of the held ``v`` from the measured state."""
        held = accepted_v is None and bool(tick.candidates)
        v_new = tick.v_old if accepted_v is None else accepted_v
        self._v, self._last = v_new, evaluation
        if not tick.recovering:
            if held:
                self._step_scale = max(self._step_scale / 2.0 ** len(tick.candidates), MIN_STEP_SCALE)
            elif accepted_v is not None:
                halving = next(k for k, candidate in enumerate(tick.candidates) if candidate is accepted_v)
                self._step_scale = min(1.0, self._step_scale * 2.0 ** (1 - halving))
        feasible = evaluation.delta >= 0.0
        self._uncertified_ticks = 0 if feasible else self._uncertified_ticks + 1
        v_out = v_new.copy()
        v_out.setflags(write=False)
        return GovernorResult(
            v=v_out,
            feasible=feasible,
            held=held,
            correction=float(np.linalg.norm(v_new - tick.r)),
            clipped=tick.clipped,
            evaluation=evaluation,
            recovering=tick.recovering and accepted_v is not None,
        )
