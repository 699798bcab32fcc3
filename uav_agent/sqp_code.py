"""The local solve's derivatives as compiled C: CasADi-generated code, built once per machine.

CasADi's SQP (uav_agent.mpc) spends most of a call evaluating its derivative functions on
CasADi's virtual machine: per iteration ``nlp_jac_fg`` (the objective's gradient and the
constraints' Jacobian) and ``nlp_hess_l`` (the assembled Hessian of uav_agent.hessian).  The
same functions generated as C by ``casadi.CodeGenerator`` and compiled with ``-O2`` run several
times faster and return the same bits: the generated code performs the virtual machine's
operations in its order with the same libm, so a solve with them gives the same answer.  They
are handed to ``sqpmethod`` through its ``jac_fg`` and ``hess_lag`` options, and its objective
and constraints (``nlp_fg``, three calls a solve in the line search) as the problem itself
(:meth:`Library.problem`): with both derivatives given and ``no_nlp_grad`` it derives nothing
from the problem, so the problem can be compiled code too (a solve 30 us cheaper, 846 against
877 us in turn on the quick start's 1200 problems, the same answers).

What the C costs within a mission is mostly how much of it there is.  Generated from a graph that
was SX throughout (every operation on every cell a line of its own: 22 100, 32 700 and 9 300
instructions), the library held 1 MB of straight-line code, and a call that had to fetch it
again took 2.7-3.5x what it took called in a loop (jac 14 -> 49 us, hess 13 -> 49 us, fg 9 ->
26 us; calibration 13.5 ms).  The graph is now MX on whole vectors around small SX functions
(uav_agent.mpc._local_graph): 245 KB of code, compiled in 2.6 s instead of 10, whose calls
take 16 / 24, 22 / 34 and 8 / 16 us (in a loop / after an 8 MB sweep), and a solve's median, in
turn with the numpy path on the quick start's 1200 problems, went from 918-946 to 793 us.
Each function is also generated after CasADi's common-subexpression elimination (``cse``),
which computes once what the graph computes several times over: 368, 185 and 204 MX
instructions become 326, 154 and 179, with the values of the operations it keeps, so the bits
stay the VM's.  The VM keeps the graph as it is built.

A library is named by a hash of the graph it is generated from (:func:`fingerprint`), the CasADi
version, the compiler and its flags and the generator's options, and kept under :func:`cache_dir`.
Compiling takes a few seconds, so a planner never waits for it: a missing library is built in the
background by a detached, niced compiler (one per library, under a lock file) and used by the
planners built after it is in place; until then the VM evaluates, with the same results.

``$FLEET_SQP_CODEGEN`` (fleet_cli.ros_env.sqp_codegen_choice) turns this off (``off``: the VM
only); without a C compiler (``$CC``, else ``cc``) it is off by itself.
"""
from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import time
from pathlib import Path

import casadi as ca

