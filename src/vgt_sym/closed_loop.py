"""The one closed loop: computed force control (paper Eqs. 20-21) on the plant
``M qdd + C = F + F_d`` (docs/conventions.md, Eq. 24), for any controller.

``simulate(model, problem, controller, integrator)`` runs a :class:`Problem` (the joint
reference, the task path, the disturbance, the start state) with a controller object from
:mod:`vgt_sym.controllers` on the plant integrated by ``integrator`` and returns one
:class:`Result`. Controllers choose the gain matrices
``Kp``, ``Kv`` of Eq. 21 at every step; the plant is always a generated step of
``generated/``: the baked ``vgt_cfc_step_<integrator>`` for a loaded model, the parametric
``vgt_p_cfc_step_<integrator>`` (the controller's and the plant's parameters as inputs) for a
``model.with_params(...)`` or a :class:`~vgt_sym.perturbation.Perturbation` (payload, model
error, encoder, actuator limit). Explicit and semi-implicit Euler apply the force of the
step's start over the step, as a sampled controller does; RK4 integrates the continuous closed
loop. The integrators are those the manifest lists (:func:`integrators`).

What a controller implements (:class:`Controller`): ``name``, ``divergence_hint`` and
``start(plant) -> advance``, where ``advance(k0, k1)`` fills the steps ``k0 <= k < k1`` of the
:class:`Plant`: the states ``x[k + 1]``, the forces ``F[k]`` and the gains ``Kp[k]``, ``Kv[k]``.
It does so through the plant: :meth:`Plant.apply` (gains known in advance, run in the generated
``mapaccum`` C loop, ``sim_chunk`` steps a call), :meth:`Plant.step` (one generated step, for
gains computed from the state in Python), or its own compiled loop (the GA, in C). The loop here
validates the inputs, calls ``advance`` chunk by chunk (progress), stops at the first state that
is not finite (:class:`~vgt_sym.errors.SimulationDivergedError`, the one divergence error) and
flags strokes that leave the stroke box.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import casadi as ca
import numpy as np

from .data import Data, data_for
from .errors import (
    GeneratedCodeError,
    InvalidInputError,
    NotAssembledError,
    SimulationDivergedError,
)
from .evaluate import FunctionBuffer
from .loader import mapaccum
from .manifest import regenerate_command
from .model import Model
from .parametric import ParametricModel, _values_of
from .perturbation import EXACT, Perturbation, quantise
from .validate import as_array, as_float, as_int, as_rows, as_seed, as_times, check_choice, frozen

STEP_PREFIX = "vgt_cfc_step_"
P_STEP_PREFIX = "vgt_p_cfc_step_"  # the parametric steps (controller and plant models as inputs)
PROGRESS_CHUNK = 100  # steps per advance() call when a progress callback is given
ETA = 2.0  # N: docs/conventions.md's disturbance bound


def integrators(model: Model) -> tuple[str, ...]:
    """The plant integrators of ``model``: one per generated ``vgt_cfc_step_<name>`` function,
    in the manifest's order (``("euler", "semi_implicit", "rk4")`` today)."""
    return tuple(f["name"][len(STEP_PREFIX):] for f in model.manifest["functions"]
                 if f["name"].startswith(STEP_PREFIX) and not f["name"].endswith("_acc"))


def gain_delay(model: Model, integrator: str, max_steps: int = 8) -> int:
    """How many steps ahead the position first depends on the gains, read from the generated
    step's symbolic form: 2 for explicit Euler (``q_{k+1} = q_k + dt qd_k``), 1 for
    semi-implicit Euler and RK4."""
    f = model.symbolic(STEP_PREFIX + integrator)
    args = dict(zip([f.name_in(i) for i in range(f.n_in())], f.sx_in()))
    gains = ca.vertcat(ca.vec(args["Kp"]), ca.vec(args["Kv"]))
    x = args["x"]
    for h in range(1, max_steps + 1):
        x = f.call({**args, "x": x})["x_next"]
        if ca.depends_on(x[:3], gains):
            return h
    raise InvalidInputError(f"the {integrator} step's position does not depend on the gains "
                            f"within {max_steps} steps")


def disturbance(n_steps: int, seed: int, eta: float = ETA) -> np.ndarray:
    """(n_steps, 3) disturbance forces, each component uniform in [-eta, eta] N, a new draw
    every step (docs/conventions.md). ``seed``: a whole number in [0, 2**63 - 1]."""
    n = as_int(n_steps, "n_steps", minimum=0)
    seed = as_seed(seed)
    eta = as_float(eta, "eta", nonnegative=True)
    return np.random.default_rng(seed).uniform(-eta, eta, size=(n, 3))


