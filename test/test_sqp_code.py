"""The SQP's derivatives as compiled C (uav_agent.sqp_code) against CasADi's virtual machine."""
import os
import time

import casadi as ca
import numpy as np
import pytest

from fleet_core.params import MissionParams
from uav_agent import mpc, sqp_code

from test_kernel import _problems

pytestmark = [pytest.mark.unit,
              pytest.mark.skipif(sqp_code.compiler() is None, reason="no C compiler: the VM is all there is")]


def test_the_compiled_functions_are_the_virtual_machines_bit_for_bit(compiled_cache):
    p = MissionParams()
    lib = mpc.sqp_library(p)
    vm, _, _, code = mpc.local_solver(p, compiled=False)
    assert code == "vm" and lib.ready()
    ext = lib.options()
    planner = mpc.MpcPlanner(p, "numba", "off")
    rng = np.random.default_rng(1)
    for prob in _problems(p, 12, seed=5):
        z = rng.uniform(-0.1, 0.1, 2 * p.hc_steps)
        seed_path = mpc.candidate_inputs(prob.state, p)[0]
        _, parts = planner._prepare(prob, p, planner.w)(seed_path[None], with_parts=True)
        par = planner._local_params(prob, parts["px"][0], parts["py"][0])
        for option, internal in (("jac_fg", "nlp_jac_fg"), ("hess_lag", "nlp_hess_l")):
            args = [z, par] + ([1.0, np.zeros(2 * p.hc_steps)] if option == "hess_lag" else [])
            want = vm.get_function(internal)(*args)
            got = ext[option](*args)
            for a, b in zip(want if isinstance(want, tuple) else [want], got if isinstance(got, tuple) else [got]):
                np.testing.assert_array_equal(np.asarray(b), np.asarray(a))
        # the objective and constraints, which the compiled solver takes as its problem
        for a, b in zip(vm.get_function("nlp_fg")(z, par), lib.problem()(z, par)):
            np.testing.assert_array_equal(np.asarray(b), np.asarray(a))


def test_a_planner_with_the_compiled_derivatives_plans_exactly_as_on_the_vm(compiled_cache):
    """The same sequence of ticks (the previous answer seeds the next) through both planners:
    equal inputs, costs and predicted paths, to the last bit."""
    p = MissionParams()
    fast, slow = mpc.MpcPlanner(p, "numba", "auto"), mpc.MpcPlanner(p, "numba", "off")
    assert (fast.sqp_code, slow.sqp_code) == ("c", "vm")
    assert mpc.MpcPlanner(p, "numpy", "auto").sqp_code == "vm"        # the reference path stays
    refined = 0
    for prob in _problems(p, 30, seed=9):
        a, b = fast.solve(prob), slow.solve(prob)
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.states, b.states)
        assert a.cost == b.cost
        refined += a.refined
    assert refined >= 10                      # the local solve did the work being compared


