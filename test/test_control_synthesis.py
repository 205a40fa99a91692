"""H-infinity synthesis: generalized plant, gamma, orders, reduction, time limit."""
import math
import threading
import time
import warnings

import control as ct
import numpy as np
import pytest

from piezo_force_control.control.design import design_controller
from piezo_force_control.control.generalized_plant import generalized_plant
from piezo_force_control.control.nominal import nominal_model
from piezo_force_control.control.reduction import (balanced_truncation, reduce_controller,
                                                    residualize_fast_modes)
from piezo_force_control.control.synthesis import closed_loop_norm, hinf_synthesis
from piezo_force_control.control.weights import Weights
from piezo_force_control.errors import SynthesisError

G = nominal_model(502e-9, 1.931e-3, 4.722e-8, 1.304e-5)


@pytest.fixture(scope='module')
def design():
    with warnings.catch_warnings():
        warnings.simplefilter('error')          # the default design warns about nothing
        return design_controller({})


@pytest.fixture(scope='module')
def paper_weights_design():
    return design_controller({'weights.source': 'explicit'}, emit_warnings=False)


def test_generalized_plant_is_fig14(design):
    """Fl(P, K): Fmc -> o is W1 S and i -> o is -W1 S G W2 (Eq. 21)."""
    P, K, w = design.plant, design.K_full, design.weights
    assert P.nstates == 5 and P.ninputs == 3 and P.noutputs == 3
    CL = P.lft(K)
    s = 1j * np.logspace(-1, 5, 50)
    g = np.asarray(G(s)).ravel()
    k = np.asarray(K(s)).ravel()
    S = 1 / (1 + k * g)
    w1 = np.asarray(w.W1()(s)).ravel()
    w2 = np.asarray(w.W2()(s)).ravel()
    resp = CL(s)
    assert np.allclose(resp[0, 0], w1 * S, rtol=1e-6)
    assert np.allclose(resp[0, 1], -w1 * S * g * w2, rtol=1e-6)
    assert np.allclose(resp[1, 0], w.effort * k * S, rtol=1e-6)


def test_gamma_and_orders(design, paper_weights_design):
    for d in (design, paper_weights_design):
        assert 1.0 <= d.gamma_optimal <= d.gamma <= 1.1
        assert 1.0 <= d.gamma_reduced <= 1.1
        assert d.order_full == 5
        assert d.order_reduced == 3
        assert d.order_implemented == 3


def test_stable_before_and_after_reduction_and_discretization(design):
    for name in ('full', 'reduced', 'sampled'):
        assert design.checks[name]['stable'], name
    assert design.checks['sampled']['spectral_radius'] < 1.0
    assert closed_loop_norm(design.plant, design.K_reduced)[1]
    # reduction keeps the DC gain (static error) and the frequency response
    assert ct.dcgain(design.K_reduced) == pytest.approx(ct.dcgain(design.K_full), rel=1e-6)
    hsv = design.hankel_singular_values
    assert len(hsv) == 5 and hsv[3] < 1e-6 * hsv[0]     # two near-cancellations
    # sampled margins at 10 kHz
    assert design.checks['sampled']['gain_margin_db'] > 10.0
    assert design.checks['sampled']['phase_margin_deg'] > 60.0
    assert design.loop_rate == 10000.0


def test_first_try_gamma_reproduced():
    """The first try, effort 1e-6 with Eq. 23: gamma ~ 1.0006 and a pole near 1e10 (why
    the defaults differ: README.md, "The H∞ force controller")."""
    P = generalized_plant(G, Weights.paper(effort=1e-6))
    result = hinf_synthesis(P, gamma_backoff=0.0, time_limit=20.0)
    assert result.gamma_optimal == pytest.approx(1.0006, abs=2e-4)
    assert result.order == 5
    assert np.max(np.abs(result.controller.poles())) > 1e9