@dataclass(frozen=True, eq=False)
class Problem:
    """What to simulate, checked field by field on construction (SI units); the same problem
    serves every controller and integrator.

    ``t`` (N,): uniformly spaced sample times [s]; ``q_d``, ``qd_d``, ``qdd_d`` (N, 3): the joint
    reference at those times; ``p_task`` (N, 2): the desired tool positions [m] (needed by
    controllers that look at the task, the GA); ``fd`` (N - 1, 3): the disturbance force of each
    step [N] (default none; :func:`disturbance` draws the conventions'); ``x0`` (6,): the start
    state ``(q, qdot)`` (default: at rest at ``q_d[0]``, docs/conventions.md). All are kept as
    read-only copies.
    """

    t: np.ndarray
    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    p_task: np.ndarray | None = None
    fd: np.ndarray | None = None
    x0: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = as_times(self.t, "t")
        n = t.shape[0]
        steps = np.diff(t)
        dt = float(steps.mean())
        if np.max(np.abs(steps - dt)) > 1e-9 * max(dt, 1.0):
            k = int(np.argmax(np.abs(steps - dt)))
            raise InvalidInputError(
                f"t must be uniformly spaced (one control step dt), but t[{k + 1}] - t[{k}] = "
                f"{float(steps[k])!r} s differs from the mean step {dt!r} s")
        put = object.__setattr__
        put(self, "t", frozen(t))
        # one (N, 9) block, the layout of the generated steps' `ref`; q_d, ... are views of it
        ref = np.empty((n, 9))
        names = ("q_d", "qd_d", "qdd_d")
        blocks = ref.view("V24")  # a row's three 8-byte values as one item: copies twice as fast
        for i, name in enumerate(names):
            blocks[:, i] = as_rows(getattr(self, name), 3, name, rows=n)[0].view("V24")[:, 0]
        ref.setflags(write=False)
        put(self, "_ref", ref)
        for i, name in enumerate(names):
            put(self, name, ref[:, 3 * i:3 * i + 3])
        if self.p_task is not None:
            put(self, "p_task", frozen(as_rows(self.p_task, 2, "p_task", rows=n)[0]))
        fd = (np.zeros((n - 1, 3)) if self.fd is None
              else as_array(self.fd, (n - 1, 3), "fd (one disturbance row per step)"))
        put(self, "fd", frozen(fd))
        x0 = (np.r_[ref[0, :3], 0.0, 0.0, 0.0] if self.x0 is None
              else as_array(self.x0, (6,), "x0 (the start state (q, qdot))"))
        put(self, "x0", frozen(x0))
        put(self, "_dt", dt)

    @property
    def dt(self) -> float:
        """The control step [s] (the mean of the sample spacings)."""
        return self._dt  # type: ignore[attr-defined]

    @property
    def n_steps(self) -> int:
        return self.t.shape[0] - 1

    @property
    def ref(self) -> np.ndarray:
        """(N, 9) rows ``(q_d, qd_d, qdd_d)`` (read-only), the layout of the generated steps'
        ``ref`` input."""
        return self._ref  # type: ignore[attr-defined]


@dataclass(frozen=True)
class StrokeExit:
    """The first sample at which a stroke is outside [s_min, s_max]."""

    t: float  # [s]
    step: int  # sample index
    stroke: int  # 0, 1, 2 for s1, s2, s3
    value: float  # [m]
    limit: float  # the limit it passed [m]

    def __str__(self) -> str:
        return (f"s{self.stroke + 1} = {self.value:.6g} m passes its limit {self.limit:g} m at "
                f"t = {self.t:.4g} s (sample {self.step})")


