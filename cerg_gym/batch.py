"""Batched filtering: one call filters the states of many envs that share one safety spec (docs/design.md §7).

:class:`BatchGovernor` holds ``count`` independent :class:`~cerg_gym.governor.Governor` states over one
robot, law, constraint set and config, and one shared predictor. A tick of the whole batch makes at most
two batch predictions (run on the predictor's threads where it has them):

1. every governor's first candidate (its Euler step of eq. 7; its held ``v`` when the step is zero),
   streamed (``Predictor.stream``): each is predicted from the moment it is proposed and its margins are
   computed as soon as its prediction is ready, so that the members' Python work overlaps the
   threads' prediction of the others;
2. for the governors whose first candidate failed certification, all their other candidates *and* their
   held ``v`` at once (speculatively: on threads this costs no more latency than one prediction).

A candidate that the early stop decides (``Governor.evaluate_early``: energy decides its margin after the
prediction's first step) is not predicted over the whole horizon in either batch, as a lone governor does not.

Each governor then takes, exactly as :meth:`Governor.step` does, the first certified candidate in order,
else settles as :meth:`Governor.settle_tick` does (holds ``v``, or, recovering, takes the best move). So the results are those of ``count``
independent governors, bit for bit (``tests/test_batch.py``), and the certification argument is
unchanged: every applied ``v`` has a non-negative margin predicted from its own env's measured state.

For a Gymnasium vector env: build one ``BatchGovernor.from_spec(spec, num_envs, config)`` from the task's
``safety_spec``; at every vector step read each sub-env's ``measured_state()`` (``vec_env.call``), call
``step(qs, qds, actions)``, step the vector env with the ``v`` of the results, and after an autoreset
call ``reset_one(i, q, qd)`` for the sub-envs that restarted.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from cerg_gym.config import GovernorConfig
from cerg_gym.constraints import Constraint, SoftSurface
from cerg_gym.controllers import ControllerLaw
from cerg_gym.errors import ConfigError, InputError
from cerg_gym.backends import DEFAULT, Backends
from cerg_gym.constraints import points_of
from cerg_gym.governor import Evaluation, Governor, GovernorResult, Tick, check_governed, governed_constraints
from cerg_gym.prediction import Predictor
from cerg_gym.robot import RobotModel


class BatchGovernor:
    """``count`` governors sharing one spec, filtered together.

    Args:
        robot, law, hard, soft, config: as for :class:`Governor`, shared by every member.
        count: number of governed envs, >= 1.
        nthread: threads of the shared default predictor's ``predict_batch`` (``None``: one per CPU;
            0 or 1: the calling thread). Ignored when ``predictor`` is given.
        predictor: a predictor to share (it must record the constrained points); defaults to
            ``backends.predictor`` with ``nthread``.
        backends: the factories of the shared predictor and of every member's margins, as for
            :class:`Governor` (default :data:`cerg_gym.backends.DEFAULT`).

    Attributes:
        governors: the members, in env order (each usable alone, e.g. to read ``v``).
        predictor: the shared predictor.
    """

    def __init__(
        self,
        robot: RobotModel,
        law: ControllerLaw,
        hard: Sequence[Constraint],
        soft: Sequence[SoftSurface] = (),
        config: GovernorConfig | None = None,
        count: int = 1,
        *,
        nthread: int | None = None,
        predictor: Predictor | None = None,
        backends: Backends = DEFAULT,
    ) -> None:
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise ConfigError(f"count must be an integer >= 1, got {count!r}")
        config = GovernorConfig() if config is None else config
        check_governed(law)  # before the shared predictor is built for it
        if predictor is None:
            hard_constraints, active_soft = governed_constraints(hard, soft, config.mode)
            predictor = backends.predictor(robot, law, config, points_of(hard_constraints + active_soft),
                                           nthread=nthread)
        self.predictor = predictor
        self.governors = tuple(Governor(robot, law, hard, soft, config, predictor=predictor, backends=backends)
                               for _ in range(count))
        self.robot, self.config = robot, config

    @classmethod
    def from_spec(cls, spec, count: int, config: GovernorConfig | None = None, *, nthread: int | None = None,
                  **overrides) -> BatchGovernor:
        """A batch for ``count`` envs of one task from its ``SafetySpec`` (``spec.governor_config(config,
        **overrides)`` gives the parameters, as ``CERGWrapper`` does)."""
        governor_config = spec.governor_config(config, **overrides)
        return cls(spec.robot, spec.law, spec.hard, spec.soft, governor_config, count, nthread=nthread)

    def __len__(self) -> int:
        return len(self.governors)

    # ------------------------------------------------------------------ inputs
    def _rows(self, x, name: str) -> np.ndarray:
        array = np.asarray(x, dtype=float)
        if array.shape != (len(self), self.robot.n):
            raise InputError(f"{name} must have shape ({len(self)}, {self.robot.n}), got shape {array.shape}")
        return array

    # ------------------------------------------------------------------ state
    @property
    def v(self) -> np.ndarray:
        """Every member's applied reference [rad]; shape (count, n)."""
        return np.array([governor.v for governor in self.governors])

    def reset(self, qs: np.ndarray, qds: np.ndarray | None = None) -> list[Evaluation]:
        """Start every member at its measured ``qs[i]`` (``qds`` default zero), evaluated in one batch."""
        qs = self._rows(qs, "qs")
        qds = np.zeros_like(qs) if qds is None else self._rows(qds, "qds")
        for i, (q, qd) in enumerate(zip(qs, qds)):  # InputError naming the member before predicting
            self.robot.check_q(q, f"qs[{i}]"), self.robot.check_q(qd, f"qds[{i}]")
        trajectories = self.predictor.predict_batch(qs, qds, qs)
        return [governor.reset(q, qd, trajectory) for governor, q, qd, trajectory in zip(self.governors, qs, qds, trajectories)]

    def reset_one(self, index: int, q: np.ndarray, qd: np.ndarray | None = None) -> Evaluation:
        """Restart member ``index`` alone (an env that autoreset)."""
        return self.governors[index].reset(q, qd)

    # ------------------------------------------------------------------ one tick of the batch
    def step(self, qs: np.ndarray, qds: np.ndarray, rs: np.ndarray, dt: float | None = None) -> list[GovernorResult]:
        """One tick of every member from its measured ``(qs[i], qds[i])`` towards ``rs[i]``; shapes
        (count, n). Returns what ``count`` independent :meth:`Governor.step` calls would."""
        qs, qds, rs = self._rows(qs, "qs"), self._rows(qds, "qds"), self._rows(rs, "rs")
        ticks: list[Tick] = []
        firsts: list[np.ndarray] = []
        results: list[GovernorResult | None] = [None] * len(self)
        pending = []
        # Each member's first candidate is predicted from the moment it is proposed, and its margins are
        # computed as soon as its prediction is done: the Python work of the members (fields, margins)
        # overlaps the threads' predictions of the others.
        # A candidate that the early stop decides (Governor.evaluate_early) is not predicted over the whole
        # horizon, as a lone governor would not predict it.
        def decide(i: int, evaluation: Evaluation) -> None:
            tick = ticks[i]
            if not tick.candidates or evaluation.delta >= 0.0:  # decided by this one evaluation
                results[i] = self.governors[i].run_tick(tick, lambda _, __, e=evaluation: e, lambda e=evaluation: e)
            else:
                pending.append((i, evaluation))

        with self.predictor.stream(len(self)) as stream:
            submitted = {}
            for i, (governor, q, qd, r) in enumerate(zip(self.governors, qs, qds, rs)):
                tick = governor.begin_tick(q, qd, r, dt)
                ticks.append(tick)
                firsts.append(tick.candidates[0] if tick.candidates else tick.v_old)
                early = governor.evaluate_early(tick.q, tick.qd, firsts[-1])
                if early is not None:
                    decide(i, early)
                else:
                    submitted[stream.submit(tick.q, tick.qd, firsts[-1])] = i
            for row, trajectory in stream.results():
                i = submitted[row]
                decide(i, self.governors[i].evaluate_trajectory(ticks[i].q, ticks[i].qd, firsts[i], trajectory))
        if pending:
            pending.sort(key=lambda item: item[0])
            self._finish_pending(ticks, pending, results)
        return results  # type: ignore[return-value]  (every member was finished above)

    def _finish_pending(self, ticks: list[Tick], pending: list[tuple[int, Evaluation]],
                        results: list[GovernorResult | None]) -> None:
        """The members whose first candidate failed: their remaining candidates and their held ``v``, those
        the early stop does not decide predicted in one batch."""
        queue = [(i, v) for i, _ in pending for v in (*ticks[i].candidates[1:], ticks[i].v_old)]
        evaluations = [self.governors[i].evaluate_early(ticks[i].q, ticks[i].qd, v) for i, v in queue]
        whole = [k for k, evaluation in enumerate(evaluations) if evaluation is None]
        trajectories = {}
        if whole:
            predicted = self.predictor.predict_batch(
                np.array([ticks[queue[k][0]].q for k in whole]), np.array([ticks[queue[k][0]].qd for k in whole]),
                np.array([queue[k][1] for k in whole]),
            )
            trajectories = dict(zip(whole, predicted))

        def evaluation(k: int) -> Evaluation:  # a whole horizon's margins only when its member reads them
            if evaluations[k] is None:
                i, v = queue[k]
                evaluations[k] = self.governors[i].evaluate_trajectory(ticks[i].q, ticks[i].qd, v, trajectories[k])
            return evaluations[k]

        position = 0
        for i, first_evaluation in pending:
            governor, tick = self.governors[i], ticks[i]

            def evaluate(k, _, first=first_evaluation, at=position):
                return first if k == 0 else evaluation(at + k - 1)

            held = position + len(tick.candidates) - 1
            results[i] = governor.run_tick(tick, evaluate, lambda held=held: evaluation(held))
            position += len(tick.candidates)

    def close(self) -> None:
        """Stop the shared predictor's threads, if it has any."""
        close = getattr(self.predictor, "close", None)
        if close is not None:
            close()
