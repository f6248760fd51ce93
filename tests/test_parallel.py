"""Batched evaluation on every core (issue 10, section 4; vgt_sym.parallel): results do not
depend on the thread count (bit for bit, masks and errors included), the threaded path really
runs where it should and not where it should not (small batches, the serialized backend), and
thread counts are validated wherever they are given.
"""

from __future__ import annotations

import os
import threading
import warnings

import numpy as np
import pytest

import vgt_sym
from vgt_sym import InvalidInputError, NotAssembledError, parallel

from .conftest import random_q

# Enough rows for 2 threads of the cheapest function (vgt_closure, 13 operations a state; 3 and
# more of the others), and chunks of uneven lengths.
N = 2 * parallel.min_rows(13) + 5
COUNTS = (2, 3, 7)  # 7: more threads than cores and than N // min_rows of most functions

# Every batched method: (method, the function it evaluates, its arguments).
METHODS = (
    ("passive", "vgt_passive", ("q",)), ("closure", "vgt_closure", ("q",)),
    ("fk", "vgt_fk", ("q",)), ("ik", "vgt_ik", ("pose",)),
    ("loop_residual", "vgt_loop_residual", ("q", "phi")),
    ("passive_rates", "vgt_passive_rates", ("q",)), ("jacobian", "vgt_jacobian", ("q",)),
    ("jacobian_det", "vgt_jacobian_det", ("q",)), ("mass_matrix", "vgt_mass_matrix", ("q",)),
    ("bias", "vgt_bias", ("q", "qd")), ("mc", "vgt_mc", ("q", "qd")),
    ("passive_acc_bias", "vgt_passive_acc_bias", ("q", "qd")),
    ("forward_dynamics", "vgt_forward_dynamics", ("q", "qd", "F")),
    ("kinetic_energy", "vgt_kinetic_energy", ("q", "qd")),
    ("inverse_dynamics", "vgt_inverse_dynamics", ("q", "qd", "qdd")),
    ("task_acc_bias", "vgt_task_acc_bias", ("q", "qd")),
    ("forward_dynamics_jacobian", "vgt_forward_dynamics_jac", ("q", "qd", "F")),
)
PARAMETRIC = tuple(m for m in METHODS if m[0] != "forward_dynamics_jacobian")


@pytest.fixture(scope="module")
def batch(model):
    q = random_q(model, N + 200, seed=21)[:N]
    assert q.shape == (N, 3)
    rng = np.random.default_rng(22)
    return {"q": q, "qd": rng.uniform(-0.5, 0.5, q.shape), "F": rng.uniform(-50, 50, q.shape),
            "qdd": rng.uniform(-2, 2, q.shape), "pose": model.fk(q, threads=1),
            "phi": rng.uniform(-1, 1, (N, 4))}


def bits(x):
    """An array's (or a tuple's) exact bits, NaN payloads included: equal bits, equal values."""
    if isinstance(x, tuple):
        return tuple(bits(v) for v in x)
    a = np.ascontiguousarray(x)
    return a.dtype.str, a.shape, a.tobytes()


def call(model, method, argnames, batch, **kw):
    return getattr(model, method)(*(batch[a] for a in argnames), **kw)


def ran_threaded(data, name) -> bool:
    part = data._parallel
    return (part is not None and isinstance(part.driver, parallel.Driver)
            and name in part.driver._evaluators)


@pytest.mark.parametrize("method,name,argnames", METHODS, ids=[m[0] for m in METHODS])
def test_every_batched_method_is_bitwise_the_same_on_any_thread_count(model, batch, method,
                                                                      name, argnames):
    want = call(model, method, argnames, batch, data=model.data(threads=1))
    for k in COUNTS:
        data = model.data(threads=k)
        got = call(model, method, argnames, batch, data=data)
        assert ran_threaded(data, name), f"{method} with {k} threads stayed serial"
        assert bits(got) == bits(want), f"{method} on {k} threads differs from 1 thread"
        # the keyword of the call overrides the data's count, both ways
        assert bits(call(model, method, argnames, batch, data=data, threads=1)) == bits(want)
        serial = model.data(threads=1)
        assert bits(call(model, method, argnames, batch, data=serial, threads=k)) == bits(want)
        assert ran_threaded(serial, name)


@pytest.mark.parametrize("method,name,argnames", PARAMETRIC, ids=[m[0] for m in PARAMETRIC])
def test_the_parametric_model_is_bitwise_the_same_on_any_thread_count(model, batch, method,
                                                                      name, argnames):
    pm = model.with_params(b=0.1425, m8=1.7)
    kw = {} if method in ("closure", "loop_residual") else {"on_invalid": "mask"}
    want = call(pm, method, argnames, batch, threads=1, **kw)
    data = pm.data(threads=2)
    got = call(pm, method, argnames, batch, data=data, **kw)
    assert ran_threaded(data, name)
    assert bits(got) == bits(want)
    # p is bound: the parametric results are not the baked model's
    if method == "mc":
        assert not np.array_equal(got.value[0], model.mc(batch["q"], batch["qd"])[0])


