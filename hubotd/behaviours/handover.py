"""The hand-to-hand learning loop (seed 2005 §2): trials, human scores, life-time knowledge.

One trial per handover target::

    unit  = SOM winner of the target                              (eq. 3-4)
    GA    ← the unit's FSVF and stored best trajectory            (eq. 10)
    repeat h = 1..H:
        candidate = GA after T internal evaluations               (eq. 11-12)
        the arm faulted or stopped: the trial is aborted; an arm servo hot: pause at rest
        until it has cooled ([learning.trials] pause_above_c / resume_below_c)
        display it: the right arm moves through its configurations and holds the last
        wait for the person's score S (0 = excellent .. 9)        (the `eval` queryable)
        FSVF update at the candidate's hand path                  (eq. 9)
        the score and the FSVF are stored in one transaction, then the arm goes back
    until S = 0 or h = H
    store the trial's best trajectory for the unit, train the SOM (eq. 5), one transaction

The loop runs on its own thread (a GA round takes milliseconds, more than a control period) and
moves the arm only through the daemon's command queue, so the control loop keeps its rate.
Scores arrive from any thread through :meth:`HandoverLoop.submit_score`, which answers only
after the score is committed to the database: an acknowledged score survives a crash.

A trial that fails half-way (the database refuses a write, "database or disk is full") is
announced ``aborted`` on ``trial/events`` at once, with the reason. Each store method is one
transaction, so the failed step left nothing of itself in the file; marking the trial aborted
there is a write too, and when the database cannot take it yet the loop tries again before the
next trial starts and every :data:`ABORT_RETRY_S` while idle, until it can (the next read-write
open of the file marks it aborted anyway).
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import sqlite3
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np

from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.pairwise import choice_scores
from hubotd.knowledge.params import EvaluationParams, FSVFParams, SOMParams, TrialParams
from hubotd.knowledge.raters import CHOICES, UNKNOWN, Rating, check_choice, check_rater
from hubotd.knowledge.som import SelfOrganizingMap
from hubotd.knowledge.store import KnowledgeStore, KnowledgeStoreError, StoredTrajectory
from hubotd.planning.baselines import Proposer
from hubotd.planning.iga import IGAParams, InteractiveGA, ValueModel
from hubotd.planning.kinematics import KinematicChain, arm
from hubotd.service.daemon import Daemon, DaemonState, MoveJoints

log = logging.getLogger(__name__)

ARM_JOINTS = ("r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow")

#: A trial event for ``trial/events``: a JSON-ready dict.
EventSink = Callable[[dict[str, Any]], None]

#: s between two attempts, while the loop is idle, to mark aborted a trial that the database
#: could not take when it failed (a full disk); also tried before every trial.
ABORT_RETRY_S = 5.0

#: A synchronous evaluator (experiments): (trial, h, displayed trajectory (m, n), its hand path
#: (m, 3)) → the score 0–9, or None when the evaluator skips the candidate (it is not stored
#: and teaches nothing; the next candidate follows). Without one, scores come from
#: :meth:`HandoverLoop.submit_score`.
Scorer = Callable[[int, int, np.ndarray, np.ndarray], int | None]

#: In pairwise mode, the experiments' evaluator instead: called the same way for every candidate,
#: it returns the choice between the candidate before it (A) and this one (B), "a", "same" or
#: "b" (what it returns for the first candidate, which has nothing before it, is not used), or
#: None to skip the comparison.
Chooser = Callable[[int, int, np.ndarray, np.ndarray], str | None]


class Waiter(Protocol):
    """How the trial loop lets time pass while the arm moves."""

    def wait_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Until ``done()`` or ``timeout_s`` of the control loop's time; returns ``done()``."""
        ...


class WallClockWaiter:
    """The daemon runs its own loop on another thread: poll its state on the wall clock."""

    def __init__(self, stop: threading.Event, poll_s: float = 0.01) -> None:
        self.stop = stop
        self.poll_s = poll_s

    def wait_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not done():
            if self.stop.is_set() or time.monotonic() >= deadline:
                return False
            time.sleep(self.poll_s)
        return True


class LockstepWaiter:
    """Nobody runs the daemon's loop but us: each wait cycles it, and time is cycles × period.

    With a lockstep twin (every cyclic read advances the simulation one period) a display takes
    exactly as many cycles as the motion needs, however fast or slow the machine is: the
    experiments' runs are reproducible and never wait on the wall clock.
    """

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon

    def wait_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        cycles = max(1, math.ceil(timeout_s / self.daemon.period))
        for _ in range(cycles):
            if done():
                return True
            self.daemon.cycle()
        return done()


@dataclass(frozen=True, slots=True)
class TrialResult:
    """What one trial did: the scores of its displayed candidates, in order."""

    trial: int
    unit: int
    target: tuple[float, float, float]
    #: What the learner was given per candidate: a score, or a panel's mean.
    scores: tuple[float, ...]
    aborted: bool

    @property
    def best_score(self) -> float | None:
        return min(self.scores) if self.scores else None

    @property
    def evaluations_to_best(self) -> int | None:
        """1-based index of the first evaluation that reached the trial's best score."""
        return self.scores.index(min(self.scores)) + 1 if self.scores else None


@dataclass(slots=True)
class _Pending:
    """A score waiting to be committed, and the answer for whoever sent it."""

    trial: int
    h: int
    score: int | None
    rater: str = UNKNOWN
    choice: str | None = None
    received: float = field(default_factory=time.monotonic)
    done: threading.Event = field(default_factory=threading.Event)
    error: str = ""