def _toy_library():
    """A Library of a two-variable problem, quick to compile, handed its Hessian as mpc does."""
    x, q = ca.SX.sym("x", 2), ca.SX.sym("q")
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g")
    nlp = {"x": x, "p": q, "f": (x[0] - q) ** 2 + ca.sin(x[1]) ** 2, "g": x[0] + x[1]}
    hess = ca.Function("hess_lag", [x, q, lam_f, lam_g], [lam_f * ca.hessian(nlp["f"], x)[0]],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    opts = {"print_header": False, "print_iteration": False, "print_status": False, "print_time": False,
            "qpsol": "qpoases", "qpsol_options": {"printLevel": "none"}, "hess_lag": hess}
    return sqp_code.Library(sqp_code.fingerprint(nlp, hess), sqp_code.compiler(),
                            lambda: ca.nlpsol("toy", "sqpmethod", nlp, opts))


def test_a_missing_library_is_built_in_the_background_once(tmp_path, monkeypatch):
    monkeypatch.setenv(sqp_code.CACHE_ENV, str(tmp_path))
    lib = _toy_library()
    assert lib.path.parent == tmp_path and not lib.ready()
    assert lib.build_in_background()
    assert not lib.build_in_background()              # the first build holds the lock
    deadline = time.monotonic() + 60.0
    while not lib.ready() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert lib.ready()
    while lib.lock_path.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert sorted(f.name for f in tmp_path.iterdir()) == [lib.path.name]     # no source, temp or lock left
    assert set(lib.options()) == {"jac_fg", "hess_lag"}
    assert not lib.build_in_background()              # nothing to do


def test_a_stale_lock_does_not_block_the_build_for_ever(tmp_path, monkeypatch):
    monkeypatch.setenv(sqp_code.CACHE_ENV, str(tmp_path))
    lib = _toy_library()
    lock = lib.lock_path
    lock.touch()
    assert not lib.build_in_background()              # a build under way (a fresh lock)
    old = time.time() - sqp_code.STALE_LOCK_S - 1.0
    os.utime(lock, (old, old))
    assert lib.build_in_background()                  # its compiler died: start another
    deadline = time.monotonic() + 60.0
    while not lib.ready() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert lib.ready()


def test_no_compiler_means_the_virtual_machine(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no_such_cc"))
    monkeypatch.setattr(mpc, "_LIBRARIES", {})
    assert sqp_code.compiler() is None
    p = MissionParams(hp_steps=12)
    assert mpc.MpcPlanner(p, "numba", "auto").sqp_code == "vm"
    assert not list(tmp_path.iterdir())


def test_the_environment_switch_is_checked(monkeypatch):
    from fleet_cli.ros_env import sqp_codegen_choice
    monkeypatch.setenv("FLEET_SQP_CODEGEN", "Off ")
    assert sqp_codegen_choice() == "off"
    monkeypatch.setenv("FLEET_SQP_CODEGEN", "always")
    with pytest.raises(ValueError, match="FLEET_SQP_CODEGEN='always': expected auto or off"):
        sqp_codegen_choice()


def test_a_broken_library_or_an_unwritable_cache_leaves_the_virtual_machine(tmp_path, monkeypatch):
    p = MissionParams(hp_steps=10)
    monkeypatch.setattr(mpc, "_LIBRARIES", {})
    monkeypatch.setenv(sqp_code.CACHE_ENV, str(tmp_path / "cache"))
    lib = mpc.sqp_library(p)
    lib.path.parent.mkdir()
    lib.path.write_bytes(b"not a shared library")
    assert mpc.MpcPlanner(p, "numba", "auto").sqp_code == "vm"
    blocked = tmp_path / "file"
    blocked.write_text("")
    monkeypatch.setenv(sqp_code.CACHE_ENV, str(blocked / "cache"))       # below a file: mkdir fails
    monkeypatch.setattr(mpc, "_LIBRARIES", {})
    assert mpc.MpcPlanner(p, "numba", "auto").sqp_code == "vm"
    assert not mpc.sqp_library(p).build_in_background()


def test_a_campaign_builds_each_graph_once_and_says_so(compiled_cache, monkeypatch):
    monkeypatch.setenv("FLEET_SQP_CODEGEN", "auto")
    info = mpc.build_sqp_libraries([MissionParams(config=c, seed=s) for c in "ABCD" for s in (1, 2)])
    # A-D differ in weights the solve takes as parameters: one graph, compiled by the fixture
    assert (info["state"], info["graphs"], info["built"]) == ("cached", 1, 0)
    assert mpc.sqp_library(MissionParams(config="A")).path == mpc.sqp_library(MissionParams()).path
    assert mpc.sqp_library(MissionParams(config="E")).path != mpc.sqp_library(MissionParams()).path
    assert mpc.describe_sqp_libraries(info) == (f"SQP derivatives: compiled C for 1 graph(s), from this "
                                                f"machine's cache ({compiled_cache})")
    monkeypatch.setenv("FLEET_SQP_CODEGEN", "off")
    assert mpc.build_sqp_libraries([MissionParams()]) == {"state": "off"}


def test_a_worker_finds_the_library_by_the_fingerprint_its_parent_hands_it(compiled_cache, monkeypatch):
    """A campaign's parent fingerprints each graph (mpc.graph_fingerprint) and its workers adopt that
    instead of serialising the graph again: the same library, and nothing computed."""
    p = MissionParams(config="B", seed=4)
    mpc.build_sqp_libraries([p])
    graph = mpc.graph_fingerprint(p)
    nlp, opts, _, _ = mpc._local_graph(mpc._graph_key(p))
    assert graph == sqp_code.fingerprint(nlp, opts["hess_lag"])
    path = mpc.sqp_library(p).path
    monkeypatch.setattr(mpc, "_LIBRARIES", {})                   # what a fresh worker knows
    monkeypatch.setattr(mpc, "_FINGERPRINTS", {})

    def refuse(*_args):
        raise AssertionError("the worker fingerprinted the graph itself")
    monkeypatch.setattr(sqp_code, "fingerprint", refuse)
    mpc.adopt_fingerprint(p, graph)
    assert mpc.sqp_library(MissionParams(config="B", seed=9)).path == path and mpc.sqp_library(p).ready()
    mpc.adopt_fingerprint(p, None)                               # the parent had none (codegen off)
    assert mpc._FINGERPRINTS[mpc._graph_key(p)] == graph


def test_the_background_compiler_runs_in_a_session_of_its_own(tmp_path, monkeypatch):
    """run_fleet.py stops a node by signalling its process group: a compiler the node started
    must not be in it (it would die and leave its lock behind)."""
    real = sqp_code.compiler()
    seen = tmp_path / "sid"
    cc = tmp_path / "cc"
    cc.write_text(f"#!/bin/sh\nps -o sid= -p $$ > {seen}\nexec {real} \"$@\"\n")
    cc.chmod(0o755)
    monkeypatch.setenv(sqp_code.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(cc))
    lib = _toy_library()
    assert lib.cc == str(cc) and lib.build_in_background()
    deadline = time.monotonic() + 60.0
    while not lib.ready() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert lib.ready()
    assert int(seen.read_text()) != os.getsid(0)


def test_a_failing_compiler_is_reported_and_not_rerun_by_every_planner(tmp_path, monkeypatch):
    cc = tmp_path / "cc"
    cc.write_text("#!/bin/sh\necho 'cc: out of luck' >&2\nexit 1\n")
    cc.chmod(0o755)
    monkeypatch.setenv(sqp_code.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(cc))
    lib = _toy_library()
    with pytest.raises(RuntimeError, match="failed on the SQP's generated code: cc: out of luck"):
        lib.build_now()
    assert not list((tmp_path / "cache").iterdir())                 # no source or output left
    assert lib.build_in_background()
    lock = lib.lock_path
    deadline = time.monotonic() + 30.0
    while len(list((tmp_path / "cache").iterdir())) > 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert sorted(f.name for f in (tmp_path / "cache").iterdir()) == [lock.name]   # the lock stays
    assert not lib.build_in_background() and not lib.ready()       # until it is stale