@pytest.fixture(scope="module")
def faulty(model, batch):
    """The batch with invalid rows spread over every thread's block: NaN and inf inputs,
    strokes that do not assemble, a negative stroke, velocities that overflow the outputs."""
    q, qd, F = batch["q"].copy(), batch["qd"].copy(), batch["F"].copy()
    rows = {"nan_q": 5, "inf_qd": N // 3 + 1, "apart": N // 2, "negative": N - 7,
            "huge_qd": 2 * N // 3 + 3, "nan_F": N - 1}
    q[rows["nan_q"], 1] = np.nan
    qd[rows["inf_qd"], 2] = np.inf
    q[rows["apart"]] = [0.1, 0.1, 0.9]
    q[rows["negative"], 0] = -0.2
    qd[rows["huge_qd"]] = [1e160, -1e160, 1e160]
    F[rows["nan_F"], 0] = np.nan
    return {"q": q, "qd": qd, "F": F, "rows": rows}


@pytest.mark.parametrize("method,argnames", [("mc", ("q", "qd")), ("fk", ("q",)),
                                             ("forward_dynamics", ("q", "qd", "F")),
                                             ("kinetic_energy", ("q", "qd"))])
def test_masks_are_the_same_on_any_thread_count(model, faulty, method, argnames):
    want = call(model, method, argnames, faulty, on_invalid="mask", threads=1)
    expected_bad = {r for k, r in faulty["rows"].items()
                    if k in ("nan_q", "apart", "negative")
                    or (k in ("inf_qd", "huge_qd") and "qd" in argnames)
                    or (k == "nan_F" and "F" in argnames)}
    assert set(np.flatnonzero(~want.valid)) == expected_bad
    for k in COUNTS:
        data = model.data(threads=k)
        got = call(model, method, argnames, faulty, on_invalid="mask", data=data)
        assert ran_threaded(data, f"vgt_{method}")
        assert bits(got.valid) == bits(want.valid)
        assert bits(got.value) == bits(want.value)


def test_errors_name_the_same_first_bad_row_on_any_thread_count(model, batch, faulty):
    rows = faulty["rows"]
    q, qd = faulty["q"].copy(), faulty["qd"].copy()
    # raise mode refuses NaN and inf before evaluating: keep the faults found after it
    q[rows["nan_q"]], qd[rows["inf_qd"]] = q[0], qd[0]
    huge = batch["qd"].copy()
    huge[rows["huge_qd"]] = faulty["qd"][rows["huge_qd"]]
    for (qs, qds), error, row in (((q, qd), NotAssembledError, rows["apart"]),
                                  ((batch["q"], huge), InvalidInputError, rows["huge_qd"])):
        with pytest.raises(error) as one:
            model.mc(qs, qds, threads=1)
        assert f"(row {row} of {N};" in str(one.value)
        for k in COUNTS:
            with pytest.raises(error) as many:
                model.mc(qs, qds, threads=k)
            assert str(many.value) == str(one.value)


def test_small_batches_stay_serial_and_large_ones_get_enough_rows_per_thread(model, batch):
    assert parallel.min_rows(34) == 5883 and parallel.min_rows(13) == 15385
    assert parallel.min_rows(678) == 295
    assert parallel.min_rows(10**6) == parallel.MIN_ROWS_FLOOR == 256
    assert parallel.lanes(2 * 256 - 1, 8, 256) == 1
    assert parallel.lanes(2 * 256, 8, 256) == 2
    assert parallel.lanes(10**6, 3, 256) == 3 and parallel.lanes(10**6, 1, 256) == 1
    ops = {e["name"]: e["ops_cse"] for e in model.manifest["functions"]}
    for method, name, n_min in (("fk", "vgt_fk", parallel.min_rows(ops["vgt_fk"])),
                                ("mc", "vgt_mc", parallel.min_rows(ops["vgt_mc"]))):
        argnames = ("q",) if method == "fk" else ("q", "qd")
        small = {a: batch[a][: 2 * n_min - 1] for a in argnames}
        data = model.data(threads=4)
        assert bits(call(model, method, argnames, small, data=data)) == \
            bits(call(model, method, argnames, small, threads=1))
        assert not ran_threaded(data, name) and name in data._batch
        assert data._parallel.driver is None  # the driver was not even loaded
        large = {a: batch[a][: 2 * n_min] for a in argnames}
        call(model, method, argnames, large, data=data)
        assert ran_threaded(data, name)


def test_one_thread_is_the_serial_path(model, batch):
    data = model.data(threads=1)
    model.mc(batch["q"], batch["qd"], data=data)
    assert data._parallel is None and "vgt_mc" in data._batch  # nothing of vgt_sym.parallel


def test_threaded_calls_from_several_python_threads_at_once(model, batch):
    """Each Python thread with its own Data (the rule of vgt_sym.data), each call on 2 threads
    of its own: every result is the serial one."""
    want = bits(model.mc(batch["q"], batch["qd"], threads=1))
    results, errors = [], []

    def job():
        try:
            data = model.data(threads=2)
            for _ in range(3):
                results.append(bits(model.mc(batch["q"], batch["qd"], data=data)))
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=job) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert len(results) == 12 and all(r == want for r in results)