@dataclass(frozen=True, eq=False)
class Result:
    """One closed-loop run. ``q``, ``qd`` (N, 3): the states at the samples ``t`` (state k at
    ``t[k]``); ``F`` (N - 1, 3): the forces of Eq. 20 applied over step k; ``fd`` (N - 1, 3): the
    disturbance; ``Kp``, ``Kv`` (N - 1, 3, 3): the gains of step k (a read-only broadcast view
    where they do not vary, ``gains_vary`` False); ``stroke_exit``: the first sample whose strokes
    leave the stroke box, or None (``left_strokes``); ``extra``: what the controller adds (the
    GA: its predicted ``fitness`` per step, ``horizon``, ``seed``)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    F: np.ndarray
    fd: np.ndarray
    Kp: np.ndarray
    Kv: np.ndarray
    gains_vary: bool
    integrator: str
    controller: str
    wall_s: float
    stroke_exit: StrokeExit | None = None
    extra: dict = field(default_factory=dict)

    @property
    def left_strokes(self) -> bool:
        """True if a stroke left [s_min, s_max] during the run (see ``stroke_exit``)."""
        return self.stroke_exit is not None

    @property
    def dt(self) -> float:
        return float(np.diff(self.t).mean())

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second of the loop (above 1: faster than real time)."""
        span = float(self.t[-1] - self.t[0])
        return span / self.wall_s if self.wall_s > 0 else float("inf")


