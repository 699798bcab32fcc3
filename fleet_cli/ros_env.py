"""The ROS environment a fleet command inherits, checked before any node starts."""
from __future__ import annotations

import contextlib
import os

# Fast DDS maps domain d to UDP ports 7400 + 250 d + ...: above 232 they leave the port range
MAX_DOMAIN_ID = 232
DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
EXECUTOR_ENV = "FLEET_EXECUTOR"
KERNEL_ENV = "FLEET_KERNEL"
SQP_CODEGEN_ENV = "FLEET_SQP_CODEGEN"


def check_domain(text: str | None) -> int | None:
    """``$ROS_DOMAIN_ID`` as a number (None when unset or empty); ValueError unless it is a whole
    number in 0..232 (else every node fails to create its participant and a mission only
    reports a missing summary)."""
    if text is None or not text.strip():
        return None
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_DOMAIN_ID:
        raise ValueError(f"ROS_DOMAIN_ID={text!r}: expected a whole number in 0..{MAX_DOMAIN_ID} (Fast DDS's limit)")
    return value


def check_domain_range(base: int, count: int) -> None:
    """ValueError unless domains base .. base + count - 1 are all valid (one per worker)."""
    if base < 0 or base + count - 1 > MAX_DOMAIN_ID:
        raise ValueError(f"ROS domains {base}..{base + count - 1}: must lie within 0..{MAX_DOMAIN_ID}")


def keep_dds_local(env: dict | None = None) -> dict:
    """DDS stays on this machine unless the user said otherwise (``$ROS_AUTOMATIC_DISCOVERY_RANGE``)."""
    env = os.environ if env is None else env
    env.setdefault(DISCOVERY_ENV, "LOCALHOST")
    return env


@contextlib.contextmanager
def environ_set(values: dict[str, str]):
    """``os.environ`` with ``values`` set for the block, as it was afterwards (a variable that
    was unset is removed again): for what reads the environment once, when it starts, such as
    a spawned child or Fast DDS's profiles file."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def single_threaded_blas(env: dict | None = None) -> dict:
    """One BLAS thread per process: the fleet's processes (or a campaign's workers) already
    fill the cores, and BLAS thread pools would oversubscribe them."""
    env = os.environ if env is None else env
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    return env


def _choice(var: str, allowed: tuple[str, ...]) -> str:
    """``$var`` (case and spaces ignored), one of ``allowed``, the first when unset; ValueError
    with one line otherwise."""
    choice = os.environ.get(var, allowed[0]).strip().lower()
    if choice not in allowed:
        raise ValueError(f"{var}={choice!r}: expected {' or '.join(allowed)}")
    return choice


# the middleware the ROS 2 wheels link rclpy against (ldd rclpy/_rclpy_pybind11*.so): rcl ends a
# process whose RMW_IMPLEMENTATION names another one as soon as it loads (status 102, a line of C)
RMW = "rmw_fastrtps_cpp"


def rmw_choice() -> str:
    """``$RMW_IMPLEMENTATION`` checked before rclpy loads: unset or :data:`RMW`; ValueError with one
    line otherwise (a user's ``rmw_cyclonedds_cpp`` from a full ROS install, for example).  The
    fleet's Fast DDS profile (``config/fastdds_fleet.xml``) needs that middleware anyway."""
    value = os.environ.get("RMW_IMPLEMENTATION", "").strip()
    if value and value != RMW:
        raise ValueError(f"RMW_IMPLEMENTATION={value!r}: the fleet runs on {RMW}, the one middleware the ROS 2 "
                         f"wheels link and the one its Fast DDS profile is for: unset it or set {RMW}")
    return RMW


def executor_choice() -> str:
    """``$FLEET_EXECUTOR`` checked: ``events`` (the default: rclpy's EventsExecutor) or
    ``single`` (SingleThreadedExecutor); ValueError otherwise.  Every node process and the
    in-process fleet spin what it says (``uav_msgs_py.node_main.make_executor``)."""
    return _choice(EXECUTOR_ENV, ("events", "single"))


def kernel_choice() -> str:
    """``$FLEET_KERNEL`` checked: ``numba`` (the default: the compiled scoring kernel,
    ``uav_agent.kernel``) or ``numpy`` (the reference evaluator, ``uav_agent.costs.evaluate``);
    ValueError otherwise.  Every agent's MPC scores its candidates with what it says."""
    return _choice(KERNEL_ENV, ("numba", "numpy"))


def sqp_codegen_choice() -> str:
    """``$FLEET_SQP_CODEGEN`` checked: ``auto`` (the default: with the numba kernel, the SQP's
    derivatives run as compiled C once this machine has built them, ``uav_agent.sqp_code``) or
    ``off`` (CasADi's virtual machine only); ValueError otherwise."""
    return _choice(SQP_CODEGEN_ENV, ("auto", "off"))
