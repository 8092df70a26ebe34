"""sim_devices.plants.compiled: the plants' backend is named in every recording, chosen by
``HIL_PLANT_BACKEND``, and the compiled axis steps give the Python floats (issue 18 item 3)."""
from __future__ import annotations

import importlib.util
import io
import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.tools.recording import read_recording
from rigutil import rig
from sim_devices.plants import compiled
from sim_devices.plants.physics import NS_PER_S, PositionAxis, advance_axis

HAVE_NUMBA = importlib.util.find_spec("numba") is not None
needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed (the [fast] extra; not in [test])")


@pytest.fixture
def choose(monkeypatch: pytest.MonkeyPatch) -> Iterator[object]:
    """Set ``HIL_PLANT_BACKEND`` and forget the process's choice; the choice is restored after."""
    saved = list(compiled._CHOSEN)

    def set_to(value: str | None) -> None:
        if value is None:
            monkeypatch.delenv(compiled.ENV, raising=False)
        else:
            monkeypatch.setenv(compiled.ENV, value)
        compiled._CHOSEN.clear()

    yield set_to
    compiled._CHOSEN[:] = saved


def _trajectory(delay_s: float, substep_s: float) -> list[tuple[int, float, float]]:
    """An axis fed a new setpoint every 1 ms and advanced 1 ms at a time in ``substep_s`` steps."""
    ax = PositionAxis(bandwidth_hz=30.0, damping_ratio=0.9, delay_s=delay_s)
    out = []
    for k in range(1, 400):
        ax.set_target(0.002 * ((k * 37) % 101) / 101)
        advance_axis(ax, k * 1e-3, substep_s)
        out.append((ax._t_ns, ax.x_m, ax.v_mps))
    return out


def test_the_default_backend_is_python_and_a_recording_names_it(tmp_path: Path, choose) -> None:  # type: ignore[no-untyped-def]
    choose(None)
    assert compiled.backend() == "python" and compiled.axis_steps() is None
    from hil.launch import EXIT_OK, run

    path = tmp_path / "r.mcap"
    assert run(rig(), lockstep=True, duration_s=0.1, record_path=str(path), out=io.StringIO()) == EXIT_OK
    assert json.loads(read_recording(path).rerun["plant_backend"]) == "python"  # values are JSON texts


def test_an_unknown_backend_is_refused_naming_the_variable(choose) -> None:  # type: ignore[no-untyped-def]
    choose("llvm")
    with pytest.raises(ValueError, match=r"HIL_PLANT_BACKEND = 'llvm': expected one of python, numba, auto"):
        compiled.backend()


def test_the_python_fast_path_of_advance_axis_gives_the_floats_of_single_steps() -> None:
    """``advance_axis`` runs its n steps in one call now: the same floats as n ``step`` calls."""
    for delay_s, h in ((0.002, 1e-3), (0.0025, 1e-4)):
        ax = PositionAxis(bandwidth_hz=30.0, damping_ratio=0.9, delay_s=delay_s)
        ref = []
        for k in range(1, 400):
            ax.set_target(0.002 * ((k * 37) % 101) / 101)
            n = round((k * 1e-3 - ax.t_s) / h)
            for _ in range(n):
                ax.step(h)
            rest = k * 1e-3 - ax.t_s
            if rest > 1e-12:
                ax.step(rest)
            ref.append((ax._t_ns, ax.x_m, ax.v_mps))
        assert _trajectory(delay_s, h) == ref


@needs_numba
def test_numba_steps_give_the_python_floats(choose) -> None:  # type: ignore[no-untyped-def]
    """A delay off the 1 ms grid (ten 0.1 ms steps per device step): compiled steps, same floats."""
    choose("python")
    ref = _trajectory(0.0025, 1e-4)
    choose("numba")
    assert compiled.backend() == "numba" and compiled.axis_steps() is not None
    got = _trajectory(0.0025, 1e-4)
    assert got == ref
    assert got[-1][0] == 399 * NS_PER_S // 1000


@needs_numba
def test_a_recording_on_numba_names_it(tmp_path: Path, choose) -> None:  # type: ignore[no-untyped-def]
    choose("numba")
    from hil.launch import EXIT_OK, run

    path = tmp_path / "n.mcap"
    assert run(rig(), lockstep=True, duration_s=0.1, record_path=str(path),
               out=io.StringIO()) == EXIT_OK
    assert json.loads(read_recording(path).rerun["plant_backend"]) == "numba"


def _piezo_run(steps: int = 6000) -> tuple[list[tuple[float, ...]], list[float]]:
    """Seed 003's plant driven into the surface, pressed and pulled off it, a period at a time."""
    import math

    from sim_devices.plants.piezo import PiezoProbePlant

    plant = PiezoProbePlant(seed=3, x0_m=8e-6)
    out = []
    for k in range(steps):
        plant.step(12.5e-6 + 5e-6 * math.sin(k * 2 * math.pi / 2000))
        out.append((plant._sp, plant.true_stage_m, plant._v_s, plant.true_tip_m, plant._v_p,
                    float(plant.true_in_contact), plant.true_env_force_N, *plant.measure()))
    return out, list(plant.true_pull_off_events_N)


def test_the_piezo_kernel_is_the_plants_python_loop(choose) -> None:  # type: ignore[no-untyped-def]
    """``compiled.python_piezo_steps`` (what numba compiles) gives the Python step's floats, breaks included."""
    import math

    from sim_devices.plants.piezo import PiezoProbePlant

    choose("python")
    plant = PiezoProbePlant(seed=1, x0_m=8e-6)
    par = [0.0] * len(compiled.PIEZO_PARAMS)
    state = [plant._sp, plant.true_stage_m, plant._v_s, plant.true_tip_m, plant._v_p, 0.0, 0.0]
    events = [0.0] * plant._n_sub
    breaks: list[float] = []
    for k in range(6000):
        target = 12.5e-6 + 5e-6 * math.sin(k * 2 * math.pi / 2000)
        par[:] = (target, plant._h, plant._v_max * plant._h, plant.probe_stiffness_N_per_m, plant._d_m, plant._m_m,
                  plant.true_env_stiffness_N_per_m, plant._d_e, plant.true_surface_m, plant._w2_s, plant._c_s,
                  plant.pull_off_N)
        n = compiled.python_piezo_steps(plant._n_sub, par, state, events)
        breaks.extend(events[:n])
        plant.step(target)
        assert state == [plant._sp, plant.true_stage_m, plant._v_s, plant.true_tip_m, plant._v_p,
                         float(plant.true_in_contact), plant.true_env_force_N]
    assert breaks == plant.true_pull_off_events_N and len(breaks) >= 2  # it touched, stuck and broke free


def test_the_python_backend_compiles_no_piezo_step(choose) -> None:  # type: ignore[no-untyped-def]
    choose("python")
    assert compiled.piezo_steps() is None


@needs_numba
def test_the_numba_piezo_step_gives_the_python_floats(choose) -> None:  # type: ignore[no-untyped-def]
    """Seed 003's plant on both backends: the same states, readings and pull-off forces, bit for bit."""
    choose("python")
    ref = _piezo_run()
    choose("numba")
    assert compiled.piezo_steps() is not None
    got = _piezo_run()
    assert got == ref and len(ref[1]) >= 2