class Plant:
    """The plant of one run, handed to a controller's ``start``: the problem, the output arrays
    (``x`` (N, 6) with ``x[0]`` the start state, ``F`` (N - 1, 3), ``Kp``, ``Kv``
    (N - 1, 3, 3) row-major, ``extra``), the generated step to advance them with and the
    :class:`~vgt_sym.data.Data` of the run (``data``: its buffers, the GA's library).

    The step is the baked ``vgt_cfc_step_<integrator>`` for a loaded model with nothing
    perturbed, else the parametric ``vgt_p_cfc_step_<integrator>`` (``parametric`` True): for a
    :class:`~vgt_sym.parametric.ParametricModel` (controller and plant at its parameters) and
    for a :class:`~vgt_sym.perturbation.Perturbation` that is not exact (``p_ctrl``,
    ``p_plant``, ``F_max``, the encoder of the perturbation). ``observed(k)`` is the state the
    controller sees at step k (the encoder's reading)."""

    def __init__(self, model: Model, problem: Problem, integrator: str,
                 data: Data | None = None, perturbation: Perturbation | None = None):
        self.model = model
        self.data = data_for(model, data)
        self.problem = problem
        self.integrator = integrator
        self.dt = problem.dt
        self.n_steps = problem.n_steps
        self.ref = problem.ref
        n, m = problem.t.shape[0], problem.n_steps
        self.x = np.full((n, 6), np.nan)  # NaN until written: a run stopped early shows so
        self.x[0] = problem.x0
        self.F = np.empty((m, 3))
        # per-step gains (left unallocated in memory until written; hold_gains replaces them)
        self.Kp = np.empty((m, 3, 3))
        self.Kv = np.empty((m, 3, 3))
        self.gains_vary = True
        self.extra: dict = {}
        self._single = None
        pert = EXACT if perturbation is None else perturbation
        if not isinstance(pert, Perturbation):
            raise InvalidInputError(f"perturbation must be a vgt_sym.perturbation.Perturbation, "
                                    f"not {type(pert).__name__}")
        self.perturbation = pert
        self.parametric = isinstance(model, ParametricModel) or not pert.exact
        self._base = model.base if isinstance(model, ParametricModel) else model
        self._fixed: dict[str, np.ndarray] = {}  # the parametric step's constant inputs
        self._qm = None  # the encoder's last reading (parametric steps with an encoder)
        self._enc = pert.enc
        self.step_name = (P_STEP_PREFIX if self.parametric else STEP_PREFIX) + integrator
        if self.parametric:
            names = {f["name"] for f in model.manifest["functions"]}
            if self.step_name not in names:
                raise GeneratedCodeError(
                    f"{model.generated_dir} has no {self.step_name} (the parametric closed "
                    f"loop): it was generated by an older vgt_sym; regenerate it with "
                    f"{regenerate_command('GEOMETRY', model.generated_dir)}")
            f = self._base.function(self.step_name)
            ins = {f.name_in(i) for i in range(f.n_in())}
            if self._enc > 0 and "qm" not in ins:
                raise InvalidInputError(
                    f"encoder_resolution needs a sampled integrator (euler or semi_implicit): "
                    f"{integrator} evaluates the control law between the samples")
            p = np.asarray(model.p if isinstance(model, ParametricModel)
                           else _nominal_p(model), dtype=float)
            self._fixed = {"F_max": np.array([pert.f_max]), "p_ctrl": pert.p_ctrl(p),
                           "p_plant": pert.p_plant(p),
                           **({"enc": np.array([self._enc])} if "qm" in ins else {})}
            if "qm" in ins:
                q0 = self.x[0, :3]
                self._qm = quantise(q0, self._enc) if self._enc > 0 else q0.copy()
            if not pert.exact:
                self.extra["perturbation"] = pert.as_dict()

    def hold_gains(self, kp: np.ndarray, kv: np.ndarray) -> None:
        """Record fixed gains as read-only views (no per-step copies)."""
        self.Kp = np.broadcast_to(frozen(kp), (self.n_steps, 3, 3))
        self.Kv = np.broadcast_to(frozen(kv), (self.n_steps, 3, 3))
        self.gains_vary = False

    def observed(self, k: int) -> np.ndarray:
        """The state ``(q, qdot)`` the controller sees at step ``k`` (the next step to run):
        ``x[k]``, or with an encoder its reading of q and the backward difference of the
        readings (:mod:`vgt_sym.perturbation`), the values the generated step uses."""
        if self._enc > 0:
            qm = quantise(self.x[k, :3], self._enc)
            return np.concatenate([qm, (qm - self._qm) / self.dt])
        return self.x[k].copy()

    def apply(self, k0: int, k1: int, kp: np.ndarray, kv: np.ndarray) -> None:
        """Advance steps ``k0 <= k < k1`` with gains known in advance: ``kp``, ``kv`` (3, 3) for
        every step or (k1 - k0, 3, 3), one per step. Runs the generated
        ``<step>_acc`` (``sim_chunk`` steps per C call)."""
        m = k1 - k0
        if m <= 0:
            return
        model = self._base
        name = self.step_name
        try:
            acc = model.function(f"{name}_acc")
        except KeyError:  # the serialized backend has no generated C loop: CasADi's own
            acc = mapaccum(model.function(name), f"{name}_acc",
                           int(model.manifest.get("sim_chunk", 500)))
        chunk = acc.size2_out(0)  # x_next: 6 x chunk, one column per step
        # Column-major (r x c*K) blocks of CasADi == row-major (K, c, r): matrices transposed.
        kp_t = np.ascontiguousarray(np.broadcast_to(kp, (m, 3, 3)).transpose(0, 2, 1))
        kv_t = np.ascontiguousarray(np.broadcast_to(kv, (m, 3, 3)).transpose(0, 2, 1))
        n_pad = -m % chunk

        def pad(a):
            a = np.ascontiguousarray(a)
            return np.concatenate([a, np.repeat(a[-1:], n_pad, axis=0)]) if n_pad else a

        ref = self.ref
        per_step = {"ref": pad(ref[k0:k1]), "ref_next": pad(ref[k0 + 1:k1 + 1]),
                    "Kp": pad(kp_t), "Kv": pad(kv_t), "Fd": pad(self.problem.fd[k0:k1]),
                    "dt": np.full(m + n_pad, self.dt)}
        # the parametric step's constants, one column per step of a chunk (made once per call)
        fixed = {k: np.ascontiguousarray(np.broadcast_to(v, (chunk, v.size)))
                 for k, v in self._fixed.items()}
        in_names = [acc.name_in(i) for i in range(acc.n_in())]
        out_names = [acc.name_out(i) for i in range(acc.n_out())]
        i_qm = in_names.index("qm") if "qm" in in_names else None
        # full chunks write straight into the run's arrays; a padded last chunk into scratch
        x_tail = np.empty((chunk, 6))
        f_tail = np.empty((chunk, 3))
        qm_out = np.empty((chunk, 3))
        x_cur = np.array(self.x[k0], dtype=float)
        buf, trigger = acc.buffer()
        for i, nm in enumerate(in_names):
            if nm in fixed:
                buf.set_arg(i, memoryview(fixed[nm].reshape(-1)))
        if "qm_next" in out_names:
            buf.set_res(out_names.index("qm_next"), memoryview(qm_out.reshape(-1)))
        i_x, i_f = out_names.index("x_next"), out_names.index("F")
        for c0 in range(0, m + n_pad, chunk):
            sl = slice(c0, c0 + chunk)
            full = c0 + chunk <= m
            x_out = self.x[k0 + 1 + c0:k0 + 1 + c0 + chunk] if full else x_tail
            f_out = self.F[k0 + c0:k0 + c0 + chunk] if full else f_tail
            buf.set_arg(0, memoryview(x_cur))
            if i_qm is not None:
                qm_cur = np.array(self._qm, dtype=float)
                buf.set_arg(i_qm, memoryview(qm_cur))
            for i, nm in enumerate(in_names):
                if nm in per_step:
                    buf.set_arg(i, memoryview(per_step[nm][sl].reshape(-1)))
            buf.set_res(i_x, memoryview(x_out.reshape(-1)))
            buf.set_res(i_f, memoryview(f_out.reshape(-1)))
            trigger()
            last = chunk - 1 if full else m - c0 - 1
            if not full:
                rest = m - c0
                self.x[k0 + 1 + c0:k1 + 1] = x_tail[:rest]
                self.F[k0 + c0:k1] = f_tail[:rest]
            if i_qm is not None:
                self._qm = qm_out[last].copy()
            x_cur = x_out[-1].copy()
        if self.gains_vary:
            self.Kp[k0:k1] = kp
            self.Kv[k0:k1] = kv

    def step(self, k: int, kp: np.ndarray, kv: np.ndarray) -> np.ndarray:
        """Advance one step ``k`` from ``x[k]`` with the gains ``kp``, ``kv`` (3, 3) through the
        generated step (for controllers that compute their gains from the state); returns
        ``x[k + 1]``."""
        if self._single is None:
            if self.parametric:  # the run's own buffer, its constants written once
                self._single = FunctionBuffer(self._base.function(self.step_name))
            else:
                self._single = self.data.single(self.step_name)
            f = self._single.function
            self._slots = {f.name_in(i): a for i, a in enumerate(self._single.inputs)}
            self._outs = dict(zip([f.name_out(i) for i in range(f.n_out())],
                                  self._single.outputs))
            for key, v in self._fixed.items():
                self._slots[key][...] = v.reshape(self._slots[key].shape)
        s = self._slots
        s["x"][:] = self.x[k]
        if "qm" in s:
            s["qm"][:] = self._qm
        s["ref"][:] = self.ref[k]
        if "ref_next" in s:
            s["ref_next"][:] = self.ref[k + 1]
        s["Kp"][:] = kp
        s["Kv"][:] = kv
        s["Fd"][:] = self.problem.fd[k]
        s["dt"][...] = self.dt
        self._single()
        out = self._outs
        self.x[k + 1] = out["x_next"]
        self.F[k] = out["F"]
        if "qm_next" in out:
            self._qm = out["qm_next"].copy()
        if self.gains_vary:
            self.Kp[k] = kp
            self.Kv[k] = kv
        return self.x[k + 1]