def test_gamma_backoff_removes_the_pole_at_infinity():
    P = generalized_plant(G, Weights.paper(effort=1e-4))
    optimal = hinf_synthesis(P, gamma_backoff=0.0, time_limit=20.0)
    backed = hinf_synthesis(P, gamma_backoff=0.02, time_limit=20.0)
    assert np.max(np.abs(optimal.controller.poles())) > 1e9
    assert np.max(np.abs(backed.controller.poles())) < math.pi * 10000.0  # below Nyquist
    assert backed.gamma_used == pytest.approx(1.02 * backed.gamma_optimal)
    assert backed.gamma <= backed.gamma_used
    assert backed.overhead >= 0 and backed.compute_time > 0


def test_fast_pole_residualized_before_discretizing():
    """The gamma-optimal controller's ~1e10 rad/s pole is residualized: DC kept, loop
    stable, implemented order 2."""
    d = design_controller({'synthesis.gamma_backoff': 0.0}, emit_warnings=False)
    assert np.max(np.abs(d.K_reduced.poles())) > 1e9
    assert len(d.residualized_poles) == 1 and abs(d.residualized_poles[0]) > 1e9
    assert d.order_implemented == 2
    assert ct.dcgain(d.K_continuous) == pytest.approx(ct.dcgain(d.K_reduced), rel=1e-9)
    assert d.checks['sampled']['stable']
    assert d.step['static_error'] <= 1e-3


def test_residualize_keeps_dc_and_slow_modes():
    K = ct.ss(ct.tf([1e6], [1, 1]) + ct.tf([5e8], [1, 1e8]))   # slow + very fast mode
    Kn, removed = residualize_fast_modes(K, 1e5)
    assert Kn.nstates == 1 and removed == pytest.approx([-1e8])
    assert ct.dcgain(Kn) == pytest.approx(ct.dcgain(K), rel=1e-12)
    assert np.asarray(Kn(10j)).item() == pytest.approx(np.asarray(K(10j)).item(), rel=1e-6)
    same, none = residualize_fast_modes(K, 1e9)
    assert same is K and len(none) == 0


def test_balanced_truncation_small_error(design):
    Kr, hsv = balanced_truncation(design.K_full, 3)
    w = np.logspace(-2, 5, 100)
    ratio = np.asarray(Kr(1j * w)).ravel() / np.asarray(design.K_full(1j * w)).ravel()
    assert np.max(np.abs(ratio - 1)) < 1e-4
    result = reduce_controller(design.plant, design.K_full, 3)
    assert result.stable and result.gamma == pytest.approx(design.gamma, rel=1e-3)


def test_ill_posed_synthesis_times_out():
    """No effort weight: D12 = 0 and SB10AD loops forever; refused within the limit."""
    P = generalized_plant(G, Weights.paper(), effort=0.0)
    assert np.all(P.D[:2, 2] == 0)
    limit = 1.5
    start = time.perf_counter()
    with pytest.raises(SynthesisError, match='time limit of 1.5 s'):
        hinf_synthesis(P, time_limit=limit)
    assert time.perf_counter() - start < limit + 5.0      # bounded, not a hang
    # the next synthesis works (a fresh worker replaces the killed one)
    ok = hinf_synthesis(generalized_plant(G, Weights.paper()), time_limit=20.0)
    assert ok.order == 5


def test_synthesis_from_a_thread_with_threads_alive():
    """As in a running rclpy node: other threads alive, synthesis off the main thread."""
    stop = threading.Event()
    spinners = [threading.Thread(target=lambda: stop.wait(), daemon=True) for _ in range(3)]
    for t in spinners:
        t.start()
    results, errors = [], []

    def work():
        try:
            results.append(hinf_synthesis(generalized_plant(G, Weights.paper()),
                                          time_limit=20.0))
            hinf_synthesis(generalized_plant(G, Weights.paper(), effort=0.0), time_limit=1.0)
        except SynthesisError as exc:
            errors.append(str(exc))

    worker = threading.Thread(target=work)
    worker.start()
    worker.join(60.0)
    stop.set()
    assert not worker.is_alive()
    assert len(results) == 1 and 1.0 <= results[0].gamma <= 1.1
    assert len(errors) == 1 and 'time limit' in errors[0]


def test_unstable_reduction_refused():
    P = generalized_plant(G, Weights.paper())
    K = hinf_synthesis(P, time_limit=20.0).controller
    with pytest.raises(SynthesisError, match='destabilizes'):
        reduce_controller(P, -K, 5)      # a sign error: destabilizing controller