@dataclass(slots=True)
class _KnowledgeSet:
    """One learned set the trials use and train: a SOM and, per unit, its FSVF and its last
    scores, loaded from the store on first use. The shared set (``rater`` None), or with
    ``[evaluation] per_rater`` one per rater, which starts from the shared one."""

    rater: str | None
    som: SelfOrganizingMap
    fsvfs: dict[int, StateValueFunction] = field(default_factory=dict)
    #: Per unit, its last scores (FSVFParams.baseline_window): the baseline eq. 9 learns
    #: against when [learning.fsvf] target = "baseline".
    recent: dict[int, collections.deque[float]] = field(default_factory=dict)


@dataclass(slots=True)
class _Answer:
    """What the learner is given for one candidate: ``value`` (the score, or a panel's mean),
    who gave it, and the ratings to store with the evaluation in its transaction (None: one
    score by "unknown", an experiment's scorer) with ``last`` the sender still to be answered."""

    trial: int
    h: int
    value: float
    raters: list[str]
    ratings: tuple[Rating, ...] | None = None
    last: _Pending | None = None
    #: Pairwise mode: each rater's choice between the candidate before and this one.
    choices: list[str] = field(default_factory=list)


def _repeated(rater: str, trial: int, h: int) -> str:
    return (
        f"rater {rater!r} already scored trial {trial} candidate {h}: "
        "one score per rater and candidate"
    )


def _storage_failure(exc: BaseException) -> bool:
    """Whether ``exc`` is the database (or the disk under it) refusing a write: worth another
    attempt later, unlike a bad value or a closed store."""
    return isinstance(exc, sqlite3.Error | OSError)


def _failure_reason(exc: BaseException) -> str:
    """Why a trial failed, in the words of its ``aborted`` event."""
    if isinstance(exc, OSError):
        words = exc.strerror or str(exc)
        return f"the knowledge database could not store the trial: {words.lower()}"
    if isinstance(exc, sqlite3.Error):
        return f"the knowledge database could not store the trial: {exc}"
    return f"the trial failed: {exc}" if str(exc) else f"the trial failed: {type(exc).__name__}"


def show_target(target: object) -> str:
    """A target as an error names it: its numbers, cut short."""
    text = repr(target)
    return text if len(text) <= 60 else f"{text[:60]}…"


def fsvf_target_problem(store: KnowledgeStore, params: FSVFParams) -> str | None:
    """Why ``store``'s FSVFs cannot be learned on with ``params`` (None when they can).

    An FSVF means what its eq. 9 target made it mean: S/10 (the paper) or relative to the unit's
    usual score. A database keeps the one it was learned with (meta ``fsvf_target``; one with
    evaluations and no such key predates the choice, and learned S/10), and a configuration
    with the other is refused, naming both, before anything learns.
    """
    known = store.meta().get("fsvf_target")
    if known is None and store.evaluation_count() > 0:
        known = "score"
    if known is None or known == params.target:
        return None
    return (
        f"{store.path}: its FSVFs were learned with [learning.fsvf] target = {known!r}, the "
        f"configuration says {params.target!r}; set target = {known!r} to continue this "
        "database, or start a new one"
    )


#: The arm has come to rest when no arm joint moves more than this between two looks of the
#: waiter (rad; 0.1 mrad, ~0.05 mm at the hand) for _SETTLED_CYCLES looks in a row, or after
#: _SETTLE_TIMEOUT_S s whatever it does (a servo that hunts).
_SETTLED_RAD = 1e-4
_SETTLED_CYCLES = 3
_SETTLE_TIMEOUT_S = 1.0