@pytest.mark.parametrize("bad", [0, -1, 1025, 2.0, 1.5, True, "2", np.float64(2.0)])
def test_thread_counts_are_validated_everywhere(model, batch, bad):
    q1 = batch["q"][0]
    for make in (lambda: model.data(threads=bad), lambda: vgt_sym.Data(model, threads=bad),
                 lambda: model.mc(batch["q"], batch["qd"], threads=bad),
                 lambda: model.mc(q1, batch["qd"][0], threads=bad),  # one state: checked too
                 lambda: model.ik(batch["pose"][:3], threads=bad),
                 lambda: model.closure(batch["q"][:3], threads=bad)):
        with pytest.raises(InvalidInputError, match="threads"):
            make()


def test_the_default_is_the_environment_variable_else_every_core(model, monkeypatch):
    monkeypatch.delenv(parallel.ENV, raising=False)
    assert parallel.available_cores() == len(os.sched_getaffinity(0))
    assert model.data().threads == parallel.available_cores()
    monkeypatch.setenv(parallel.ENV, "3")
    assert model.data().threads == 3 and vgt_sym.Data(model).threads == 3
    assert model.data(threads=1).threads == 1  # an explicit count wins
    for bad in ("0", "-2", "2.5", "two", "1025", " 1e3"):
        monkeypatch.setenv(parallel.ENV, bad)
        with pytest.raises(InvalidInputError, match=parallel.ENV):
            model.data()
    monkeypatch.setenv(parallel.ENV, "")
    assert model.data().threads == parallel.available_cores()


def test_the_serialized_backend_stays_serial_with_the_same_results(batch):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ser = vgt_sym.load(backend="serialized")
    q, qd = batch["q"], batch["qd"]
    data = ser.data(threads=4)
    got = ser.mc(q, qd, data=data)
    assert data._parallel.driver is False  # no compiled library: no threads
    assert bits(got) == bits(ser.mc(q, qd, threads=1))


def test_a_driver_that_cannot_be_built_warns_at_load_and_batches_stay_serial(model, batch,
                                                                            monkeypatch):
    monkeypatch.setattr(parallel, "build_driver", lambda gdir: (None, "no compiler here"))
    with pytest.warns(RuntimeWarning, match="stays on one thread: no compiler here"):
        m = vgt_sym.load()
    data = m.data(threads=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = m.mc(batch["q"], batch["qd"], data=data)
    assert data._parallel.driver is False
    assert bits(got) == bits(model.mc(batch["q"], batch["qd"], threads=1))


def test_a_driver_that_cannot_be_loaded_warns_once_per_data(model, batch, monkeypatch):
    def broken(_model):
        raise OSError("cannot load the driver")

    monkeypatch.setattr(parallel, "Driver", broken)
    data = model.data(threads=2)
    with pytest.warns(RuntimeWarning, match="stays on one thread: cannot load the driver"):
        got = model.mc(batch["q"], batch["qd"], data=data)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.mc(batch["q"], batch["qd"], data=data)  # said once per Data
    assert bits(got) == bits(model.mc(batch["q"], batch["qd"], threads=1))


def test_the_driver_is_built_at_load_so_calls_compile_nothing(model, batch, monkeypatch):
    from vgt_sym import compiled

    assert model._driver is not None and model._driver.is_file()
    monkeypatch.setattr(compiled, "compile_library", lambda *a, **k: pytest.fail("compiled"))
    data = model.data(threads=2)
    model.mc(batch["q"], batch["qd"], data=data)
    assert ran_threaded(data, "vgt_mc")


def test_non_contiguous_inputs_give_the_same_bits(model, batch):
    q, qd = batch["q"], batch["qd"]
    want = bits(model.mc(q, qd, threads=1))
    wide = np.hstack([qd, qd])  # qd as a strided view: every other block of 3
    for args in ((np.asfortranarray(q), qd), (q, wide[:, :3]), (q[::-1][::-1], qd)):
        data = model.data(threads=2)
        assert bits(model.mc(*args, data=data)) == want
        assert ran_threaded(data, "vgt_mc")