class Controller(Protocol):
    """What :func:`simulate` needs from a controller (see :mod:`vgt_sym.controllers`).

    ``start`` is called once per run with the :class:`Plant` and returns ``advance(k0, k1)``,
    which fills steps ``k0 <= k < k1`` (``x[k0]`` is set) through ``plant.apply``,
    ``plant.step`` or its own compiled loop. A controller whose gains are fixed calls
    ``plant.hold_gains`` in ``start``. ``divergence_hint`` ends the divergence message.
    """

    name: str
    divergence_hint: str

    def start(self, plant: Plant) -> Callable[[int, int], None]: ...


def _nominal_p(model: Model) -> np.ndarray:
    """The 30 parameters of a loaded model (its manifest's, the order of vgt_params)."""
    return np.array(list(_values_of(model).values()), dtype=float)


def _check_start(model: Model, x0: np.ndarray, data: Data) -> None:
    """The start state must assemble: refused up front, naming x0, rather than reported as a
    divergence at t = 0."""
    try:
        model.passive(x0[:3], data=data)
    except NotAssembledError as exc:
        raise NotAssembledError(f"x0 (the start state): {exc}") from None


def _stroke_exit(model: Model, t: np.ndarray, q: np.ndarray) -> StrokeExit | None:
    lo, hi = model.params.s_min, model.params.s_max
    # column by column: NumPy's axis-0 reductions of (N, 3) are several times slower
    if all(lo[i] <= q[:, i].min() and q[:, i].max() <= hi[i] for i in range(3)):
        return None
    out = (q < lo) | (q > hi)
    k, i = (int(v) for v in np.argwhere(out)[0])
    limit = float(lo[i] if q[k, i] < lo[i] else hi[i])
    return StrokeExit(float(t[k]), k, i, float(q[k, i]), limit)


