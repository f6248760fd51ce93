"""Explicit per-thread data (issue 8, item 3): every public entry point -- the model methods
(single and batched), the redundancy resolution, the workspace, the closed loop with fixed gains
and the GA -- run from four threads at once gives bit for bit the serial results, each thread
with its own ``Data`` and each with the default data; a ``Data`` is refused with another model.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import vgt_sym
from vgt_sym import Data, InvalidInputError, ga
from vgt_sym import redundancy as rd
from vgt_sym import trajectories as tr
from vgt_sym import workspace as ws
from vgt_sym.cases import FIXED_GAINS
from vgt_sym.closed_loop import Problem, disturbance, simulate
from vgt_sym.controllers import GA, FixedGains

from .conftest import random_q

N_THREADS = 4
N_STEPS = 200  # of case 1 at 1 ms, for the redundancy, the closed loop and the GA


@pytest.fixture(scope="module")
def inputs(model):
    q = random_q(model, 64, seed=11)
    qd = np.random.default_rng(12).uniform(-0.5, 0.5, size=q.shape)
    task = tr.case1(1e-3)
    k = N_STEPS + 1
    return {"q": q, "qd": qd, "pose": model.fk(q), "task": (task.t[:k], task.p[:k],
                                                            task.v[:k], task.a[:k]),
            "fd": disturbance(N_STEPS, seed=3)}


def work(model, inputs, data):
    """Every public entry point once, with ``data`` (None: the default data of the thread that
    runs it); returns what each computed."""
    q, qd, pose = inputs["q"], inputs["qd"], inputs["pose"]
    out = {}
    # the model methods, batched and one state at a time (the fast path)
    out["fk"] = model.fk(q, data=data)
    out["ik"] = model.ik(pose, data=data)
    out["jacobian"] = model.jacobian(q, data=data)
    out["mc"] = model.mc(q, qd, data=data)
    out["fk1"] = [model.fk(r, data=data) for r in q[:16]]
    out["ik1"] = [model.ik(r, data=data) for r in pose[:16]]
    out["jacobian1"] = [model.jacobian(r, data=data) for r in q[:16]]
    out["mc1"] = [model.mc(r, s, data=data) for r, s in zip(q[:16], qd[:16])]
    out["masked"] = model.fk(np.vstack([q[:3], [[0.1, 0.1, 0.9]]]), on_invalid="mask",
                             data=data)
    # the redundancy resolution of a short piece of case 1
    res = rd.resolve(model, *inputs["task"], data=data)
    out["resolve"] = (res.theta, res.q, res.qd, res.qdd, res.cost)
    # the workspace, small settings
    rng = ws.orientation_range(model, n_starts=1, data=data)
    out["orientation_range"] = (rng.theta_min, rng.theta_max, rng.q_min, rng.q_max)
    out["polygon"] = ws.reachable_polygon(model, 200, data=data)
    out["contains"] = ws.contains(model, model.fk(q)[:, :2], n=200, data=data)
    # the closed loop with fixed gains, and the GA with both fitnesses
    problem = Problem(res.t, res.q, res.qd, res.qdd, p_task=res.p, fd=inputs["fd"])
    fixed = simulate(model, problem, FixedGains(*FIXED_GAINS["case1"]), data=data)
    out["fixed"] = (fixed.q, fixed.qd, fixed.F)
    for fitness in ("oracle", "causal"):
        run = simulate(model, problem, GA(fitness=fitness, seed=5), data=data)
        out[f"ga_{fitness}"] = (run.q, run.F, run.Kp, run.Kv, run.extra["fitness"])
    out["decode"] = ga.decode(model, np.arange(ga.GAConfig().n_bits) % 2, data=data)
    return out


def assert_bitwise(got, want, where=""):
    """``got`` equals ``want`` bit for bit (arrays, floats, tuples, lists, dicts, Masked)."""
    if isinstance(want, dict):
        assert got.keys() == want.keys()
        for k in want:
            assert_bitwise(got[k], want[k], f"{where}[{k}]")
    elif isinstance(want, (tuple, list)):
        assert type(got) is type(want) and len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want)):
            assert_bitwise(g, w, f"{where}[{i}]")
    else:  # the same bytes (NaN where NaN), dtype and shape
        g, w = np.asarray(got), np.asarray(want)
        assert g.dtype == w.dtype and g.shape == w.shape, where
        assert np.array_equal(g, w, equal_nan=g.dtype.kind == "f"), f"differs at {where}"
        assert g.tobytes() == w.tobytes(), f"differs at {where}"


@pytest.fixture(scope="module")
def serial(model, inputs):
    return work(model, inputs, model.data())


def run_threads(model, inputs, own_data: bool):
    """``work`` from N_THREADS threads at once (a barrier lines up their starts)."""
    barrier = threading.Barrier(N_THREADS)

    def worker(_):
        data = model.data() if own_data else None
        barrier.wait()
        return work(model, inputs, data), (data or model.default_data())

    with ThreadPoolExecutor(max_workers=N_THREADS) as pool:
        return list(pool.map(worker, range(N_THREADS)))


def test_four_threads_with_their_own_data_match_the_serial_run(model, inputs, serial):
    results = run_threads(model, inputs, own_data=True)
    for out, _ in results:
        assert_bitwise(out, serial)
    datas = [d for _, d in results]
    assert len({id(d) for d in datas}) == N_THREADS


def test_four_threads_with_the_default_data_match_the_serial_run(model, inputs, serial):
    results = run_threads(model, inputs, own_data=False)
    for out, _ in results:
        assert_bitwise(out, serial)
    # each thread made its own default data, none of them the main thread's
    datas = [d for _, d in results]
    assert len({id(d) for d in datas}) == N_THREADS
    assert all(d is not model.default_data() for d in datas)
    # and the serial run with the main thread's default data is the same too
    assert_bitwise(work(model, inputs, None), serial)


def test_default_data_is_one_per_thread_and_given_data_leaves_it_alone(model):
    q = np.array([0.27, 0.26, 0.38])
    assert model.default_data() is model.default_data()
    data = model.data()
    assert data.model is model and isinstance(data, Data) and data is not model.data()

    def fresh_thread():
        before = hasattr(model._local, "data")
        model.fk(q, data=data)  # the given data only: no default data made in this thread
        ws.reachable_polygon(model, 50, data=data)
        return before, hasattr(model._local, "data")

    with ThreadPoolExecutor(max_workers=1) as pool:
        assert pool.submit(fresh_thread).result() == (False, False)
    assert "vgt_fk" in data._single and ("polygon", 50) in data._workspace
    assert "2 single-state buffers" not in repr(model.data())  # a new Data starts empty


def test_a_data_of_another_model_is_refused_by_every_entry_point(model, inputs):
    other = vgt_sym.load()
    theirs = other.data()
    q = inputs["q"]
    t, p, v, a = inputs["task"]
    problem = Problem(t[:5], q[:5], np.zeros((5, 3)), np.zeros((5, 3)), p_task=p[:5])
    calls = {
        "fk (one state)": lambda d: model.fk(q[0], data=d),
        "fk (batch)": lambda d: model.fk(q, data=d),
        "mc": lambda d: model.mc(q[0], q[0] * 0, data=d),
        "ik": lambda d: model.ik(inputs["pose"][0], data=d),
        "closure": lambda d: model.closure(q, data=d),
        "assembles": lambda d: model.assembles(q, data=d),
        "resolve": lambda d: rd.resolve(model, t[:3], p[:3], v[:3], a[:3], data=d),
        "orientation_range": lambda d: ws.orientation_range(model, data=d),
        "reachable_polygon": lambda d: ws.reachable_polygon(model, 50, data=d),
        "simulate": lambda d: simulate(model, problem, FixedGains(np.eye(3), np.eye(3)),
                                       data=d),
        "ga.decode": lambda d: ga.decode(model, np.zeros(144, dtype=int), data=d),
        "ga.library": lambda d: ga.library(model, data=d),
    }
    for name, call in calls.items():
        for bad, why in ((theirs, "belongs to another model"), ("data", "must be a vgt_sym.Data")):
            try:
                call(bad)
            except InvalidInputError as exc:
                assert why in str(exc), f"{name}: {exc}"
            else:
                pytest.fail(f"{name} accepted data={bad!r}")
    with pytest.raises(InvalidInputError, match="must be a vgt_sym Model"):
        Data(object())
