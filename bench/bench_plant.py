"""Open-loop plant simulation speed (issue 2): ours beside python-control and a numpy loop.

All three simulate the same model (flexible object in contact, hysteresis and creep on) at
a 10 kHz plant rate. The real-time factor is simulated seconds per wall second.
"""
from __future__ import annotations

import numpy as np

from piezo_force_control.physics import CantileverPlant
from piezo_force_control.physics import kernel as K

from ._timing import median_time, peak_rss_mb

FS = 10_000.0


def _voltage(seconds: float) -> np.ndarray:
    t = np.arange(int(seconds * FS)) / FS
    return 30.0 + 20.0 * np.sin(2 * np.pi * 0.5 * t) + 5.0 * np.sign(np.sin(2 * np.pi * 7 * t))


def numpy_loop(plant: CantileverPlant, u: np.ndarray) -> np.ndarray:
    """The same physics as a plain per-sample loop with numpy matrix products (what one
    writes first): Bouc-Wen, creep, contact-mode ZOH matrices."""
    c = plant.config
    p = c.p
    x = np.zeros(4)
    h, u_prev = 0.0, 0.0
    creep = np.zeros(int(p[K.P_CREEP_N]))
    decay = p[K.P_CREEP_DECAY:K.P_CREEP_DECAY + creep.size]
    gain = p[K.P_CREEP_GAIN:K.P_CREEP_GAIN + creep.size]
    force = np.empty(u.size)
    m = np.zeros(4)
    for k in range(u.size):
        h = K.bouc_wen_update.py_func(h, u_prev, u[k], p[K.P_BW_ALPHA], p[K.P_BW_BETA],
                                      p[K.P_BW_GAMMA])
        u_prev = u[k]
        m[0] = p[K.P_DP] * (u[k] - h) + creep.sum()
        creep = decay * creep + gain * u[k]
        x = c.phi_c @ x + c.gam_c @ m
        force[k] = c.kz @ x + c.ku @ m
    return force


def python_control_response(plant: CantileverPlant, u: np.ndarray) -> np.ndarray:
    """python-control's nonlinear input_output_response on the same continuous model."""
    import control
    prm = plant.params
    a, b, sp, dp = (prm['dynamics.a'], prm['dynamics.b'], prm['dynamics.sp'],
                    prm['dynamics.dp'])
    al, be, ga = prm['hysteresis.alpha'], prm['hysteresis.beta'], prm['hysteresis.gamma']
    ks, taus = prm['creep.gains'], prm['creep.time_constants']
    ke, ce, me = plant.config.object_properties()
    t = np.arange(u.size) / FS
    du = np.gradient(u, t)

    def rhs(tt, x, inp, params):
        volt, dvolt = inp[0], inp[1]
        delta, vel, h = x[0], x[1], x[2]
        psi = dp * (volt - h) + sum(x[3:])
        acc = (psi - (b + sp * ce) * vel - (1 + sp * ke) * delta) / (a + sp * me)
        dh = al * dvolt - be * abs(dvolt) * h - ga * dvolt * abs(h)
        dcreep = [(k * volt - c) / tau for k, c, tau in zip(ks, x[3:], taus)]
        return [vel, acc, dh] + dcreep

    def out(tt, x, inp, params):
        return [ke * x[0] + ce * x[1]]

    sys_ = control.nlsys(rhs, out, inputs=2, outputs=1, states=3 + len(ks))
    resp = control.input_output_response(sys_, t, np.vstack([u, du]), X0=np.zeros(3 + len(ks)))
    return np.asarray(resp.outputs).ravel()


def run(quick: bool = False) -> dict:
    seconds = 10.0 if quick else 60.0
    u = _voltage(seconds)
    plant = CantileverPlant({'object.preset': 'flexible'})
    plant.simulate(u[:100])                          # compile outside the timing

    def ours():
        CantileverPlant({'object.preset': 'flexible'}).simulate(u)

    t_ours = median_time(ours, repeat=3 if quick else 5)
    short_np = u[:int((1.0 if quick else 4.0) * FS)]
    t_np = median_time(lambda: numpy_loop(plant, short_np), repeat=1, warmup=0)
    short_ctl = u[:int((0.1 if quick else 0.5) * FS)]
    t_ctl = median_time(lambda: python_control_response(plant, short_ctl), repeat=1, warmup=0)
    rtf = {
        'piezo_force_control': seconds / t_ours['median_s'],
        'numpy_per_sample_loop': short_np.size / FS / t_np['median_s'],
        'python_control_input_output_response': short_ctl.size / FS / t_ctl['median_s'],
    }
    memory = {}
    for secs in ((0, 5, 10) if quick else (0, 30, 60)):
        memory[f'{secs}s'] = peak_rss_mb(
            'import numpy as np\nfrom piezo_force_control.physics import CantileverPlant\n'
            f'n = int({secs} * {FS})\nt = np.arange(n) / {FS}\n'
            'r = CantileverPlant().simulate(30 + 20 * np.sin(t))')
    return {
        'signal_s': seconds, 'plant_rate_hz': FS,
        'simulate_s': t_ours,
        'real_time_factor': rtf,
        'speedup_vs_numpy_loop': rtf['piezo_force_control'] / rtf['numpy_per_sample_loop'],
        'speedup_vs_python_control': (rtf['piezo_force_control']
                                      / rtf['python_control_input_output_response']),
        'peak_rss_mb_by_signal_length': memory,
        'rss_mb_per_signal_second': ((memory[max(memory, key=lambda k: int(k[:-1]))]
                                      - memory['0s'])
                                     / max(int(k[:-1]) for k in memory)),
        'goal': '60 s of signal in <= 0.6 s (>= 100x real time); memory linear in length',
    }


if __name__ == '__main__':
    import json
    print(json.dumps(run(), indent=2))