CACHE_ENV = "FLEET_SQP_CACHE"
# the name uav_agent.mpc gives the Hessian it hands to sqpmethod
HESS_LAG_NAME = "hess_lag"
# sqpmethod's derivative functions: (its name for one, the option that replaces it, the function's
# own name, which the generated code exports)
FUNCTIONS = (("nlp_jac_fg", "jac_fg", "nlp_jac_fg"), ("nlp_hess_l", "hess_lag", HESS_LAG_NAME))
# and the objective and constraints themselves (sqpmethod's nlp_fg: its line search), handed to
# nlpsol as the problem (Library.problem)
PROBLEM = "nlp_fg"
# -O2: of the MX graph's C, against -O1, the three functions' CPU per solve 163 -> 120 us and the
# pinned solve's median 0.45 -> 0.40 ms on the quick start's 1200 problems, for a compile of 2.3 s
# instead of 1.4 (AMD EPYC, calibration 10 ms; -O3 and -march=native gave no more).  Of the SX
# graph's 1 MB of C, -O2 had taken 26 s for no gain over -O1.  Neither level changes a result:
# without -ffast-math GCC keeps every IEEE operation as written.
# -ffp-contract=off: no fused multiply-adds (GCC fuses by default where the CPU has them, as on
# aarch64), so that every operation rounds as on the VM.  -fno-semantic-interposition: the
# generated helpers (casadi_sq, casadi_fmin, ...) are not static, and in a -fPIC library each
# of the 272 elementwise calls went through the PLT, never inlined; bound locally they are
# (the same operations; the Jacobian 18.8-20.4 -> 16.7-16.9 us called in a loop, calibration 14 ms)
FLAGS = ("-O2", "-ffp-contract=off", "-fno-semantic-interposition", "-shared", "-fPIC")
# CasADi's options for the functions the C is generated from: the graph's SX pieces
# (uav_agent.mpc._local_graph) and each top-level function, rebuilt before its C is generated
# (_eliminated)
FUNCTION_OPTIONS = (("cse", True),)
# a lock older than this belongs to a compiler that died: the next planner starts another
STALE_LOCK_S = 600.0
COMPILE_TIMEOUT_S = 600.0


def cache_dir() -> Path:
    """Where compiled libraries live: ``$FLEET_SQP_CACHE``, else ``$XDG_CACHE_HOME`` (or
    ``~/.cache``) ``/uav_fleet_explore/sqp``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "uav_fleet_explore" / "sqp"


def compiler() -> str | None:
    """The C compiler's path (``$CC``, else ``cc``), or None when there is none."""
    return shutil.which(os.environ.get("CC") or "cc")