class HandoverLoop:
    """Runs handover trials against ``daemon``, keeping what it learns in ``store``."""

    #: The joints a trial moves: the right arm's chain, the one the learner plans for.
    joints: ClassVar[tuple[str, ...]] = ARM_JOINTS

    def __init__(
        self,
        daemon: Daemon,
        store: KnowledgeStore,
        *,
        iga: IGAParams | None = None,
        som: SOMParams | None = None,
        fsvf: FSVFParams | None = None,
        events: EventSink | None = None,
        trials: TrialParams | None = None,
        score_timeout: float | None = None,
        display_timeout: float | None = None,
        seed: int = 0,
        chain: KinematicChain | None = None,
        waiter: Waiter | None = None,
        single_fsvf: bool = False,
        freeze_fsvf: bool = False,
        evaluation: EvaluationParams | None = None,
    ) -> None:
        self.daemon = daemon
        self.store = store
        self.iga_params = iga or IGAParams()
        self.som_params = som or SOMParams()
        self.fsvf_params = fsvf or FSVFParams()
        self.events = events or (lambda _event: None)
        self.trial_params = trials or TrialParams()
        #: Who scores, and how ([evaluation]): raters per candidate (the paper: 1), and scores
        #: 0–9 or pairwise choices.
        self.evaluation = evaluation or EvaluationParams()
        self.panel = self.evaluation.panel
        self.pairwise = self.evaluation.mode == "pairwise"
        self.per_rater = self.evaluation.per_rater
        if self.pairwise and self.fsvf_params.target != "baseline":
            raise ValueError(
                'pairwise mode ([evaluation] mode = "pairwise") gives scores relative to the '
                'trial: [learning.fsvf] target must be "baseline", not '
                f"{self.fsvf_params.target!r}"
            )
        # Explicit timeouts (tests) win over the configured ones.
        self.score_timeout = score_timeout or self.trial_params.score_timeout_s
        self.display_timeout = display_timeout or self.trial_params.display_timeout_s
        self.rng = np.random.default_rng(seed)
        self.chain = chain or arm("r")
        # Joint limits: the URDF's, narrowed by the daemon's configured ones.
        configs = daemon.joints
        lower = [
            max(lo, configs[n].limits.position_min)
            for n, lo in zip(ARM_JOINTS, self.chain.lower, strict=True)
        ]
        upper = [
            min(hi, configs[n].limits.position_max)
            for n, hi in zip(ARM_JOINTS, self.chain.upper, strict=True)
        ]
        self.limits = np.column_stack([lower, upper])
        self.rest = np.clip(
            np.array([configs[n].safe_position for n in ARM_JOINTS]), self.limits[:, 0],
            self.limits[:, 1],
        )  # fmt: skip
        self._check_fsvf_target()
        shared_som = store.load_som(self.som_params) or SelfOrganizingMap.random(
            self.som_params, self.rng
        )
        self._shared = _KnowledgeSet(None, shared_som)
        #: The learned sets by rater (None: the shared one), and the running trial's.
        self._sets: dict[str | None, _KnowledgeSet] = {None: self._shared}
        self._active = self._shared
        #: The rater whose set the awaited candidate's trial trains (per_rater), else None.
        self._trial_rater: str | None = None
        self._targets: queue.Queue[tuple[np.ndarray, str | None]] = queue.Queue(maxsize=8)
        self._scores: queue.Queue[_Pending] = queue.Queue(maxsize=8)
        self._lock = threading.Lock()
        self._awaiting: tuple[int, int] | None = None  # (trial, h) a score is wanted for
        self._answered: set[str] = set()  # the raters who scored the awaited candidate
        self._shown_at = 0.0  # time.monotonic() when the awaited candidate was announced
        self.current_trial: int | None = None
        self.current_unit: int | None = None  # the SOM unit of the running (or last) trial
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.waiter: Waiter = waiter or WallClockWaiter(self._stop)
        # The paper's comparison (§3, Figs 14-15): one FSVF (unit 0) for every target, no SOM.
        self.single_fsvf = single_fsvf
        #: A control (a study's "frozen" arm): the FSVFs are never updated, so whatever the
        #: learning achieves beyond this comes from them (the stored trajectories still are).
        self.freeze_fsvf = freeze_fsvf
        self._displayed: list[list[float]] = []
        #: Queued targets whose trial has ended (finished, aborted or failed), and the last
        #: such trial's id: how a caller that queued one learns that it is over.
        self.completed = 0
        self.last_trial: int | None = None
        #: The round of the running trial (0 before its first candidate), for its events.
        self._round = 0
        #: Trials announced ``aborted`` that the database still holds as ``running`` (it
        #: refused the write), with the reason; written before the next trial and while idle.
        self._unwritten_aborts: dict[int, str] = {}
        self.abort_retry_s = ABORT_RETRY_S
        self._next_abort_retry = 0.0

    def _check_fsvf_target(self) -> None:
        problem = fsvf_target_problem(self.store, self.fsvf_params)
        if problem is not None:
            raise ValueError(problem)
        if "fsvf_target" not in self.store.meta() and not self.store.readonly:
            self.store.set_meta("fsvf_target", self.fsvf_params.target)

    # ------------------------------------------------------------------ any thread

    def start(self) -> HandoverLoop:
        self._thread = threading.Thread(target=self._run, name="handover-trials", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def som(self) -> SelfOrganizingMap:
        """The shared set's SOM (a rater's own, with per_rater: :meth:`som_of`)."""
        return self._shared.som

    def som_of(self, rater: str | None) -> SelfOrganizingMap:
        """The SOM of ``rater``'s set (None: the shared one), made on first use."""
        return self._set_of(rater).som

    def submit_target(self, target: tuple[float, float, float], rater: str | None = None) -> None:
        """Queue a handover at ``target`` (m, base frame), for ``rater``'s set of knowledge with
        ``[evaluation] per_rater`` (None: the shared one); raises queue.Full when 8 wait."""
        if rater is not None:
            if not self.per_rater:
                raise ValueError(
                    f"rater {rater!r}: this robot learns one set for everyone ([evaluation] "
                    "per_rater = false); a trial is for no rater in particular"
                )
            rater = check_rater(rater)
        point = np.asarray(target, dtype=float)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(f"target {show_target(target)}: expected three finite numbers (m)")
        # A target outside the workspace would drag the SOM's reference vectors out of it for
        # good (eq. 5 moves them towards any target): refused here, and the models refuse
        # non-finite input themselves.
        box = self.fsvf_params.workspace
        if not np.all((point >= box.lower_array) & (point <= box.upper_array)):
            lo = ", ".join(f"{v:g}" for v in box.lower)
            hi = ", ".join(f"{v:g}" for v in box.upper)
            raise ValueError(
                f"target {show_target(target)} is outside the workspace [{lo}] .. [{hi}] m "
                "([learning.fsvf] workspace)"
            )
        self._targets.put_nowait((point, rater))

    def submit_score(
        self, trial: int, h: int, score: int, rater: str = UNKNOWN, timeout: float = 5.0
    ) -> str:
        """Hand ``rater``'s score to the running trial; "" once it is committed, else why not."""
        if isinstance(score, bool) or not isinstance(score, int) or not 0 <= score <= 9:
            return f"score {score!r} out of range: expected an integer 0 (excellent) .. 9"
        if self.pairwise:
            return (
                'this robot asks for pairwise choices ([evaluation] mode = "pairwise"): send '
                "choice 'a' (the candidate before was better), 'same' or 'b', not a score"
            )
        return self._submit(_Pending(trial, h, score), rater, timeout)

    def submit_choice(
        self, trial: int, h: int, choice: str, rater: str = UNKNOWN, timeout: float = 5.0
    ) -> str:
        """Hand ``rater``'s choice between candidate ``h − 1`` (A) and ``h`` (B) to the running
        trial; "" once it is committed, else why not."""
        try:
            check_choice(choice)
        except ValueError as exc:
            return str(exc)
        if not self.pairwise:
            return (
                'this robot asks for scores 0-9 ([evaluation] mode = "score"): send a score, '
                "not a choice"
            )
        return self._submit(_Pending(trial, h, None, choice=choice), rater, timeout)

    def _submit(self, pending: _Pending, rater: str, timeout: float) -> str:
        trial, h = pending.trial, pending.h
        try:
            pending.rater = check_rater(rater)
        except ValueError as exc:
            return str(exc)
        rater = pending.rater
        with self._lock:
            awaiting = self._awaiting
            repeated = awaiting == (trial, h) and rater in self._answered
            owner = self._trial_rater
        if awaiting != (trial, h):
            wanted = f"trial {awaiting[0]} h {awaiting[1]}" if awaiting else "no score"
            return f"stale: trial {trial} h {h} is not awaiting a score (awaiting {wanted})"
        if repeated:
            return _repeated(rater, trial, h)
        if owner is not None and rater != owner:
            return (
                f"trial {trial} learns {owner!r}'s preferences ([evaluation] per_rater): only "
                f"{owner!r} scores it, not {rater!r}"
            )
        try:
            self._scores.put_nowait(pending)
        except queue.Full:
            return "busy: scores are queued, retry"
        if not pending.done.wait(timeout):
            return "timeout: the score was not committed in time"
        return pending.error

    def awaiting(self) -> tuple[int, int] | None:
        with self._lock:
            return self._awaiting

    # ------------------------------------------------------------------ the trial thread

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._unwritten_aborts and time.monotonic() >= self._next_abort_retry:
                self.write_pending_aborts()
            try:
                target, rater = self._targets.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self.last_trial = self.run_trial(target, rater=rater).trial
            except Exception as exc:  # one broken trial must not end the robot's learning
                if not _storage_failure(exc):  # a refused write: run_trial's warning said it
                    log.exception("handover trial failed")
            finally:
                self.completed += 1

    @property
    def pending_aborts(self) -> dict[int, str]:
        """Trials announced aborted that the database still holds as running, with why."""
        return dict(self._unwritten_aborts)

    def write_pending_aborts(self) -> bool:
        """Mark aborted in the database the trials it could not take when they failed; True
        when none is left. One transaction per trial; on a refusal the rest wait for the next
        attempt (:data:`ABORT_RETRY_S` later, or the next trial)."""
        for trial in self._write_aborts():
            log.info("trial %d is now marked aborted in the database", trial)
        return not self._unwritten_aborts

    def _write_aborts(self) -> list[int]:
        """The pending aborts the store took now (see :meth:`write_pending_aborts`)."""
        written = []
        for trial in list(self._unwritten_aborts):
            try:
                self.store.abort_trial(trial)
            except ValueError:
                pass  # no longer running (marked already): nothing left to write
            except KnowledgeStoreError as exc:  # the store is closed: the next open marks it
                log.warning("trial %d stays running in the database for now: %s", trial, exc)
            except Exception as exc:
                if not _storage_failure(exc):
                    raise
                self._next_abort_retry = time.monotonic() + self.abort_retry_s
                break
            else:
                written.append(trial)
            del self._unwritten_aborts[trial]
        return written

    def _abort_failed(self, trial: int, exc: BaseException) -> None:
        """A trial failed half-way: announce it aborted at once, then mark it so in the store,
        or keep it for later when the store refuses that write too."""
        reason = _failure_reason(exc)
        self.events({"event": "aborted", "trial": trial, "h": self._round, "reason": reason})
        self._unwritten_aborts[trial] = reason
        self._write_aborts()
        if trial not in self._unwritten_aborts:
            log.warning("trial %d aborted: %s", trial, reason)
        else:
            log.warning(
                "trial %d aborted: %s; it is marked aborted in the database once it can write "
                "again", trial, reason,
            )  # fmt: skip

    def fsvf_for(self, unit: int, rater: str | None = None) -> StateValueFunction:
        """The FSVF of ``unit`` as the loop uses it (loaded from the store on first use), in the
        shared set or ``rater``'s."""
        return self._fsvf(unit, self._set_of(rater))

    def _set_of(self, rater: str | None) -> _KnowledgeSet:
        """``rater``'s set (None: the shared one); a rater new to the robot starts from a copy of
        the shared SOM, and each unit from the shared set's FSVF, scores and trajectory."""
        ks = self._sets.get(rater)
        if ks is None:
            som = self.store.load_som(self.som_params, rater) or SelfOrganizingMap.from_arrays(
                self.som_params, self._shared.som.to_arrays()
            )
            ks = self._sets[rater] = _KnowledgeSet(rater, som)
        return ks

    def _stored_fsvf(self, unit: int, ks: _KnowledgeSet) -> StateValueFunction | None:
        stored = self.store.load_fsvf(unit, self.fsvf_params, ks.rater)
        if stored is None and ks.rater is not None:  # from the shared knowledge, as it is now
            shared = self._shared.fsvfs.get(unit) or self._stored_fsvf(unit, self._shared)
            if shared is not None:
                stored = StateValueFunction.from_arrays(self.fsvf_params, shared.to_arrays())
        return stored

    def _fsvf(self, unit: int, ks: _KnowledgeSet | None = None) -> StateValueFunction:
        ks = ks or self._active
        if unit not in ks.fsvfs:
            ks.fsvfs[unit] = self._stored_fsvf(unit, ks) or StateValueFunction(self.fsvf_params)
        return ks.fsvfs[unit]

    def _recent_scores(
        self, unit: int, ks: _KnowledgeSet | None = None
    ) -> collections.deque[float]:
        ks = ks or self._active
        if unit not in ks.recent:
            n = self.fsvf_params.baseline_window
            scores = self.store.recent_scores(unit, n, ks.rater)
            if len(scores) < n and ks.rater is not None:
                # A rater's window starts as the shared unit's and fills with their own: the
                # same after a restart as in memory (the shared scores before theirs).
                shared = list(self._recent_scores(unit, self._shared))
                scores = shared[len(shared) - (n - len(scores)) :] + scores if shared else scores
            ks.recent[unit] = collections.deque(scores, maxlen=n)
        return ks.recent[unit]

    def _best_trajectory(self, unit: int) -> StoredTrajectory | None:
        """The active set's stored trajectory of ``unit``; a rater's set without one has the
        shared set's."""
        stored = self.store.best_trajectory(unit, self._active.rater)
        if stored is None and self._active.rater is not None:
            stored = self.store.best_trajectory(unit)
        return stored

    def _donor(self, unit: int) -> int | None:
        """The unit a fresh ``unit`` starts from: the trained one (a stored trajectory) whose
        reference vector is nearest ``unit``'s, or None (no sharing, or nothing trained)."""
        if self.single_fsvf or not self.trial_params.share_with_nearest:
            return None
        trained = [u for u in self.store.trajectory_units() if u != unit]
        if not trained:
            return None
        ref = self._active.som.reference
        gaps = np.linalg.norm(ref[trained] - ref[unit][None], axis=1)
        return trained[int(np.argmin(gaps))]

    def _start_from(self, unit: int) -> tuple[StateValueFunction, np.ndarray | None, int | None]:
        """``unit``'s FSVF and the trajectory to seed the GA with; a unit never trained starts
        from its nearest trained unit's FSVF, scores and trajectory (measured: most units
        were used once or twice in 100 trials, each starting from nothing)."""
        stored = self._best_trajectory(unit)
        if stored is not None:
            return self._fsvf(unit), np.asarray(stored.trajectory), None
        donor = self._donor(unit)
        if donor is None:
            return self._fsvf(unit), None, None
        given = self._best_trajectory(donor)
        assert given is not None  # trajectory_units() listed it
        ks = self._active
        if unit not in ks.fsvfs and self._stored_fsvf(unit, ks) is None:
            ks.fsvfs[unit] = StateValueFunction.from_arrays(
                self.fsvf_params, self._fsvf(donor).to_arrays()
            )
            if not self._recent_scores(unit):
                self._recent_scores(unit).extend(self._recent_scores(donor))
        return self._fsvf(unit), np.asarray(given.trajectory), donor

    def _arm_now(self) -> np.ndarray:
        return np.array([self.daemon.positions.get(n, 0.0) for n in ARM_JOINTS])

    def run_trial(
        self,
        target: np.ndarray,
        scorer: Scorer | None = None,
        label: str | None = None,
        value_model: ValueModel | None = None,
        proposer: Proposer | None = None,
        chooser: Chooser | None = None,
        rater: str | None = None,
    ) -> TrialResult:
        """One whole trial towards ``target`` on the calling thread (see the module docstring).

        Scores come from ``scorer`` when given (experiments), else from :meth:`submit_score`;
        in pairwise mode choices come from ``chooser``, else from :meth:`submit_choice`.
        ``rater``: with ``[evaluation] per_rater``, whose set of knowledge the trial uses and
        trains, and who alone scores it (None: the shared set, anybody).
        ``label`` is stored with the trial (e.g. the synthetic person's posture). The GA plans
        with the selected unit's FSVF, or with ``value_model`` when given (a study's oracle
        bound). With ``proposer`` (a study's baseline, :mod:`hubotd.planning.baselines`) neither
        the SOM, the FSVFs nor the GA take part: it proposes every candidate and hears every
        score, under the same display, budget and storage as the paper's learner.

        A trial that fails half-way is announced ``aborted`` (with the reason) and aborted in
        the store, later if the store refuses that write too (a full disk: see
        :meth:`write_pending_aborts`), and the exception propagates.
        """
        target = np.asarray(target, dtype=float).reshape(3)
        if (scorer is not None and self.pairwise) or (chooser is not None and not self.pairwise):
            mode = self.evaluation.mode
            raise ValueError(f"{mode} mode takes {'a chooser' if self.pairwise else 'a scorer'}")
        if proposer is not None and self.pairwise:
            raise ValueError("the baselines learn from scores 0-9, not from pairwise choices")
        # The database first says what earlier events said: a trial that failed is aborted.
        self.write_pending_aborts()
        self._round = 0
        try:
            self._active = self._set_of(rater if self.per_rater else None)
            return self._trial(target, scorer, label, value_model, proposer, chooser)
        except BaseException as exc:
            trial, self.current_trial = self.current_trial, None
            if trial is not None:
                self._abort_failed(trial, exc)
            elif _storage_failure(exc):
                log.warning(
                    "no trial started towards %s: %s", show_target(target.tolist()),
                    _failure_reason(exc),
                )  # fmt: skip
            raise

    def _trial(
        self,
        target: np.ndarray,
        scorer: Scorer | None,
        label: str | None,
        value_model: ValueModel | None = None,
        proposer: Proposer | None = None,
        chooser: Chooser | None = None,
    ) -> TrialResult:
        ks = self._active
        unit = 0 if self.single_fsvf or proposer is not None else int(ks.som.winner(target))
        self.current_unit = unit
        fsvf, seed, donor = self._start_from(unit) if proposer is None else (None, None, None)
        target_t = (float(target[0]), float(target[1]), float(target[2]))
        trial = self.store.start_trial(target_t, unit, label=label, rater=ks.rater)
        self.current_trial = trial
        scores: list[float] = []

        def ended(aborted: bool) -> TrialResult:
            self.current_trial = None
            return TrialResult(trial, unit, target_t, tuple(scores), aborted)

        # Every trial starts from the arm's rest pose (the configured safe positions), planned
        # from the pose as commanded: starting from wherever the arm was measured would let the
        # start drift by the arrival tolerance trial after trial, and the 300-trial experiment's
        # scores rose with that drift (the person judges paths from the rest pose).
        q0 = self.rest.copy()
        self._move_to(q0)
        ga: InteractiveGA | None = None
        if proposer is None:
            assert fsvf is not None
            planner_value = fsvf if value_model is None else value_model
            ga = InteractiveGA(
                self.iga_params, self.chain.positions, planner_value, self.limits, self.rng
            )
            ga.start(q0, target, seed_trajectory=seed)
        else:
            proposer.begin(q0, target)
        started: dict[str, Any] = {"event": "started", "trial": trial, "unit": unit,
                                   "target": target.tolist()}  # fmt: skip
        if donor is not None:
            started["from_unit"] = donor
        if ks.rater is not None:
            started["rater"] = ks.rater
        self.events(started)
        best_score, best_traj, h_max = math.inf, None, self.iga_params.max_human_evaluations
        shown: list[np.ndarray] = []  # this trial's displayed hand paths
        displayed: list[np.ndarray] = []  # and trajectories: pairwise evaluates candidates late
        choices: list[tuple[int, int, str]] = []  # pairwise: (A, B, choice), 0-based candidates
        learned: set[int] = set()  # pairwise: the candidates the learner was given a score of
        evaluate = chooser if self.pairwise else scorer
        for h in range(1, h_max + 1):
            if self._stop.is_set():
                break
            self._round = h
            fitness: float | None = None
            if ga is not None:
                candidate, fitness = ga.evolve()
                if shown:
                    candidate, fitness = ga.best_distinct(shown)
                hand_path = ga.hand_path(candidate)
            else:
                assert proposer is not None
                candidate = np.asarray(proposer.propose(), dtype=float)
                hand_path = np.asarray(self.chain.positions(candidate))
            shown.append(hand_path)
            displayed.append(candidate)
            why = self._arm_unavailable(trial)
            if why:  # a faulted arm would display nothing and be scored for it
                log.warning("trial %d: %s; trial aborted", trial, why)
                self.store.abort_trial(trial)
                self.events({"event": "aborted", "trial": trial, "h": h, "reason": why})
                return ended(True)
            shown_from = time.monotonic()
            self._display(candidate)
            shown_to = time.monotonic()
            if self.daemon.state is not DaemonState.RUNNING:  # e-stopped: the trial ends here
                log.warning(
                    "trial %d: the robot is %s; trial aborted", trial, self.daemon.state.value
                )
                self.store.abort_trial(trial)
                self.events({"event": "aborted", "trial": trial, "h": h})
                return ended(True)
            # A pairwise trial's first candidate has nothing to be compared with: it is shown,
            # and judged against the second.
            asks = not (self.pairwise and h == 1)
            if evaluate is None and asks:  # awaiting before the event: a client may answer
                with self._lock:
                    self._awaiting = (trial, h)
                    self._answered = set()
                    self._shown_at = time.monotonic()
                    self._trial_rater = ks.rater
            # "display": when the arm showed it (time.monotonic(), the clock of state/joints'
            # "t"), so that a client can replay what it measured then without moving the arm.
            announced: dict[str, Any] = {
                "event": "candidate", "trial": trial, "h": h, "H": h_max, "unit": unit,
                "fitness": fitness, "awaiting_score": evaluate is None and not self.pairwise,
                "panel": self.panel, "display": [shown_from, shown_to],
            }  # fmt: skip
            if self.pairwise:
                announced["awaiting_choice"] = evaluate is None and asks
                if h > 1:
                    announced["versus"] = h - 1
            self.events(announced)
            answer: _Answer | None
            if evaluate is None:
                if not asks:
                    self._move_to(q0)
                    continue
                answer = self._wait_panel(trial, h)
            else:
                given = evaluate(trial, h, candidate, hand_path)
                if not asks:
                    self._move_to(q0)
                    continue
                if given is None:  # the evaluator skipped it: nothing stored, nothing learned
                    if proposer is not None:
                        proposer.tell(candidate, None)
                    self.events({"event": "skipped", "trial": trial, "h": h})
                    self._move_to(q0)
                    continue
                answer = self._given(trial, h, given)
            if answer is None:
                log.warning("trial %d: no answer for candidate %d; trial aborted", trial, h)
                self._move_to(q0)
                self.store.abort_trial(trial)
                self.events({"event": "aborted", "trial": trial, "h": h})
                return ended(True)
            if self.pairwise:
                # Every rater's choice between the candidate before (A) and this one (B), then
                # the trial's choices fitted again: the candidates not yet evaluated (the first
                # one with the first choice, then this one) are given their estimate.
                choices.extend((h - 2, h - 1, c) for c in answer.choices)
                estimate = self._choice_scores(h, choices)
                for k in [k for k in range(h) if k not in learned]:
                    own = answer if k == h - 1 else _Answer(trial, k + 1, 0.0, [], ratings=())
                    own.value = float(estimate[k])
                    self._learn(own, displayed[k], shown[k], unit, fsvf, proposer)
                    learned.add(k)
                    scores.append(own.value)
                    self.events({"event": "scored", "trial": trial, "h": k + 1,
                                 "score": own.value, "raters": own.raters})  # fmt: skip
                self._move_to(q0)
                continue
            value = answer.value
            self._learn(answer, candidate, hand_path, unit, fsvf, proposer)
            scores.append(value)
            self.events({"event": "scored", "trial": trial, "h": h, "score": value,
                         "raters": answer.raters})  # fmt: skip
            self._move_to(q0)  # back to the start for the next candidate
            if value < best_score:
                best_score, best_traj = value, candidate
            if value == 0:
                break
        if self.pairwise and learned:
            # The best is the one all of the trial's choices rank first (ties: the earliest).
            final = self._choice_scores(len(displayed), choices)
            k = min(learned, key=lambda i: (final[i], i))
            best_score, best_traj = float(final[k]), displayed[k]
        if proposer is not None:
            proposer.end()
        som_before = ks.som.to_arrays()
        if not self.single_fsvf and proposer is None:
            ks.som.update(target)  # eq. 5, after the trial
        if best_traj is None:  # stopped before any score
            self.store.abort_trial(trial)
            self.events({"event": "aborted", "trial": trial, "h": 0})
            return ended(True)
        try:
            self.store.finish_trial(
                trial,
                round(best_score),
                best_traj,
                None if self.single_fsvf or proposer is not None else ks.som,
                replace=self.trial_params.stored_trajectory,
            )
        except BaseException:
            # Not stored: the map in memory is trained once per finished trial, as the stored
            # one is, so this trial's update goes.
            ks.som.reference[...] = som_before["reference"]
            ks.som.updates = int(som_before["updates"])
            raise
        self.events({"event": "finished", "unit": unit, "trial": trial, "best_score": best_score})
        return ended(False)

    def _choice_scores(self, n: int, choices: list[tuple[int, int, str]]) -> np.ndarray:
        e = self.evaluation
        return choice_scores(n, choices, scale=e.pairwise_scale, alpha=e.pairwise_alpha)

    def _given(self, trial: int, h: int, given: object) -> _Answer:
        """An experiment evaluator's answer, checked: a score, or in pairwise mode a choice."""
        if self.pairwise:
            if not isinstance(given, str) or given not in CHOICES:
                raise ValueError(f"chooser gave {given!r}: expected 'a', 'same', 'b' or None")
            rating = Rating(UNKNOWN, choice=given, versus=h - 1)
            return _Answer(trial, h, 0.0, [UNKNOWN], ratings=(rating,), choices=[given])
        if isinstance(given, bool) or not isinstance(given, int) or not 0 <= given <= 9:
            raise ValueError(f"scorer gave {given!r}: expected an integer 0 .. 9 or None")
        return _Answer(trial, h, given, [UNKNOWN])

    def _learn(
        self,
        answer: _Answer,
        candidate: np.ndarray,
        hand_path: np.ndarray,
        unit: int,
        fsvf: StateValueFunction | None,
        proposer: Proposer | None,
    ) -> None:
        """Give the learner one candidate's value (eq. 9 on its unit's FSVF, or a baseline's
        proposer) and store it, with its ratings and the FSVF, in one transaction."""
        value = answer.value
        if fsvf is None:  # a baseline: no FSVF to update or store
            self._commit(answer, candidate, hand_path)
            assert proposer is not None
            proposer.tell(candidate, value)
            return
        weights = fsvf.weights.copy()
        recent = self._recent_scores(unit)
        if not self.freeze_fsvf:
            baseline = None
            if self.fsvf_params.target == "baseline":
                # A unit's first score has nothing to be better or worse than.
                baseline = statistics.fmean(recent) if recent else float(value)
            fsvf.update(hand_path, value, baseline)  # eq. 9

        def undo(f: StateValueFunction = fsvf, w: np.ndarray = weights) -> None:
            # Not committed: the FSVF in memory must not keep what the store never got.
            f.weights[...] = w

        self._commit(answer, candidate, hand_path, unit, fsvf, undo)
        recent.append(value)

    def _commit(
        self,
        answer: _Answer,
        candidate: np.ndarray,
        hand_path: np.ndarray,
        unit: int | None = None,
        fsvf: StateValueFunction | None = None,
        undo: Callable[[], None] | None = None,
    ) -> None:
        """Store a score (with ``unit``'s updated FSVF, if any: one transaction) and only then
        answer its sender.

        When the store refuses, ``undo`` takes back what memory already learned, the sender
        hears why (a full disk: "not stored"), and the trial fails: a ValueError (the store's
        check of a value) as a RuntimeError naming the candidate, anything else as itself.
        """
        # A panel's mean is stored as its nearest integer (a half to the even one) beside the
        # exact value the learner was given.
        score = round(answer.value)
        exact = None if score == answer.value else float(answer.value)
        error = ""
        try:
            self.store.record_evaluation(
                answer.trial, answer.h, score, candidate, fsvf_unit=unit, fsvf=fsvf,
                hand_path=hand_path, value=exact, ratings=answer.ratings,
            )  # fmt: skip
        except BaseException as exc:
            if undo is not None:
                undo()
            error = str(exc) or type(exc).__name__
            if _storage_failure(exc):  # the sender hears it was not stored, and why
                error = f"not stored: {_failure_reason(exc)}; the trial is aborted"
            if not isinstance(exc, ValueError):
                raise
        finally:
            if answer.last is not None:  # the sender is answered only after the commit
                answer.last.error = error
                answer.last.done.set()
        if error:
            raise RuntimeError(f"trial {answer.trial} h {answer.h}: {error}")

    def _arm_temperatures(self) -> dict[str, float]:
        temps: dict[str, float] = {}
        for bus in self.daemon.buses:
            for name, state in bus.states().items():
                if name in ARM_JOINTS and math.isfinite(state.temperature):
                    temps[name] = state.temperature
        return temps

    def _arm_unavailable(self, trial: int) -> str:
        """Why the arm cannot display now ("" when it can), after a thermal pause if needed."""
        why = self.daemon.stopped_part_of(ARM_JOINTS)
        if why:
            return why
        p = self.trial_params
        temps = self._arm_temperatures()
        hot = {n: t for n, t in temps.items() if t >= p.pause_above_c}
        if not hot:
            return ""
        name, temp = max(hot.items(), key=lambda kv: kv[1])
        log.info("trial %d: %s at %.0f °C; pausing until the arm is at %.0f °C",
                 trial, name, temp, p.resume_below_c)  # fmt: skip
        self.events({"event": "cooling", "trial": trial, "joint": name, "temperature": temp,
                     "resume_below_c": p.resume_below_c})  # fmt: skip

        def cool() -> bool:
            now = self._arm_temperatures()
            return self._stop.is_set() or all(t <= p.resume_below_c for t in now.values())

        if not self.waiter.wait_until(cool, p.cooling_timeout_s):
            return f"the arm did not cool to {p.resume_below_c:g} °C in {p.cooling_timeout_s:g} s"
        return self.daemon.stopped_part_of(ARM_JOINTS) or ""

    def _wait_panel(self, trial: int, h: int) -> _Answer | None:
        """The raters' scores of candidate ``h``, until the panel is full or the score timeout.

        Each score but the one that fills the panel is stored as it comes (its sender is
        answered then); that last one is stored with the evaluation, in its transaction. At the
        timeout the scores that came are the answer; with none, None (the trial aborts)."""
        deadline = time.monotonic() + self.score_timeout
        got: list[_Pending] = []
        try:
            while not self._stop.is_set() and time.monotonic() < deadline:
                try:
                    pending = self._scores.get(timeout=0.2)
                except queue.Empty:
                    continue
                if (pending.trial, pending.h) != (trial, h):
                    pending.error = f"stale: trial {pending.trial} h {pending.h}"
                    pending.done.set()
                    continue
                if any(p.rater == pending.rater for p in got):  # two sent at once
                    pending.error = _repeated(pending.rater, trial, h)
                    pending.done.set()
                    continue
                with self._lock:
                    self._answered.add(pending.rater)
                got.append(pending)
                if len(got) == self.panel:
                    return self._answer(trial, h, got, last=pending)
                if not self._store_rating(pending):
                    got.remove(pending)
                    with self._lock:
                        self._answered.discard(pending.rater)
                    continue
                self.events({"event": "rated", "trial": trial, "h": h, "rater": pending.rater,
                             "raters": [p.rater for p in got], "panel": self.panel})  # fmt: skip
            return self._answer(trial, h, got, last=None) if got else None
        finally:
            with self._lock:
                self._awaiting = None
                self._answered = set()
                self._trial_rater = None

    def _rating(self, pending: _Pending) -> Rating:
        seconds = max(0.0, pending.received - self._shown_at)
        if pending.choice is not None:
            return Rating(pending.rater, choice=pending.choice, versus=pending.h - 1,
                          seconds=seconds)  # fmt: skip
        return Rating(pending.rater, score=pending.score, seconds=seconds)

    def _answer(self, trial: int, h: int, got: list[_Pending], last: _Pending | None) -> _Answer:
        scores = [p.score for p in got if p.score is not None]
        value: float = 0.0  # pairwise: the fit of the trial's choices gives it
        if scores:
            value = scores[0] if len(scores) == 1 else statistics.fmean(scores)
        ratings = () if last is None else (self._rating(last),)
        choices = [p.choice for p in got if p.choice is not None]
        return _Answer(trial, h, value, [p.rater for p in got], ratings, last, choices)

    def _store_rating(self, pending: _Pending) -> bool:
        """Store one panel member's score on its own and answer its sender; False when the
        store refused it (the sender hears why, and the candidate waits on)."""
        try:
            self.store.record_rating(pending.trial, pending.h, self._rating(pending))
        except (ValueError, KnowledgeStoreError, sqlite3.Error, OSError) as exc:
            pending.error = str(exc) or type(exc).__name__
            if _storage_failure(exc):
                pending.error = f"not stored: {_failure_reason(exc)}"
            return False
        finally:
            pending.done.set()
        return True

    @property
    def last_display(self) -> np.ndarray:
        """The arm as measured while the last candidate was displayed: ``(k, 4)`` joint angles.

        One row per look of the waiter (each control cycle in lockstep), from the submission
        (the start pose) to the arrival. What the robot showed, as its encoders saw it: an
        experiment's synthetic person judges this, not the plan.
        """
        if not self._displayed:
            return np.empty((0, len(ARM_JOINTS)))
        return np.array(self._displayed)

    def _display(self, trajectory: np.ndarray) -> None:
        waypoints = tuple(dict(zip(ARM_JOINTS, map(float, q), strict=True)) for q in trajectory)
        self._displayed = []
        self.daemon.submit(MoveJoints(waypoints))
        self._wait_arrival(trajectory[-1], record=self._displayed)
        self._wait_settled(self._displayed)

    def _wait_settled(self, record: list[list[float]]) -> None:
        """Go on recording until the arm has come to rest: the display a person sees ends where
        the hand stops, not where it first came within the arrival tolerance (0.03 rad, ~1.5 cm
        at the hand: scored there, every display missed the target by ~8 mm it does not miss)."""
        positions = self.daemon.positions
        still = [0]

        def settled() -> bool:  # once per cycle in lockstep
            if self.daemon.state is not DaemonState.RUNNING:
                return True
            now = [positions.get(n, 0.0) for n in ARM_JOINTS]
            moved = max(abs(a - b) for a, b in zip(now, record[-1], strict=True)) if record else 1
            record.append(now)
            still[0] = still[0] + 1 if moved < _SETTLED_RAD else 0
            return still[0] >= _SETTLED_CYCLES

        self.waiter.wait_until(settled, _SETTLE_TIMEOUT_S)

    def _move_to(self, q: np.ndarray) -> None:
        self.daemon.submit(MoveJoints((dict(zip(ARM_JOINTS, map(float, q), strict=True)),)))
        self._wait_arrival(q)

    def _wait_arrival(
        self, q: np.ndarray, tolerance: float = 0.03, record: list[list[float]] | None = None
    ) -> None:
        goal = [float(v) for v in q]
        positions = self.daemon.positions

        def arrived() -> bool:  # once per cycle in lockstep: plain floats, not numpy
            if self.daemon.state is not DaemonState.RUNNING:
                return True  # nothing more will move: the caller looks at the state
            now = [positions.get(n, 0.0) for n in ARM_JOINTS]
            if record is not None:
                record.append(now)
            return all(abs(v - g) < tolerance for v, g in zip(now, goal, strict=True))

        if not self.waiter.wait_until(arrived, self.display_timeout):
            log.warning("the arm did not reach %s within %.1f s", np.round(q, 3).tolist(),
                        self.display_timeout)  # fmt: skip
