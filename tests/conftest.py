"""Shared test fixtures.

Tests that need something outside the repository (``../shared``, the ``qi`` library,
the npm peer, Python 2.7) call :func:`require_resource`. On a user's clone a missing
resource skips the test with the reason; under CI (``CI`` set in the environment, as
``.ci/run`` runs) it fails instead, since CI installs all of them.
"""

from __future__ import annotations

import os
import pathlib
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared"
SHARED_DATA = SHARED / "data"
SHARED_REFERENCE = SHARED / "reference" / "nao"

_EXIT_STATUS = pytest.StashKey[int]()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    session.config.stash[_EXIT_STATUS] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config: pytest.Config) -> None:
    """End the run with pytest's own status once everything is reported, where the qi
    library was loaded: libqi's event-loop threads outlive every closed ``qi.Session``, and
    its static destructors at interpreter exit then abort now and then ("FATAL: exception
    not rethrown", exit 134) after every test passed, which CI would take for a failure."""
    if "qi" in sys.modules and _EXIT_STATUS in config.stash:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(config.stash[_EXIT_STATUS])


def require_resource(available: bool, reason: str) -> None:
    """Skip (user's clone) or fail (CI) when a resource is missing."""
    if available:
        return
    if os.environ.get("CI"):
        pytest.fail(f"required in CI but missing: {reason}")
    pytest.skip(reason)


@pytest.fixture
def shared_data() -> pathlib.Path:
    """``../shared/data``: the real two-person recordings."""
    require_resource(SHARED_DATA.is_dir(), f"needs the shared datasets at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture
def shared_reference() -> pathlib.Path:
    """``../shared/reference/nao``: NAO reference files (URDF, tables)."""
    require_resource(
        SHARED_REFERENCE.is_dir(), f"needs the NAO reference folder at {SHARED_REFERENCE}"
    )
    return SHARED_REFERENCE


@pytest.fixture(scope="session")
def py27() -> list[str]:
    """The command of pyenv's Python 2.7.18 with msgpack (NAOqi 2.8's interpreter, for the
    on-robot shim)."""
    from nao_duet.robot.shim.harness import python27

    command = python27()
    require_resource(
        command is not None,
        "needs pyenv's Python 2.7.18 with msgpack (bash scripts/setup_peers.sh installs it)",
    )
    return command


@pytest.fixture
def sim():
    """A kinematic simulated NAO on loopback (its own record: ``MockRobot.*``), its motion
    brought up to each command's arrival (``catch_up``: the shim's bypass tests need a
    joint that keeps moving between a read and the next command, as on a real NAO)."""
    from nao_duet.robot.mock.simulator import SimulatedNao

    nao = SimulatedNao(catch_up=True).start()
    yield nao
    nao.stop()


@pytest.fixture
def start_shim(sim):
    """``start(*options)``: a shim in a thread on ``sim`` with those command-line options
    (stopped after the test)."""
    from nao_duet.robot.shim.harness import SimulatedNaoBackend, start_shim_in_thread

    running = []

    def start(*args: str):
        running.append(start_shim_in_thread(SimulatedNaoBackend(sim), *args))
        return running[-1]

    yield start
    for shim in running:
        shim.stop()