def simulate(model: Model, problem: Problem, controller: Controller, integrator: str = "euler",
             progress: Callable[[int, int], object] | None = None,
             chunk: int = PROGRESS_CHUNK, *, data: Data | None = None,
             perturbation: Perturbation | None = None) -> Result:
    """Simulate ``problem`` under ``controller`` with the plant's ``integrator`` (one of
    :func:`integrators`): the one closed loop of vgt_sym.

    ``progress(k_done, n_steps)``, if given, is called after every ``chunk`` steps (the
    controller's state is carried between chunks, so the result is bitwise that of one call),
    e.g. a tqdm bar. ``data``: the :class:`~vgt_sym.data.Data` whose buffers (and GA library)
    the run uses, one per thread (default: the model's default data of the calling thread).
    ``perturbation``: a :class:`~vgt_sym.perturbation.Perturbation` (payload, controller model
    error, encoder, actuator limit; issue 11 section 4), run through the parametric step; none
    or an exact one runs the baked step (bitwise the exact-model run). A
    :class:`~vgt_sym.parametric.ParametricModel` runs the parametric step at its parameters.
    Raises :class:`~vgt_sym.errors.SimulationDivergedError` at the first state
    that is not finite, :class:`~vgt_sym.errors.NotAssembledError` for a start state that does
    not assemble, :class:`~vgt_sym.errors.InvalidInputError` for an unknown integrator.
    """
    if not isinstance(problem, Problem):
        raise InvalidInputError(f"problem must be a vgt_sym.closed_loop.Problem, not "
                                f"{type(problem).__name__}")
    data = data_for(model, data)
    check_choice(integrator, integrators(model), "integrator")
    _check_start(model, problem.x0, data)
    plant = Plant(model, problem, integrator, data, perturbation)
    advance = controller.start(plant)
    m = plant.n_steps
    step = m if progress is None else as_int(chunk, "chunk", minimum=1)
    t0 = time.perf_counter()
    for k0 in range(0, m, step):
        k1 = min(m, k0 + step)
        advance(k0, k1)
        states = plant.x[k0 + 1:k1 + 1]
        if not np.isfinite(states).all():
            k = k0 + 1 + int(np.flatnonzero(~np.isfinite(states).all(axis=1))[0])
            raise SimulationDivergedError(
                f"the closed loop diverged at t = {problem.t[k]:.4g} s (step {k}) with the "
                f"{integrator} integrator, dt = {problem.dt:g} s and the "
                f"{controller.name} controller: {controller.divergence_hint}")
        if progress is not None:
            progress(k1, m)
    wall = time.perf_counter() - t0
    x = plant.x
    for a in (x, plant.F, plant.Kp, plant.Kv, *plant.extra.values()):
        if isinstance(a, np.ndarray) and a.flags.writeable:
            a.setflags(write=False)
    return Result(t=problem.t, q=x[:, :3], qd=x[:, 3:], F=plant.F, fd=problem.fd,
                  Kp=plant.Kp, Kv=plant.Kv, gains_vary=plant.gains_vary,
                  integrator=integrator, controller=controller.name, wall_s=wall,
                  stroke_exit=_stroke_exit(model, problem.t, x[:, :3]), extra=plant.extra)


def task_error(model: Model, result: Result, p_task: np.ndarray, *,
               data: Data | None = None) -> np.ndarray:
    """(N,) task-space position error |(x, y)(q(t)) - (x_d, y_d)(t)| of the tool point [m]."""
    pose = model.fk(result.q, data=data)
    return np.linalg.norm(pose[:, :2] - np.asarray(p_task), axis=1)


def metrics(model: Model, result: Result, p_task: np.ndarray, *,
            data: Data | None = None) -> dict:
    """docs/conventions.md's error metrics in millimetres (max and RMS over every sample, t = 0
    included) and the largest actuator force."""
    return error_metrics(task_error(model, result, p_task, data=data), result)


def error_metrics(err: np.ndarray, result: Result) -> dict:
    """:func:`metrics` from an already computed (N,) task-space error [m]."""
    return {
        "max_error_mm": float(err.max() * 1e3),
        "rms_error_mm": float(np.sqrt(np.mean(err**2)) * 1e3),
        "max_force_N": float(np.abs(result.F).max()),
        # RMS over the steps of the force vector's length |F|
        "rms_force_N": float(np.sqrt(np.mean(np.sum(result.F**2, axis=1)))),
        "sim_wall_s": result.wall_s,
    }


__all__ = (
    "Controller",
    "Plant",
    "Problem",
    "Result",
    "StrokeExit",
    "disturbance",
    "error_metrics",
    "gain_delay",
    "integrators",
    "metrics",
    "simulate",
    "task_error",
)