def fingerprint(nlp: dict, hess_lag: ca.Function) -> str:
    """What the compiled derivatives of a solve are made from: its objective and constraints (the
    problem dict of ``casadi.nlpsol``) and the Hessian it is given, serialised (50 ms: a third of
    generating the C, so a library is found without generating it).  sqpmethod derives
    ``nlp_jac_fg`` from them by CasADi's own rules, which the CasADi version in the key pins."""
    fg = ca.Function("fingerprint", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    return hashlib.sha256((fg.serialize() + hess_lag.serialize()).encode()).hexdigest()


def _eliminated(fn: ca.Function) -> ca.Function:
    """``fn`` with its common subexpressions computed once (CasADi's ``cse``): the same names,
    sparsity and bits, fewer instructions."""
    args = fn.sx_in() if fn.is_a("SXFunction") else fn.mx_in()
    return ca.Function(fn.name(), args, fn.call(args), fn.name_in(), fn.name_out(), dict(FUNCTION_OPTIONS))


class Library:
    """The compiled derivatives of one solve's graph: where they are (to be) built, and how.

    ``solver`` makes the VM solver whose functions the C is generated from (only when built)."""

    def __init__(self, graph: str, cc: str, solver):
        self.graph, self.cc = graph, cc
        self._solver = solver
        key = [ca.__version__, cc, *FLAGS, repr(FUNCTION_OPTIONS), *(n for f in FUNCTIONS for n in f), PROBLEM,
               graph]
        digest = hashlib.sha256("\n".join(key).encode())
        self.path = cache_dir() / f"sqp_{digest.hexdigest()[:24]}.so"

    def _generate(self) -> str:
        """The C of the VM solver's derivative functions; RuntimeError when sqpmethod's are not
        the ones this module hands back through :meth:`options`."""
        gen = ca.CodeGenerator("fleet_sqp", {"with_header": False})
        solver = self._solver()
        for internal, _, name in (*FUNCTIONS, (PROBLEM, None, PROBLEM)):
            fn = solver.get_function(internal)
            if fn.name() != name:
                raise RuntimeError(f"sqpmethod's {internal} is {fn.name()!r}, not {name!r}")
            gen.add(_eliminated(fn))
        return gen.dump()

    def ready(self) -> bool:
        return self.path.is_file()

    def options(self) -> dict:
        """sqpmethod's options that take the compiled functions (the library must exist)."""
        return {option: ca.external(name, str(self.path)) for _, option, name in FUNCTIONS}

    def problem(self) -> ca.Function:
        """The compiled objective and constraints as nlpsol's problem, (x, p) -> (f, g).  Given
        this, sqpmethod derives nothing from the problem: its derivatives come from
        :meth:`options`, and no ``nlp_grad`` is built (``no_nlp_grad``)."""
        fg = ca.external(PROBLEM, str(self.path))
        x, p = ca.MX.sym("x", fg.sparsity_in(0)), ca.MX.sym("p", fg.sparsity_in(1))
        return ca.Function("nlp", [x, p], fg(x, p), ["x", "p"], ["f", "g"])

    @property
    def lock_path(self) -> Path:
        """The build lock: a compile of this library is running (or failed, until stale)."""
        return self.path.with_suffix(".lock")

    def _lock(self) -> bool:
        """Take the build lock (False while another live build holds it)."""
        lock = self.lock_path
        for _ in range(2):
            try:
                os.close(os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                return True
            except FileExistsError:
                try:
                    if time.time() - lock.stat().st_mtime < STALE_LOCK_S:
                        return False
                    lock.unlink()
                except FileNotFoundError:
                    pass
        return False

    def _command(self) -> tuple[list[str], Path, Path]:
        """The compiler's command line, the generated source it reads (written now) and the
        temporary library it writes."""
        source = self._generate()
        src = self.path.with_suffix(f".{os.getpid()}.c")
        src.write_text(source)
        tmp = self.path.with_suffix(f".{os.getpid()}.tmp")
        return [self.cc, *FLAGS, "-o", str(tmp), str(src)], src, tmp

    def build_in_background(self) -> bool:
        """Start a detached, niced compile unless one is running; False when none was started
        (also when the cache cannot be written: the VM then goes on evaluating)."""
        lock = self.lock_path
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.ready() or not self._lock():
                return False
        except OSError:
            return False
        try:
            cmd, src, tmp = self._command()
        except (OSError, RuntimeError):
            lock.unlink(missing_ok=True)
            return False
        except BaseException:             # a node stopped while it builds (uav_msgs_py.node_main)
            lock.unlink(missing_ok=True)
            raise
        # the subshell outlives this process (a node may end first) and is reaped by init; in a
        # session of its own, since run_fleet.py stops a node by signalling its process group and
        # a compiler killed there would leave its lock.  The rename makes the library appear whole
        # or not at all; the lock goes last, once the source is gone too; a failed compile keeps
        # the lock, so that it is tried again only once the lock is stale (STALE_LOCK_S), not by
        # every planner
        q = shlex.quote
        script = (f"( nice -n 10 {shlex.join(cmd)} && mv -f {q(str(tmp))} {q(str(self.path))} && rm -f {q(str(src))} "
                  f"&& rm -f {q(str(lock))}; rm -f {q(str(tmp))} {q(str(src))} ) </dev/null >/dev/null 2>&1 &")
        subprocess.run(["sh", "-c", script], check=False, start_new_session=True)
        return True

    def build_now(self) -> float:
        """Compile in this process (a benchmark's or a test's set-up); the seconds it took, 0 when
        the library was there.  RuntimeError when the compiler fails."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.ready():
            return 0.0
        cmd, src, tmp = self._command()
        t0 = time.perf_counter()
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S, check=False)
            if done.returncode != 0:
                raise RuntimeError(f"{self.cc} failed on the SQP's generated code: {done.stderr.strip()[:300]}")
            os.replace(tmp, self.path)
        except subprocess.TimeoutExpired as exc:
            raise RuntimeError(f"{self.cc} took more than {COMPILE_TIMEOUT_S:.0f} s on the SQP's generated code") \
                from exc
        finally:
            src.unlink(missing_ok=True)
            tmp.unlink(missing_ok=True)
        return time.perf_counter() - t0
